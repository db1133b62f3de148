//! One simulated autopilot: it takes commands and setpoints, runs its flight modes and
//! failsafes on a [`Vehicle`], and produces the telemetry a real PX4 or ArduPilot sends.

use mavlink::MavHeader;
use mavlink::dialects::common::*;
use serde::{Deserialize, Serialize};

use super::flavour::{Behaviour, Flavour, ModeRefusal, px4};
use super::geo::LocalFrame;
use crate::Vec3;
use crate::dynamics::{Command, Vehicle};
use crate::geometry::{RangeSensor, World};

/// What a PX4 drone does when offboard setpoints stop (COM_OBL_RC_ACT).
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum FailsafeAction {
    /// Hold position (AUTO.LOITER).
    Hold,
    /// Land in place.
    Land,
    /// Return to home and land.
    Return,
}

/// Autopilot parameters (the PX4/ArduPilot parameters they stand for in brackets).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct AutopilotConfig {
    /// Offboard setpoint loss timeout, s (COM_OF_LOSS_T).
    pub offboard_loss_timeout: f32,
    /// Action on offboard loss (COM_OBL_RC_ACT).
    pub offboard_loss_action: FailsafeAction,
    /// ArduPilot: a GUIDED velocity target expires after this, s (GUID_TIMEOUT).
    pub guided_timeout: f32,
    /// Default takeoff altitude above home, m (MIS_TAKEOFF_ALT).
    pub takeoff_altitude: f32,
    /// Return altitude above home, m (RTL_RETURN_ALT / RTL_ALT).
    pub rtl_altitude: f32,
    /// A collision crashes the drone (disarm, fall); otherwise it is only counted.
    pub crash_on_collision: bool,
    /// Auto-disarm this long after landing, s (COM_DISARM_LAND).
    pub disarm_after_land: f32,
    /// Auto-disarm when armed on the ground without taking off, s (COM_DISARM_PRFLT).
    pub disarm_preflight: f32,
    /// Setpoint speeds above this (m/s) are refused as absurd.
    pub max_setpoint_speed: f32,
}

impl Default for AutopilotConfig {
    fn default() -> Self {
        Self {
            offboard_loss_timeout: 1.0,
            offboard_loss_action: FailsafeAction::Hold,
            guided_timeout: 3.0,
            takeoff_altitude: 2.5,
            rtl_altitude: 15.0,
            crash_on_collision: true,
            disarm_after_land: 2.0,
            disarm_preflight: 10.0,
            max_setpoint_speed: 30.0,
        }
    }
}

/// A setpoint in world NED.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum Setpoint {
    /// Velocity (m/s).
    Velocity(Vec3),
    /// Position (m).
    Position(Vec3),
    /// Position with velocity feed-forward.
    PositionVelocity(Vec3, Vec3),
}

/// Per-drone counters beyond the link's framing counters.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize)]
pub struct DroneCounters {
    /// Commands handled (acknowledged).
    pub commands: u64,
    /// Commands refused (denied, temporarily rejected, unsupported).
    pub refused_commands: u64,
    /// Messages addressed to another system, ignored.
    pub foreign: u64,
    /// Setpoints accepted.
    pub setpoints: u64,
    /// Setpoints refused for NaN or absurd values.
    pub absurd_setpoints: u64,
    /// Setpoints with a type mask or frame we do not support, ignored.
    pub unsupported_setpoints: u64,
    /// Collisions with obstacles.
    pub obstacle_collisions: u64,
    /// Collisions with other drones.
    pub drone_collisions: u64,
    /// Failsafes triggered.
    pub failsafes: u64,
}

/// Messages produced while handling input or ticking: replies go to the link the request
/// came from, the rest to every link.
#[derive(Debug, Default)]
pub struct Outbox {
    /// For the requesting link.
    pub reply: Vec<MavMessage>,
    /// For every link.
    pub broadcast: Vec<MavMessage>,
}

/// One simulated autopilot and its vehicle.
pub struct Drone {
    /// Index in the swarm.
    pub index: usize,
    /// MAV_SYS_ID.
    pub sysid: u8,
    /// PX4 or ArduPilot.
    pub flavour: Flavour,
    cfg: AutopilotConfig,
    /// The airframe.
    pub vehicle: Vehicle,
    /// EKF origin and home (world NED; the drone's start on the ground).
    pub home: Vec3,
    custom_mode: u32,
    behaviour: Behaviour,
    armed: bool,
    crashed: bool,
    hold_point: Vec3,
    takeoff_target: f32,
    /// Altitude (m above ground) of the return, fixed when RTL starts.
    return_alt: f32,
    /// RTL has climbed and is flying home.
    return_cruising: bool,
    setpoint: Option<Setpoint>,
    last_setpoint: f64,
    last_cmd: Option<Command>,
    airborne_once: bool,
    armed_at: f64,
    grounded_since: Option<f64>,
    yaw: f32,
    /// Counters.
    pub counters: DroneCounters,
}

