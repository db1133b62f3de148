//! One simulated autopilot: it takes commands and setpoints, runs its flight modes and
//! failsafes on a [`Vehicle`], and produces the telemetry a real PX4 or ArduPilot sends.

use mavlink::dialects::common::*;
use serde::{Deserialize, Serialize};

use super::flavour::{Behaviour, DESCEND_SPEED, Flavour};
use crate::Vec3;
use crate::dynamics::{Command, Vehicle};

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
    /// What PX4 without RC does when asked for Position, Altitude or Stabilized
    /// (COM_OBL_RC_ACT 0-2, its default 0): sink without holding position.
    Degrade,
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
    /// ArduPilot's GCS failsafe (FS_GCS_ENABLE): 0 off (its default), 5 and 7 land, any
    /// other value returns home. It fires once the GCS, heard at least once, has been
    /// silent for `gcs_timeout` in flight.
    pub gcs_failsafe: u8,
    /// ArduPilot: GCS heartbeat loss timeout, s (FS_GCS_TIMEOUT).
    pub gcs_timeout: f32,
    /// ArduPilot: the system id whose heartbeats are the GCS's (SYSID_MYGCS).
    pub gcs_sysid: u8,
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
    /// PX4: the action on RC loss (NAV_RCL_ACT); stored and reported, as a companion
    /// computer reads it. The SITL has no RC, and its offboard flight never loses one.
    pub rc_loss_action: u8,
    /// PX4: where manual control comes from (COM_RC_IN_MODE: 0 RC, 1 MAVLink, 2-3 both,
    /// 4 none); stored and reported.
    pub rc_in_mode: u8,
}

impl Default for AutopilotConfig {
    fn default() -> Self {
        Self {
            offboard_loss_timeout: 1.0,
            // PX4's default, COM_OBL_RC_ACT = 0 (Position), which without RC degrades.
            offboard_loss_action: FailsafeAction::Degrade,
            guided_timeout: 3.0,
            gcs_failsafe: 0,
            gcs_timeout: 5.0,
            gcs_sysid: 255,
            takeoff_altitude: 2.5,
            rtl_altitude: 15.0,
            crash_on_collision: true,
            disarm_after_land: 2.0,
            disarm_preflight: 10.0,
            max_setpoint_speed: 30.0,
            // PX4's defaults: Return on RC loss, RC or MAVLink (the first one heard).
            rc_loss_action: 2,
            rc_in_mode: 3,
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

/// What a drone collided with.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize)]
#[serde(rename_all = "snake_case")]
pub enum Collider {
    /// An obstacle.
    Obstacle,
    /// Another drone.
    Drone,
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
    crashed_into: Option<Collider>,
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
    text_id: u16,
    /// When the GCS (SYSID_MYGCS) was last heard, and whether its loss was acted on.
    last_gcs: Option<f64>,
    gcs_lost: bool,
    /// What it handled, refused and hit.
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
            crashed_into: None,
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
            text_id: 0,
            last_gcs: None,
            gcs_lost: false,
            counters: DroneCounters::default(),
        }
    }

    /// Whether the motors are armed.
    pub fn armed(&self) -> bool {
        self.armed
    }

    /// Whether it has crashed.
    pub fn crashed(&self) -> bool {
        self.crashed_into.is_some()
    }

    /// What it crashed into, if it did.
    pub fn crashed_into(&self) -> Option<Collider> {
        self.crashed_into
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

    pub(super) fn text(&mut self, out: &mut Outbox, severity: MavSeverity, text: &str) {
        tracing::info!(sysid = self.sysid, "{text}");
        // Chunked texts need an id that differs from the last one's; 0 means unchunked.
        self.text_id = self.text_id.wrapping_add(1).max(1);
        out.broadcast
            .extend(statustexts(severity, text, self.text_id));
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
                        FailsafeAction::Degrade => (Behaviour::Descend, "no RC for Position"),
                    };
                    self.counters.failsafes += 1;
                    self.set_behaviour(b, self.flavour.mode_for(b), now);
                    self.text(
                        out,
                        MavSeverity::MAV_SEVERITY_WARNING,
                        &format!("Failsafe activated: offboard signal lost, {what}"),
                    );
                    if b == Behaviour::Descend {
                        // What real PX4 says when the mode's flight task cannot run.
                        self.text(
                            out,
                            MavSeverity::MAV_SEVERITY_CRITICAL,
                            "Matching flight task was not able to run, Nav state: 2, Task: 1",
                        );
                    }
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
        self.gcs_failsafe(now, on_ground, out);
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
        if !self.armed || self.crashed() {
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
            Behaviour::Descend => Command::Velocity(Vec3::new(0.0, 0.0, DESCEND_SPEED)),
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
        if self.cfg.crash_on_collision && !self.crashed() && self.armed {
            self.crashed_into = Some(if with_drone {
                Collider::Drone
            } else {
                Collider::Obstacle
            });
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
}

mod commands;
mod failsafe;
mod telemetry;
pub use telemetry::{ack, statustext, statustexts};
