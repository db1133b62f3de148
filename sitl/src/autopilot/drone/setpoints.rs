//! SET_POSITION_TARGET_LOCAL_NED read as each autopilot reads it: PX4 per axis
//! (MavlinkReceiver, then PositionControl::_inputValid), ArduPilot by group
//! (GCS_MAVLINK_Copter: position, velocity, acceleration each used whole or not at all).

use mavlink::dialects::common::MavFrame::{self, *};
use mavlink::dialects::common::SET_POSITION_TARGET_LOCAL_NED_DATA;

use super::super::flavour::{Behaviour, Flavour};
use super::Drone;
use crate::Vec3;
use crate::dynamics::Axes;

/// Type-mask bit 10 (bit 9 from zero): the acceleration fields are a force.
const FORCE: u16 = 1 << 9;
/// Type-mask bit 11: yaw ignored.
const YAW_IGNORE: u16 = 1 << 10;
/// A yaw beyond two turns either way is no heading a sender meant (rad).
const MAX_YAW: f32 = 4.0 * std::f32::consts::PI;
/// A position this far from home (m) is no target a sender meant.
pub(super) const MAX_DISTANCE: f32 = 10_000.0;
/// An acceleration beyond 10 g (m/s^2) is none a multirotor flies, nor one a sender meant.
const MAX_ACCELERATION: f32 = 100.0;

/// What the autopilot makes of a setpoint message.
enum Reading {
    /// Targets in the message's frame.
    Targets(Axes),
    /// Not followed, and nothing else changes (PX4: unsupported frame, force, no field).
    Ignored,
    /// Not followed, and the vehicle stops: PX4's position controller on a setpoint with
    /// an axis it cannot fly ("Failsafe: stop and wait"), ArduPilot's guided mode on a
    /// combination or frame it does not take ("input is not valid so stop").
    Stop,
}

impl Drone {
    /// Takes a SET_POSITION_TARGET_LOCAL_NED addressed to us.
    pub(super) fn position_target(&mut self, s: &SET_POSITION_TARGET_LOCAL_NED_DATA, now: f64) {
        let mask = s.type_mask.bits();
        let reading = match self.flavour {
            Flavour::Px4 => px4_reading(s),
            Flavour::ArduPilot => ardupilot_reading(s),
        };
        let raw = match reading {
            Reading::Targets(t) => t,
            Reading::Ignored => {
                self.counters.unsupported_setpoints += 1;
                tracing::warn!(sysid = self.sysid, mask, frame = ?s.coordinate_frame, "unsupported setpoint ignored");
                return;
            }
            Reading::Stop => {
                self.counters.unsupported_setpoints += 1;
                tracing::warn!(sysid = self.sysid, mask, frame = ?s.coordinate_frame, "unflyable setpoint: stopping");
                let stop = match self.flavour {
                    Flavour::Px4 => Axes::velocity(Vec3::ZERO),
                    Flavour::ArduPilot => Axes::position(self.vehicle.pos),
                };
                self.follow(stop, now);
                return;
            }
        };
        let yaw_used = mask & YAW_IGNORE == 0;
        // A NaN yaw is "no yaw" to PX4 and kept as such; a huge one is no heading at all.
        if !self.sensible(&raw) || (yaw_used && s.yaw.abs() > MAX_YAW) {
            self.counters.absurd_setpoints += 1;
            tracing::warn!(
                sysid = self.sysid,
                ?raw,
                yaw = s.yaw,
                "absurd setpoint refused"
            );
            return;
        }
        self.counters.setpoints += 1;
        // Turned by the heading it has now, before the setpoint's own yaw takes effect.
        let world = self.to_world(raw, s.coordinate_frame);
        self.follow(world, now);
        // The heading follows only a setpoint that is flown (OFFBOARD, GUIDED).
        if yaw_used && s.yaw.is_finite() && self.behaviour == Behaviour::External {
            // ArduPilot takes a body frame's yaw as relative to the heading; PX4 never does.
            let relative = self.flavour == Flavour::ArduPilot && is_body(s.coordinate_frame);
            self.yaw = wrap_pi(if relative { self.yaw + s.yaw } else { s.yaw });
        }
    }

    /// Makes `t` the target, as far as the mode takes one: ArduPilot only in GUIDED, PX4
    /// buffering it for OFFBOARD.
    fn follow(&mut self, t: Axes, now: f64) {
        self.last_setpoint = now;
        if self.flavour == Flavour::Px4 || self.behaviour == Behaviour::External {
            self.setpoint = Some(t);
        }
    }

    /// Whether the targets are numbers a sender can have meant.
    fn sensible(&self, t: &Axes) -> bool {
        let length = |a: &[Option<f32>; 3]| Vec3::from_array(a.map(|x| x.unwrap_or(0.0))).length();
        t.is_valid()
            && length(&t.pos) <= MAX_DISTANCE
            && length(&t.vel) <= self.cfg.max_setpoint_speed
            && length(&t.acc) <= MAX_ACCELERATION
    }