/// Age beyond which the last setpoint no longer proves life (s).
const STREAM_FRESH: f64 = 0.5;

impl Drone {
    /// A disarmed drone on the ground at `home`.
    pub fn new(
        index: usize,
        sysid: u8,
        flavour: Flavour,
        cfg: AutopilotConfig,
        vehicle: Vehicle,
    ) -> Self {
        let home = vehicle.pos;
        Self {
            index,
            sysid,
            flavour,
            cfg,
            vehicle,
            home,
            custom_mode: flavour.boot_mode(),
            behaviour: Behaviour::Hold,
            armed: false,
            crashed: false,
            hold_point: home,
            takeoff_target: 0.0,
            return_alt: 0.0,
            return_cruising: false,
            setpoint: None,
            last_setpoint: f64::NEG_INFINITY,
            last_cmd: None,
            airborne_once: false,
            armed_at: 0.0,
            grounded_since: None,
            yaw: 0.0,
            counters: DroneCounters::default(),
        }
    }

    /// Whether the motors are armed.
    pub fn armed(&self) -> bool {
        self.armed
    }

    /// Whether it has crashed.
    pub fn crashed(&self) -> bool {
        self.crashed
    }

    /// HEARTBEAT.custom_mode.
    pub fn custom_mode(&self) -> u32 {
        self.custom_mode
    }

    /// What the current mode does.
    pub fn behaviour(&self) -> Behaviour {
        self.behaviour
    }

    /// The mode's name.
    pub fn mode_name(&self) -> String {
        self.flavour.mode_name(self.custom_mode)
    }

    /// The setpoint in force, if any.
    pub fn setpoint(&self) -> Option<Setpoint> {
        self.setpoint
    }

    /// Whether setpoints prove life: one arrived within the last 0.5 s, i.e. the stream
    /// runs at 2 Hz or more. This is PX4's actual check (its offboard control mode must be
    /// fresher than 0.5 s), and MAVSDK relies on it: it sends one setpoint, starts its 20 Hz
    /// stream and requests OFFBOARD at once.
    pub fn setpoints_streaming(&self, now: f64) -> bool {
        now - self.last_setpoint <= STREAM_FRESH
    }

    fn on_ground(&self) -> bool {
        self.vehicle.altitude() < 0.05
    }

    fn text(&self, out: &mut Outbox, severity: MavSeverity, text: &str) {
        tracing::info!(sysid = self.sysid, "{text}");
        out.broadcast.push(statustext(severity, text));
    }

    fn set_behaviour(&mut self, b: Behaviour, custom: u32, now: f64) {
        self.custom_mode = custom;
        self.behaviour = b;
        self.hold_point = self.vehicle.pos;
        if b == Behaviour::Takeoff {
            // The default; an explicit NAV_TAKEOFF sets its own right after.
            self.takeoff_target = self.home_alt_target(self.cfg.takeoff_altitude);
        }
        if b == Behaviour::Return {
            self.return_alt = self
                .home_alt_target(self.cfg.rtl_altitude)
                .max(self.vehicle.altitude());
            self.return_cruising = false;
        }
        if b != Behaviour::External && self.flavour == Flavour::ArduPilot {
            self.setpoint = None;
        }
        let _ = now;
    }

    /// Altitude (m above ground) of `above_home` metres above home.
    fn home_alt_target(&self, above_home: f32) -> f32 {
        -self.home.z + above_home
    }

