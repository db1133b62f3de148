//! Mode changes: DO_SET_MODE, the legacy SET_MODE message, and DO_REPOSITION (a mode and
//! a target), each as PX4 or ArduPilot takes it.

use mavlink::MavHeader;
use mavlink::dialects::common::*;

use super::super::flavour::{Behaviour, Flavour, ModeRefusal};
use super::super::geo::LocalFrame;
use super::setpoints::MAX_DISTANCE;
use super::{Drone, Outbox};
use crate::dynamics::Axes;

impl Drone {
    pub(super) fn set_mode(&mut self, p: [f32; 7], now: f64, out: &mut Outbox) -> MavResult {
        let base = p[0] as u32;
        if base & 1 == 0 {
            // Without the custom-mode flag ArduPilot's _set_mode_common calls the command
            // invalid (DENIED); PX4's Commander reads the base mode's flags: auto is
            // AUTO.MISSION, manual input POSCTL (guided), STABILIZED or MANUAL, and no
            // flag of these changes nothing.
            if self.flavour == Flavour::ArduPilot {
                return MavResult::MAV_RESULT_DENIED;
            }
            use super::super::flavour::px4;
            let (main, sub) = match base {
                b if b & 4 != 0 => (px4::AUTO, px4::AUTO_MISSION),
                b if b & 64 != 0 && b & 8 != 0 => (px4::POSCTL, 0),
                b if b & 64 != 0 && b & 16 != 0 => (px4::STABILIZED, 0),
                b if b & 64 != 0 => (px4::MANUAL, 0),
                _ => return MavResult::MAV_RESULT_ACCEPTED,
            };
            return self.set_mode([1.0, main.into(), sub.into(), 0.0, 0.0, 0.0, 0.0], now, out);
        }
        match self.flavour.decode_set_mode(p[1], p[2]) {
            Ok((custom, b)) => {
                if self.flavour == Flavour::Px4
                    && b == Behaviour::External
                    && !self.on_ground()
                    && !self.setpoints_streaming(now)
                {
                    self.text(
                        out,
                        MavSeverity::MAV_SEVERITY_CRITICAL,
                        "Switching to Offboard denied: no setpoints",
                    );
                    return MavResult::MAV_RESULT_TEMPORARILY_REJECTED;
                }
                if custom != self.custom_mode {
                    self.set_behaviour(b, custom, now);
                }
                MavResult::MAV_RESULT_ACCEPTED
            }
            Err(ModeRefusal::Unsupported(what)) => {
                self.text(
                    out,
                    MavSeverity::MAV_SEVERITY_WARNING,
                    &format!("Mode refused: {what} not simulated"),
                );
                self.flavour_result(MavResult::MAV_RESULT_TEMPORARILY_REJECTED)
            }
            Err(ModeRefusal::Unknown) => {
                self.flavour_result(MavResult::MAV_RESULT_TEMPORARILY_REJECTED)
            }
        }
    }

    /// The legacy SET_MODE message (QGroundControl's PX4 mode menu, MAVROS's set_mode,
    /// pymavlink's set_mode on ArduPilot). PX4 makes it a DO_SET_MODE, main and sub mode
    /// from custom_mode's top bytes (MavlinkReceiver::handle_message_set_mode), which
    /// Commander acks; ArduPilot sets the mode (GCS_MAVLINK::handle_set_mode) and acks it
    /// as command 11, which this dialect's MAV_CMD cannot name: that ack is not sent.
    #[allow(deprecated)]
    pub(super) fn set_mode_message(
        &mut self,
        from: MavHeader,
        m: &SET_MODE_DATA,
        now: f64,
        out: &mut Outbox,
    ) {
        let base = f32::from(m.base_mode.bits());
        let p = match self.flavour {
            Flavour::Px4 => [
                base,
                ((m.custom_mode >> 16) & 0xFF) as f32,
                (m.custom_mode >> 24) as f32,
                0.0,
                0.0,
                0.0,
                0.0,
            ],
            Flavour::ArduPilot => [base, m.custom_mode as f32, 0.0, 0.0, 0.0, 0.0, 0.0],
        };
        let result = self.set_mode(p, now, out);
        if self.flavour == Flavour::Px4 {
            self.answer(from, MavCmd::MAV_CMD_DO_SET_MODE, result, out);
        } else {
            self.count_command(result);
        }
    }

