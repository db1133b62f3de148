//! One simulated autopilot: it takes commands and setpoints, runs its flight modes and
//! failsafes on a [`Vehicle`], and produces the telemetry a real PX4 or ArduPilot sends.

use mavlink::dialects::common::*;
use serde::Serialize;

use super::flavour::{Behaviour, Flavour};
use crate::Vec3;
use crate::dynamics::{Axes, Command, Vehicle};

/// Per-drone counters beyond the link's framing counters.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize)]
pub struct DroneCounters {
    /// Commands handled (acknowledged).
    pub commands: u64,
    /// Commands refused (denied, temporarily rejected, unsupported).
    pub refused_commands: u64,
    /// Messages not addressed to us (another system or component; on PX4 a broadcast),
    /// ignored.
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
    /// The offboard/guided target in force (world NED).
    setpoint: Option<Axes>,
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
                Flavour::ArduPilot if age > f64::from(self.cfg.guided_timeout) => {
                    self.guided_timeout(out)
                }
                _ => {}
            }
        }
        self.gcs_failsafe(now, on_ground, out);
        self.auto_disarm(now, on_ground, out);
        let cmd = self.vehicle_command(out, now);
        if self.last_cmd != Some(cmd) {
            // Finite by construction: setpoints were checked on arrival.
            let _ = self.vehicle.command(cmd);
            self.last_cmd = Some(cmd);
        }
    }

    /// GUID_TIMEOUT passed without a target: a velocity or acceleration target stops the
    /// drone; a position target keeps its position and loses its feed-forwards, as ArduCopter's
    /// ModeGuided::posvelaccel_control_run zeroes the velocity and acceleration it was fed.
    /// Either way it stays in GUIDED.
    fn guided_timeout(&mut self, out: &mut Outbox) {
        let Some(sp) = self.setpoint else { return };
        match sp.position_part() {
            Some(p) => self.setpoint = Some(p),
            None => {
                self.setpoint = None;
                self.hold_point = self.vehicle.pos;
                self.counters.failsafes += 1;
                self.text(
                    out,
                    MavSeverity::MAV_SEVERITY_WARNING,
                    "Guided velocity target timed out: stopping",
                );
            }
        }
    }

    /// Auto-disarm on the ground: COM_DISARM_LAND after a landing, COM_DISARM_PRFLT after
    /// an arming not followed by a take-off. A timer of 0 or less is off, as on PX4 (it acts
    /// only on a value > 0) and ArduPilot (DISARM_DELAY 0).
    fn auto_disarm(&mut self, now: f64, on_ground: bool, out: &mut Outbox) {
        if !(self.armed && on_ground) {
            self.grounded_since = None;
            return;
        }
        let since = *self.grounded_since.get_or_insert(now);
        let after_land = f64::from(self.cfg.disarm_after_land);
        let preflight = f64::from(self.cfg.disarm_preflight);
        if self.airborne_once {
            if after_land > 0.0 && now - since >= after_land {
                self.disarm(out, "Disarmed by auto disarm on land");
                self.airborne_once = false;
            }
        } else if preflight > 0.0
            && now - self.armed_at >= preflight
            && self.behaviour != Behaviour::Takeoff
        {
            self.disarm(out, "Disarmed by auto preflight disarming");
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
mod config;
mod failsafe;
mod flight;
mod missions;
mod modes;
mod param_requests;
mod setpoints;
mod telemetry;
pub use config::{AutopilotConfig, FailsafeAction};
pub use telemetry::{ack, statustext, statustexts};