    /// Handles one message from `from`. Returns nothing; replies land in `out`.
    pub fn handle(
        &mut self,
        from: MavHeader,
        msg: &MavMessage,
        now: f64,
        frame: &LocalFrame,
        out: &mut Outbox,
    ) {
        match msg {
            MavMessage::COMMAND_LONG(c) => {
                if !self.for_me(c.target_system, c.target_component) {
                    return;
                }
                let p = [
                    c.param1, c.param2, c.param3, c.param4, c.param5, c.param6, c.param7,
                ];
                self.command(from, c.command, p, None, now, frame, out);
            }
            MavMessage::COMMAND_INT(c) => {
                if !self.for_me(c.target_system, c.target_component) {
                    return;
                }
                let p = [
                    c.param1, c.param2, c.param3, c.param4, c.x as f32, c.y as f32, c.z,
                ];
                self.command(
                    from,
                    c.command,
                    p,
                    Some((c.frame, c.x, c.y)),
                    now,
                    frame,
                    out,
                );
            }
            MavMessage::PARAM_REQUEST_LIST(r)
                if self.for_me(r.target_system, r.target_component) =>
            {
                for i in 0..super::params::count(self.flavour) {
                    out.reply
                        .extend(super::params::value(self.flavour, &self.cfg, self.sysid, i));
                }
            }
            MavMessage::PARAM_REQUEST_READ(r)
                if self.for_me(r.target_system, r.target_component) =>
            {
                let name = r
                    .param_id
                    .to_str()
                    .unwrap_or("")
                    .trim_end_matches('\0')
                    .to_string();
                let i = if r.param_index >= 0 {
                    Some(r.param_index as usize)
                } else {
                    super::params::index_of(self.flavour, &name)
                };
                out.reply.extend(
                    i.and_then(|i| super::params::value(self.flavour, &self.cfg, self.sysid, i)),
                );
            }
            MavMessage::PARAM_SET(r) if self.for_me(r.target_system, r.target_component) => {
                let name = r
                    .param_id
                    .to_str()
                    .unwrap_or("")
                    .trim_end_matches('\0')
                    .to_string();
                // The reply carries the value now in force, accepted or not.
                if let Some(i) = super::params::set(
                    self.flavour,
                    &mut self.cfg,
                    &name,
                    r.param_value,
                    r.param_type,
                ) {
                    out.broadcast.extend(super::params::value(
                        self.flavour,
                        &self.cfg,
                        self.sysid,
                        i,
                    ));
                }
            }
            MavMessage::SET_POSITION_TARGET_LOCAL_NED(s) => {
                if !self.for_me(s.target_system, s.target_component) {
                    return;
                }
                self.position_target(s, now);
            }
            _ => {}
        }
    }

    fn for_me(&mut self, system: u8, component: u8) -> bool {
        let ok = (system == 0 || system == self.sysid) && (component == 0 || component == 1);
        if !ok {
            self.counters.foreign += 1;
        }
        ok
    }

    #[allow(clippy::too_many_arguments)]
    fn command(
        &mut self,
        from: MavHeader,
        cmd: MavCmd,
        p: [f32; 7],
        int: Option<(MavFrame, i32, i32)>,
        now: f64,
        frame: &LocalFrame,
        out: &mut Outbox,
    ) {
        let _ = int;
        let result = match cmd {
            MavCmd::MAV_CMD_COMPONENT_ARM_DISARM => {
                self.arm_disarm(p[0] > 0.5, p[1] == 21196.0, now, out)
            }
            MavCmd::MAV_CMD_DO_SET_MODE => self.set_mode(p, now, out),
            MavCmd::MAV_CMD_NAV_TAKEOFF => self.takeoff(p[6], int.map(|i| i.0), now, frame, out),
            MavCmd::MAV_CMD_NAV_LAND => self.enter_auto(Behaviour::Land, now),
            MavCmd::MAV_CMD_NAV_RETURN_TO_LAUNCH => self.enter_auto(Behaviour::Return, now),
            _ => MavResult::MAV_RESULT_UNSUPPORTED,
        };
        out.reply.push(ack(from, cmd, result));
        self.counters.commands += 1;
        if result != MavResult::MAV_RESULT_ACCEPTED {
            self.counters.refused_commands += 1;
        }
    }

    /// NAV_LAND / NAV_RETURN_TO_LAUNCH: nothing to do for a disarmed drone on the ground.
    fn enter_auto(&mut self, b: Behaviour, now: f64) -> MavResult {
        if self.on_ground() && !self.armed {
            return MavResult::MAV_RESULT_DENIED;
        }
        self.set_behaviour(b, self.flavour.mode_for(b), now);
        MavResult::MAV_RESULT_ACCEPTED
    }

    fn arm_disarm(&mut self, arm: bool, force: bool, now: f64, out: &mut Outbox) -> MavResult {
        if arm {
            if self.armed {
                return MavResult::MAV_RESULT_ACCEPTED;
            }
            if self.crashed {
                self.text(
                    out,
                    MavSeverity::MAV_SEVERITY_CRITICAL,
                    "Arming denied: vehicle crashed",
                );
                return MavResult::MAV_RESULT_DENIED;
            }
            let refusal = match (self.flavour, self.behaviour) {
                (Flavour::Px4, Behaviour::External) if !self.setpoints_streaming(now) => Some((
                    MavResult::MAV_RESULT_TEMPORARILY_REJECTED,
                    "Arming denied: offboard signal lost",
                )),
                (_, Behaviour::Land | Behaviour::Return) if self.on_ground() => Some((
                    MavResult::MAV_RESULT_DENIED,
                    "Arming denied: mode not armable",
                )),
                _ => None,
            };
            if let Some((r, why)) = refusal {
                self.text(out, MavSeverity::MAV_SEVERITY_CRITICAL, why);
                return r;
            }
            self.armed = true;
            self.armed_at = now;
            self.airborne_once = !self.on_ground();
            self.grounded_since = None;
            self.hold_point = self.vehicle.pos;
            self.text(
                out,
                MavSeverity::MAV_SEVERITY_INFO,
                "Armed by external command",
            );
            MavResult::MAV_RESULT_ACCEPTED
        } else {
            if !self.armed {
                return MavResult::MAV_RESULT_ACCEPTED;
            }
            if !self.on_ground() && !force {
                self.text(
                    out,
                    MavSeverity::MAV_SEVERITY_CRITICAL,
                    "Disarming denied: not landed",
                );
                return MavResult::MAV_RESULT_DENIED;
            }
            self.disarm(out, "Disarmed by external command");
            MavResult::MAV_RESULT_ACCEPTED
        }
    }