    /// `t`, read in `frame`, in world NED: positions from home (local), from here
    /// (offsets), turned by the heading (body frames, as are their velocities and
    /// accelerations).
    fn to_world(&self, t: Axes, frame: MavFrame) -> Axes {
        let (sy, cy) = self.yaw.sin_cos();
        let turn = |a: [Option<f32>; 3]| match (is_body(frame), a) {
            (true, [Some(x), Some(y), z]) => [Some(cy * x - sy * y), Some(sy * x + cy * y), z],
            _ => a,
        };
        let origin = if frame == MAV_FRAME_LOCAL_NED {
            self.home
        } else {
            self.vehicle.pos
        };
        let pos = turn(t.pos);
        Axes {
            pos: std::array::from_fn(|i| pos[i].map(|x| x + origin[i])),
            vel: turn(t.vel),
            acc: turn(t.acc),
        }
    }
}

/// Whether `frame` is one of the (deprecated, but still taken) body frames.
#[allow(deprecated)]
fn is_body(frame: MavFrame) -> bool {
    matches!(frame, MAV_FRAME_BODY_NED | MAV_FRAME_BODY_OFFSET_NED)
}

/// The fields of one group (position 0, velocity 3, acceleration 6 bits up) the mask keeps.
fn group(mask: u16, shift: u16, values: [f32; 3]) -> [Option<f32>; 3] {
    std::array::from_fn(|i| (mask & (1 << (shift + i as u16)) == 0).then_some(values[i]))
}

/// The message's three groups, per axis as its mask keeps them.
fn fields(s: &SET_POSITION_TARGET_LOCAL_NED_DATA) -> Axes {
    let mask = s.type_mask.bits();
    Axes {
        pos: group(mask, 0, [s.x, s.y, s.z]),
        vel: group(mask, 3, [s.vx, s.vy, s.vz]),
        acc: group(mask, 6, [s.afx, s.afy, s.afz]),
    }
}

/// PX4: each axis as its bits say in LOCAL_NED; BODY_NED drops positions and takes
/// velocity and acceleration only whole. The position controller then needs a target on
/// every axis and x and y of the same kind.
#[allow(deprecated)]
fn px4_reading(s: &SET_POSITION_TARGET_LOCAL_NED_DATA) -> Reading {
    let mut t = fields(s);
    match s.coordinate_frame {
        MAV_FRAME_LOCAL_NED => {}
        MAV_FRAME_BODY_NED => {
            t.pos = [None; 3];
            let whole = |a: [Option<f32>; 3]| if a.contains(&None) { [None; 3] } else { a };
            t.vel = whole(t.vel);
            t.acc = whole(t.acc);
        }
        _ => return Reading::Ignored,
    }
    let used = |a: &[Option<f32>; 3]| a.iter().any(Option::is_some);
    let force = s.type_mask.bits() & FORCE != 0;
    if (used(&t.acc) && force) || !(used(&t.pos) || used(&t.vel) || used(&t.acc)) {
        return Reading::Ignored;
    }
    let paired = |a: &[Option<f32>; 3]| a[0].is_some() == a[1].is_some();
    let every_axis = (0..3).all(|i| t.pos[i].or(t.vel[i]).or(t.acc[i]).is_some());
    if every_axis && paired(&t.pos) && paired(&t.vel) && paired(&t.acc) {
        Reading::Targets(t)
    } else {
        Reading::Stop
    }
}

/// ArduPilot: a group with any bit set is ignored whole; position with velocity (and any
/// acceleration), velocity (and any acceleration), acceleration alone or position alone; an
/// acceleration that is a force stops it.
#[allow(deprecated)]
fn ardupilot_reading(s: &SET_POSITION_TARGET_LOCAL_NED_DATA) -> Reading {
    if !matches!(
        s.coordinate_frame,
        MAV_FRAME_LOCAL_NED
            | MAV_FRAME_LOCAL_OFFSET_NED
            | MAV_FRAME_BODY_NED
            | MAV_FRAME_BODY_OFFSET_NED
    ) {
        return Reading::Stop;
    }
    let mut t = fields(s);
    for a in [&mut t.pos, &mut t.vel, &mut t.acc] {
        if a.contains(&None) {
            *a = [None; 3];
        }
    }
    // ArduCopter checks this first: a force is no acceleration it can fly.
    if t.acc[0].is_some() && s.type_mask.bits() & FORCE != 0 {
        return Reading::Stop;
    }
    let [pos, vel, acc] = [t.pos, t.vel, t.acc].map(|a| a[0].is_some());
    match (pos, vel, acc) {
        (_, true, _) | (false, false, true) | (true, false, false) => Reading::Targets(t),
        _ => Reading::Stop,
    }
}

/// The angle in (-pi, pi].
fn wrap_pi(a: f32) -> f32 {
    let w = (a + std::f32::consts::PI).rem_euclid(std::f32::consts::TAU) - std::f32::consts::PI;
    if w <= -std::f32::consts::PI {
        w + std::f32::consts::TAU
    } else {
        w
    }
}

#[cfg(test)]
mod tests;