    /// DO_REPOSITION (MAVSDK's goto_location, QGroundControl's "go to location"). PX4 wants
    /// exactly the change-mode flag (param2 = 1, else UNSUPPORTED), enters AUTO.LOITER and,
    /// armed, loiters at the target (Commander; Navigator takes the target only armed).
    /// ArduPilot takes it as COMMAND_INT alone, in GUIDED or with the flag, and flies to it
    /// in GUIDED (handle_command_int_do_reposition). PX4 keeps the current latitude and
    /// longitude for NaN (COMMAND_INT: INT32_MAX) and altitude for NaN; ArduPilot refuses
    /// 0, 0 and a relative altitude of 0 (DENIED).
    pub(super) fn reposition(
        &mut self,
        p: [f32; 7],
        int: Option<(MavFrame, i32, i32)>,
        frame: &LocalFrame,
        now: f64,
    ) -> MavResult {
        let flags = p[1];
        match self.flavour {
            Flavour::Px4 if flags != 1.0 => return MavResult::MAV_RESULT_UNSUPPORTED,
            Flavour::ArduPilot if int.is_none() => return MavResult::MAV_RESULT_UNSUPPORTED,
            Flavour::ArduPilot
                if (flags as u32) & 1 == 0 && self.behaviour != Behaviour::External =>
            {
                return MavResult::MAV_RESULT_DENIED;
            }
            _ => {}
        }
        let Some(target) = self.reposition_target(p, int, frame) else {
            return MavResult::MAV_RESULT_DENIED;
        };
        match self.flavour {
            Flavour::Px4 => {
                if self.custom_mode != self.flavour.mode_for(Behaviour::Hold) {
                    self.set_behaviour(
                        Behaviour::Hold,
                        self.flavour.mode_for(Behaviour::Hold),
                        now,
                    );
                }
                if self.armed {
                    self.hold_point = target;
                }
            }
            Flavour::ArduPilot => {
                if self.behaviour != Behaviour::External {
                    self.set_behaviour(
                        Behaviour::External,
                        self.flavour.mode_for(Behaviour::External),
                        now,
                    );
                }
                self.setpoint = Some(Axes::position(target));
                self.last_setpoint = now;
            }
        }
        MavResult::MAV_RESULT_ACCEPTED
    }

    /// DO_REPOSITION's target in world NED, or None where it is no place: a latitude or
    /// longitude out of range, or farther than a setpoint may be. COMMAND_INT carries the
    /// position in x, y (degrees e7) and its frame says whether z is above home;
    /// COMMAND_LONG carries degrees in param5, param6 and an AMSL param7 (PX4's reading).
    #[allow(deprecated)]
    fn reposition_target(
        &self,
        p: [f32; 7],
        int: Option<(MavFrame, i32, i32)>,
        frame: &LocalFrame,
    ) -> Option<crate::Vec3> {
        let (lat0, lon0, alt0) = frame.to_geodetic(self.vehicle.pos);
        let (lat, lon, relative) = match int {
            // PX4's "no position" (MavlinkReceiver turns it into NaN): where it is. To
            // ArduPilot 0, 0 is a position to sanitise, which it refuses.
            Some((_, i32::MAX, i32::MAX)) if self.flavour == Flavour::Px4 => (lat0, lon0, false),
            Some((_, 0, 0)) if self.flavour == Flavour::ArduPilot => return None,
            Some((f, x, y)) => (
                f64::from(x) * 1e-7,
                f64::from(y) * 1e-7,
                matches!(
                    f,
                    MavFrame::MAV_FRAME_GLOBAL_RELATIVE_ALT
                        | MavFrame::MAV_FRAME_GLOBAL_RELATIVE_ALT_INT
                ),
            ),
            None if p[4].is_nan() || p[5].is_nan() => (lat0, lon0, false),
            None => (f64::from(p[4]), f64::from(p[5]), false),
        };
        if !(lat.abs() <= 90.0 && lon.abs() <= 180.0) {
            return None;
        }
        // Location::sanitize also replaces (and refuses) a relative altitude of 0.
        if self.flavour == Flavour::ArduPilot && relative && p[6] == 0.0 {
            return None;
        }
        let alt = match p[6] {
            z if z.is_nan() => alt0,
            z if relative => frame.to_geodetic(self.home).2 + f64::from(z),
            z => f64::from(z),
        };
        let target = frame.to_ned(lat, lon, alt);
        (target.is_finite() && (target - self.home).length() <= MAX_DISTANCE).then_some(target)
    }
}