    fn disarm(&mut self, out: &mut Outbox, why: &str) {
        self.armed = false;
        self.setpoint = None;
        self.takeoff_target = 0.0;
        // PX4 falls back to a mode that allows arming again.
        if self.flavour == Flavour::Px4
            && matches!(
                self.behaviour,
                Behaviour::Land | Behaviour::Return | Behaviour::Takeoff
            )
        {
            self.custom_mode = self.flavour.mode_for(Behaviour::Hold);
            self.behaviour = Behaviour::Hold;
        }
        self.text(out, MavSeverity::MAV_SEVERITY_INFO, why);
    }

    fn set_mode(&mut self, p: [f32; 7], now: f64, out: &mut Outbox) -> MavResult {
        if (p[0] as u32) & 1 == 0 {
            // Only custom modes mean anything to PX4 and ArduPilot.
            return MavResult::MAV_RESULT_UNSUPPORTED;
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
                MavResult::MAV_RESULT_DENIED
            }
            Err(ModeRefusal::Unknown) => MavResult::MAV_RESULT_DENIED,
        }
    }

    // The *_INT frames are deprecated synonyms that older senders still use.
    #[allow(deprecated)]
    fn takeoff(
        &mut self,
        param7: f32,
        int_frame: Option<MavFrame>,
        now: f64,
        frame: &LocalFrame,
        out: &mut Outbox,
    ) -> MavResult {
        // PX4 reads param7 (COMMAND_LONG) as AMSL (NaN: MIS_TAKEOFF_ALT above home);
        // ArduPilot as metres above home. A COMMAND_INT says which by its frame. Both become
        // metres above the world's ground here.
        use MavFrame::*;
        let amsl = match int_frame {
            Some(MAV_FRAME_GLOBAL_RELATIVE_ALT | MAV_FRAME_GLOBAL_RELATIVE_ALT_INT) => false,
            Some(MAV_FRAME_GLOBAL | MAV_FRAME_GLOBAL_INT) => true,
            _ => self.flavour == Flavour::Px4,
        };
        let from_amsl = |alt: f32| {
            let (lat, lon, _) = frame.to_geodetic(self.home);
            -frame.to_ned(lat, lon, f64::from(alt)).z
        };
        let target = match self.flavour {
            Flavour::Px4 if param7.is_nan() => self.home_alt_target(self.cfg.takeoff_altitude),
            Flavour::Px4 if amsl => from_amsl(param7),
            Flavour::Px4 => self.home_alt_target(param7),
            Flavour::ArduPilot => {
                if !matches!(self.behaviour, Behaviour::External | Behaviour::Takeoff) {
                    self.text(
                        out,
                        MavSeverity::MAV_SEVERITY_WARNING,
                        "Takeoff: not in GUIDED",
                    );
                    return MavResult::MAV_RESULT_DENIED;
                }
                if !self.armed {
                    self.text(
                        out,
                        MavSeverity::MAV_SEVERITY_WARNING,
                        "Takeoff: motors not armed",
                    );
                    return MavResult::MAV_RESULT_TEMPORARILY_REJECTED;
                }
                if amsl {
                    from_amsl(param7)
                } else {
                    self.home_alt_target(param7)
                }
            }
        };
        if !target.is_finite() || target > 1000.0 {
            return MavResult::MAV_RESULT_DENIED;
        }
        if self.crashed {
            return MavResult::MAV_RESULT_DENIED;
        }
        if target <= self.vehicle.altitude() + 0.1 && !self.on_ground() {
            self.text(
                out,
                MavSeverity::MAV_SEVERITY_INFO,
                "Already higher than takeoff altitude",
            );
        }
        self.takeoff_target = target;
        let custom = self.flavour.mode_for(Behaviour::Takeoff);
        self.set_behaviour(Behaviour::Takeoff, custom, now);
        self.takeoff_target = target;
        MavResult::MAV_RESULT_ACCEPTED
    }

    // BODY_NED and BODY_OFFSET_NED are deprecated in the spec but are what PX4 and
    // ArduPilot accept.
    #[allow(deprecated)]
    fn position_target(&mut self, s: &SET_POSITION_TARGET_LOCAL_NED_DATA, now: f64) {
        let mask = s.type_mask.bits();
        let pos_ignored = mask & 0b111 == 0b111;
        let pos_used = mask & 0b111 == 0;
        let vel_ignored = mask & 0b111000 == 0b111000;
        let vel_used = mask & 0b111000 == 0;
        let acc_ignored = mask & 0b1_1100_0000 == 0b1_1100_0000;
        let shape_ok = acc_ignored
            && (pos_used || pos_ignored)
            && (vel_used || vel_ignored)
            && (pos_used || vel_used);
        use mavlink::dialects::common::MavFrame::*;
        let frame_ok = match self.flavour {
            Flavour::Px4 => matches!(s.coordinate_frame, MAV_FRAME_LOCAL_NED | MAV_FRAME_BODY_NED),
            Flavour::ArduPilot => {
                matches!(
                    s.coordinate_frame,
                    MAV_FRAME_LOCAL_NED
                        | MAV_FRAME_LOCAL_OFFSET_NED
                        | MAV_FRAME_BODY_NED
                        | MAV_FRAME_BODY_OFFSET_NED
                )
            }
        };
        if !shape_ok || !frame_ok {
            self.counters.unsupported_setpoints += 1;
            tracing::warn!(sysid = self.sysid, mask, frame = ?s.coordinate_frame, "unsupported setpoint ignored");
            return;
        }
        let p = Vec3::new(s.x, s.y, s.z);
        let v = Vec3::new(s.vx, s.vy, s.vz);
        if (pos_used && !p.is_finite())
            || (vel_used && !v.is_finite())
            || (vel_used && v.length() > self.cfg.max_setpoint_speed)
            || (pos_used && p.length() > 10_000.0)
        {
            self.counters.absurd_setpoints += 1;
            tracing::warn!(sysid = self.sysid, ?p, ?v, "absurd setpoint refused");
            return;
        }
        // Into world NED. Body frames turn by the heading; offsets are from where we are.
        let (sy, cy) = self.yaw.sin_cos();
        let rot = |x: Vec3| Vec3::new(cy * x.x - sy * x.y, sy * x.x + cy * x.y, x.z);
        let (pw, vw) = match s.coordinate_frame {
            MAV_FRAME_LOCAL_NED => (p + self.home, v),
            MAV_FRAME_LOCAL_OFFSET_NED => (p + self.vehicle.pos, v),
            _ => (rot(p) + self.vehicle.pos, rot(v)),
        };
        let sp = match (pos_used, vel_used) {
            (true, true) => Setpoint::PositionVelocity(pw, vw),
            (true, false) => Setpoint::Position(pw),
            _ => Setpoint::Velocity(vw),
        };
        if mask & 1024 == 0 && s.yaw.is_finite() {
            self.yaw = s.yaw;
        }
        self.last_setpoint = now;
        self.counters.setpoints += 1;
        // ArduPilot acts on targets only in GUIDED; PX4 buffers them for OFFBOARD.
        if self.flavour == Flavour::Px4 || self.behaviour == Behaviour::External {
            self.setpoint = Some(sp);
        }
    }

    /// Runs the mode logic at simulation time `now` and commands the vehicle.
    pub fn tick(&mut self, now: f64, out: &mut Outbox) {
        let on_ground = self.on_ground();
        if !on_ground && self.armed {
            self.airborne_once = true;
        }
        // Failsafes on a lost setpoint stream.
        if self.armed && self.behaviour == Behaviour::External {
            let age = now - self.last_setpoint;
            match self.flavour {
                Flavour::Px4 if age > f64::from(self.cfg.offboard_loss_timeout) && !on_ground => {
                    let (b, what) = match self.cfg.offboard_loss_action {
                        FailsafeAction::Hold => (Behaviour::Hold, "holding"),
                        FailsafeAction::Land => (Behaviour::Land, "landing"),
                        FailsafeAction::Return => (Behaviour::Return, "returning"),
                    };
                    self.counters.failsafes += 1;
                    self.set_behaviour(b, self.flavour.mode_for(b), now);
                    self.text(
                        out,
                        MavSeverity::MAV_SEVERITY_WARNING,
                        &format!("Failsafe activated: offboard signal lost, {what}"),
                    );
                }
                Flavour::ArduPilot
                    if matches!(self.setpoint, Some(Setpoint::Velocity(_)))
                        && age > f64::from(self.cfg.guided_timeout) =>
                {
                    // GUID_TIMEOUT: stop, stay in GUIDED.
                    self.setpoint = None;
                    self.hold_point = self.vehicle.pos;
                    self.counters.failsafes += 1;
                    self.text(
                        out,
                        MavSeverity::MAV_SEVERITY_WARNING,
                        "Guided velocity target timed out: stopping",
                    );
                }
                _ => {}
            }
        }
        // Auto-disarm on the ground.
        if self.armed && on_ground {
            let since = *self.grounded_since.get_or_insert(now);
            if self.airborne_once && now - since >= f64::from(self.cfg.disarm_after_land) {
                self.disarm(out, "Disarmed by auto disarm on land");
                self.airborne_once = false;
            } else if !self.airborne_once
                && now - self.armed_at >= f64::from(self.cfg.disarm_preflight)
                && self.behaviour != Behaviour::Takeoff
            {
                self.disarm(out, "Disarmed by auto preflight disarming");
            }
        } else {
            self.grounded_since = None;
        }
        let cmd = self.vehicle_command(out, now);
        if self.last_cmd != Some(cmd) {
            // Finite by construction: setpoints were checked on arrival.
            let _ = self.vehicle.command(cmd);
            self.last_cmd = Some(cmd);
        }
    }

    fn vehicle_command(&mut self, out: &mut Outbox, now: f64) -> Command {
        if !self.armed || self.crashed {
            return Command::Idle;
        }
        let pos = self.vehicle.pos;
        match self.behaviour {
            Behaviour::Hold => Command::Position(self.hold_point),
            Behaviour::Brake => {
                if self.vehicle.vel.length() < 0.1 {
                    self.hold_point = pos;
                    self.behaviour = Behaviour::Hold;
                }
                Command::Velocity(Vec3::ZERO)
            }
            Behaviour::External => match self.setpoint {
                Some(Setpoint::Velocity(v)) => Command::Velocity(v),
                Some(Setpoint::Position(p)) => Command::Position(p),
                Some(Setpoint::PositionVelocity(p, v)) => Command::PositionVelocity(p, v),
                None => Command::Position(self.hold_point),
            },
            Behaviour::Takeoff => {
                if self.vehicle.altitude() >= self.takeoff_target - 0.1 {
                    self.hold_point = Vec3::new(
                        pos.x,
                        pos.y,
                        -self.takeoff_target.max(self.vehicle.altitude()),
                    );
                    let b = if self.flavour == Flavour::Px4 {
                        Behaviour::Hold
                    } else {
                        Behaviour::External
                    };
                    self.custom_mode = self.flavour.mode_for(b);
                    self.behaviour = b;
                    self.setpoint = None;
                    self.text(out, MavSeverity::MAV_SEVERITY_INFO, "Takeoff complete");
                    let _ = now;
                    Command::Position(self.hold_point)
                } else {
                    Command::Takeoff(self.takeoff_target)
                }
            }
            Behaviour::Land => Command::Land,
            Behaviour::Return => {
                let alt = self.return_alt;
                let far = (pos - self.home).truncate().length() > 1.0;
                if far && !self.return_cruising && self.vehicle.altitude() < alt - 0.3 {
                    // Climb first, where RTL started.
                    Command::Position(Vec3::new(self.hold_point.x, self.hold_point.y, -alt))
                } else if far {
                    self.return_cruising = true;
                    Command::Position(Vec3::new(self.home.x, self.home.y, -alt))
                } else {
                    Command::Land
                }
            }
        }
    }

    /// Reports a collision found by the physics; crashes the drone when so configured.
    pub fn on_collision(&mut self, with_drone: bool, out: &mut Outbox) {
        if with_drone {
            self.counters.drone_collisions += 1;
        } else {
            self.counters.obstacle_collisions += 1;
        }
        if self.cfg.crash_on_collision && !self.crashed && self.armed {
            self.crashed = true;
            self.armed = false;
            self.setpoint = None;
            let what = if with_drone {
                "another drone"
            } else {
                "an obstacle"
            };
            self.text(
                out,
                MavSeverity::MAV_SEVERITY_CRITICAL,
                &format!("Crash detected: collided with {what}, motors off"),
            );
            let _ = self.vehicle.command(Command::Idle);
            self.last_cmd = Some(Command::Idle);
        }
    }

    /// Landed state as EXTENDED_SYS_STATE reports it.
    pub fn landed_state(&self) -> MavLandedState {
        if self.on_ground() && self.vehicle.vel.length() < 0.2 {
            MavLandedState::MAV_LANDED_STATE_ON_GROUND
        } else if self.armed && self.behaviour == Behaviour::Takeoff {
            MavLandedState::MAV_LANDED_STATE_TAKEOFF
        } else if self.armed
            && (self.behaviour == Behaviour::Land
                || (self.behaviour == Behaviour::Return
                    && (self.vehicle.pos - self.home).truncate().length() <= 1.0))
        {
            MavLandedState::MAV_LANDED_STATE_LANDING
        } else {
            MavLandedState::MAV_LANDED_STATE_IN_AIR
        }
    }

    /// The telemetry message `id`, if this autopilot produces it.
    pub fn message(
        &self,
        id: u32,
        now: f64,
        frame: &LocalFrame,
        world: &World,
        sensor: &RangeSensor,
    ) -> Option<MavMessage> {
        let boot_ms = (now * 1000.0) as u32;
        let v = &self.vehicle;
        let local = v.pos - self.home;
        Some(match id {
            0 => MavMessage::HEARTBEAT(self.heartbeat()),
            1 => MavMessage::SYS_STATUS(self.sys_status()),
            2 => MavMessage::SYSTEM_TIME(SYSTEM_TIME_DATA {
                time_unix_usec: std::time::SystemTime::now()
                    .duration_since(std::time::UNIX_EPOCH)
                    .map_or(0, |d| d.as_micros() as u64),
                time_boot_ms: boot_ms,
            }),
            30 => {
                // Tilt from the horizontal acceleration, heading from the yaw setpoint.
                let g = 9.81;
                let (sy, cy) = self.yaw.sin_cos();
                let (ax, ay) = (
                    cy * v.accel.x + sy * v.accel.y,
                    -sy * v.accel.x + cy * v.accel.y,
                );
                MavMessage::ATTITUDE(ATTITUDE_DATA {
                    time_boot_ms: boot_ms,
                    roll: (ay / g).atan(),
                    pitch: -(ax / g).atan(),
                    yaw: self.yaw,
                    ..Default::default()
                })
            }
            32 => MavMessage::LOCAL_POSITION_NED(LOCAL_POSITION_NED_DATA {
                time_boot_ms: boot_ms,
                x: local.x,
                y: local.y,
                z: local.z,
                vx: v.vel.x,
                vy: v.vel.y,
                vz: v.vel.z,
            }),
            33 => {
                let (lat, lon, alt) = frame.to_geodetic(v.pos);
                let hdg = (self.yaw.to_degrees().rem_euclid(360.0) * 100.0) as u16;
                MavMessage::GLOBAL_POSITION_INT(GLOBAL_POSITION_INT_DATA {
                    time_boot_ms: boot_ms,
                    lat: (lat * 1e7).round() as i32,
                    lon: (lon * 1e7).round() as i32,
                    alt: (alt * 1000.0).round() as i32,
                    relative_alt: ((v.pos.z - self.home.z) * -1000.0).round() as i32,
                    vx: (v.vel.x * 100.0).round() as i16,
                    vy: (v.vel.y * 100.0).round() as i16,
                    vz: (v.vel.z * 100.0).round() as i16,
                    hdg,
                })
            }
            85 => {
                let (mask, p, vel) = match (self.behaviour, self.setpoint) {
                    (Behaviour::External, Some(Setpoint::Velocity(vv))) => {
                        (3527u16, Vec3::ZERO, vv)
                    }
                    (Behaviour::External, Some(Setpoint::PositionVelocity(pp, vv))) => {
                        (3520, pp - self.home, vv)
                    }
                    (Behaviour::External, Some(Setpoint::Position(pp))) => {
                        (3576, pp - self.home, Vec3::ZERO)
                    }
                    _ => (3576, self.hold_point - self.home, Vec3::ZERO),
                };
                MavMessage::POSITION_TARGET_LOCAL_NED(POSITION_TARGET_LOCAL_NED_DATA {
                    time_boot_ms: boot_ms,
                    x: p.x,
                    y: p.y,
                    z: p.z,
                    vx: vel.x,
                    vy: vel.y,
                    vz: vel.z,
                    yaw: self.yaw,
                    type_mask: PositionTargetTypemask::from_bits_truncate(mask),
                    coordinate_frame: MavFrame::MAV_FRAME_LOCAL_NED,
                    ..Default::default()
                })
            }
            148 => MavMessage::AUTOPILOT_VERSION(AUTOPILOT_VERSION_DATA {
                capabilities: MavProtocolCapability::from_bits_truncate(
                    // MISSION_FLOAT | PARAM_FLOAT | MISSION_INT | COMMAND_INT | SET_POSITION_TARGET_LOCAL_NED | MAVLINK2
                    1 | 2 | 4 | 8 | 128 | 8192,
                ),
                uid: 0x5357_4152_4d00_0000 | u64::from(self.sysid),
                flight_sw_version: match self.flavour {
                    // 1.15.0 release, 4.5.0 release: major<<24 | minor<<16 | patch<<8 | type
                    Flavour::Px4 => (1 << 24) | (15 << 16) | 255,
                    Flavour::ArduPilot => (4 << 24) | (5 << 16) | 255,
                },
                vendor_id: 0x5350,
                product_id: 1,
                ..Default::default()
            }),
            242 => {
                let (lat, lon, alt) = frame.to_geodetic(self.home);
                MavMessage::HOME_POSITION(HOME_POSITION_DATA {
                    latitude: (lat * 1e7).round() as i32,
                    longitude: (lon * 1e7).round() as i32,
                    altitude: (alt * 1000.0).round() as i32,
                    q: [1.0, 0.0, 0.0, 0.0],
                    time_usec: (now * 1e6) as u64,
                    ..Default::default()
                })
            }
            245 => MavMessage::EXTENDED_SYS_STATE(EXTENDED_SYS_STATE_DATA {
                vtol_state: MavVtolState::MAV_VTOL_STATE_UNDEFINED,
                landed_state: self.landed_state(),
            }),
            330 => {
                let mut ranges = [0.0f32; 72];
                world.scan(sensor, v.pos, &mut ranges);
                let max_cm = (sensor.max_range() * 100.0) as u16;
                let mut distances = [0u16; 72];
                for (d, r) in distances.iter_mut().zip(ranges) {
                    // max_distance + 1 means "no obstacle within range".
                    *d = if r >= sensor.max_range() {
                        max_cm + 1
                    } else {
                        ((r * 100.0) as u16).max(1)
                    };
                }
                MavMessage::OBSTACLE_DISTANCE(OBSTACLE_DISTANCE_DATA {
                    time_usec: (now * 1e6) as u64,
                    distances,
                    min_distance: 10,
                    max_distance: max_cm,
                    sensor_type: MavDistanceSensor::MAV_DISTANCE_SENSOR_LASER,
                    increment: 5,
                    increment_f: 5.0,
                    angle_offset: 0.0,
                    frame: MavFrame::MAV_FRAME_LOCAL_NED,
                })
            }
            _ => return None,
        })
    }

    fn heartbeat(&self) -> HEARTBEAT_DATA {
        let mut base = MavModeFlag::MAV_MODE_FLAG_CUSTOM_MODE_ENABLED
            | MavModeFlag::MAV_MODE_FLAG_STABILIZE_ENABLED;
        if matches!(self.behaviour, Behaviour::External) {
            base |= MavModeFlag::MAV_MODE_FLAG_GUIDED_ENABLED;
        }
        if matches!(
            self.behaviour,
            Behaviour::Takeoff | Behaviour::Land | Behaviour::Return
        ) || (self.flavour == Flavour::Px4
            && (self.custom_mode >> 16) & 0xff == u32::from(px4::AUTO))
        {
            base |=
                MavModeFlag::MAV_MODE_FLAG_AUTO_ENABLED | MavModeFlag::MAV_MODE_FLAG_GUIDED_ENABLED;
        }
        if self.armed {
            base |= MavModeFlag::MAV_MODE_FLAG_SAFETY_ARMED;
        }
        HEARTBEAT_DATA {
            custom_mode: self.custom_mode,
            mavtype: MavType::MAV_TYPE_QUADROTOR,
            autopilot: self.flavour.autopilot(),
            base_mode: base,
            system_status: if self.crashed {
                MavState::MAV_STATE_EMERGENCY
            } else if self.armed {
                MavState::MAV_STATE_ACTIVE
            } else {
                MavState::MAV_STATE_STANDBY
            },
            mavlink_version: 3,
        }
    }

    fn sys_status(&self) -> SYS_STATUS_DATA {
        // gyro, accel, mag, baro, GPS, rate/attitude/yaw/z/xy control, motors, AHRS, pre-arm.
        let present: u32 = 1
            | 2
            | 4
            | 8
            | 32
            | 1024
            | 2048
            | 4096
            | 8192
            | 16384
            | 32768
            | 2_097_152
            | 268_435_456;
        let mut health = present;
        if self.crashed {
            // A crashed vehicle fails its pre-arm checks and its motor outputs.
            health &= !(268_435_456 | 32768);
        }
        SYS_STATUS_DATA {
            onboard_control_sensors_present: MavSysStatusSensor::from_bits_truncate(present),
            onboard_control_sensors_enabled: MavSysStatusSensor::from_bits_truncate(present),
            onboard_control_sensors_health: MavSysStatusSensor::from_bits_truncate(health),
            load: 250,
            voltage_battery: 16_200,
            current_battery: if self.armed { 1200 } else { 50 },
            battery_remaining: 95,
            ..Default::default()
        }
    }
}

/// A COMMAND_ACK to `from` for `cmd`.
pub fn ack(from: MavHeader, cmd: MavCmd, result: MavResult) -> MavMessage {
    MavMessage::COMMAND_ACK(COMMAND_ACK_DATA {
        command: cmd,
        result,
        progress: 0,
        result_param2: 0,
        target_system: from.system_id as u8,
        target_component: from.component_id,
    })
}

/// A STATUSTEXT (truncated to the 50 characters the message holds).
pub fn statustext(severity: MavSeverity, text: &str) -> MavMessage {
    let t: String = text.chars().take(50).collect();
    MavMessage::STATUSTEXT(STATUSTEXT_DATA {
        severity,
        text: t.as_str().into(),
        id: 0,
        chunk_seq: 0,
    })
}
