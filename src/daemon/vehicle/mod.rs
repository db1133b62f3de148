//! One vehicle under the daemon: its telemetry, its command channel and the explicit state
//! machine that takes it from connecting to landed.

pub mod command;
mod exit;
mod failsafe;
mod messages;
mod phase;
mod requests;
mod steps;
pub mod telemetry;

use mavlink::dialects::common::MavMessage;
use swarmpilot_sitl::Vec3;
use swarmpilot_sitl::autopilot::Flavour;
use swarmpilot_sitl::autopilot::protocol::msg;
use tokio::time::{Duration, Instant};

pub use command::{Commander, Outcome};
pub use exit::CLEARING_TIMEOUT;
pub use phase::{Ctx, Intent, Phase, Transition};
pub use telemetry::{Sample, Telemetry};

use super::config::{SafetyConfig, VehicleConfig};
use super::safety::Neighbour;

/// Streams asked for while configuring: (message id, rate in Hz).
pub const STREAMS: [(u32, f32); 4] = [
    // The shared-frame position.
    (msg::GLOBAL_POSITION_INT, 20.0),
    // The vehicle's own frame, for position setpoints.
    (msg::LOCAL_POSITION_NED, 20.0),
    // The landed state.
    (msg::EXTENDED_SYS_STATE, 5.0),
    // Where the vehicle has a sensor.
    (msg::OBSTACLE_DISTANCE, 10.0),
];
/// The stream a vehicle without the sensor refuses (ArduPilot does, DENIED): asked for
/// once, and its refusal not counted as a problem.
const OPTIONAL_STREAM: u32 = msg::OBSTACLE_DISTANCE;
/// Setpoints stream this long before OFFBOARD/GUIDED is requested (PX4 proof of life).
pub const PRE_STREAM: Duration = Duration::from_millis(1200);
/// A refused mode/arm/takeoff/land request is retried this often before the vehicle aborts.
pub const ATTEMPTS: u32 = 5;
/// Wait between refused attempts.
pub const RETRY_WAIT: Duration = Duration::from_secs(1);
/// A take-off that has not reached its altitude after this long is given up.
pub const TAKEOFF_TIMEOUT: Duration = Duration::from_secs(45);
/// Take-off is done within this much of the target altitude (m).
pub const TAKEOFF_TOLERANCE: f32 = 0.5;

/// One vehicle.
#[derive(Debug)]
pub struct Vehicle {
    /// Its configuration.
    pub cfg: VehicleConfig,
    /// Where it is in its flight.
    pub phase: Phase,
    /// What it last said.
    pub tel: Telemetry,
    /// Its command channel.
    pub cmd: Commander,
    /// Messages to send to it.
    pub outbox: Vec<MavMessage>,
    /// State changes not yet reported.
    pub transitions: Vec<Transition>,
    since: Instant,
    attempts: u32,
    retry_at: Option<Instant>,
    hold: Vec3,
    ground_z: Option<f32>,
    mode_confirmed: bool,
    mode_requested_at: Option<Instant>,
    armed_at: Option<Instant>,
    resume_airborne: bool,
    /// Shared frame minus the vehicle's local frame (for position setpoints).
    pub local_offset: Option<Vec3>,
    /// A new offset that pairs of samples agree on, and how many in a row, before it
    /// replaces `local_offset`.
    offset_jump: Option<(Vec3, u8)>,
    /// The samples of the last pair the offset was judged on.
    paired: Option<(Sample, Sample)>,
    /// When it started flying under the policy.
    pub flight_start: Option<Instant>,
    /// When it reached its goal.
    pub arrived_at: Option<Instant>,
    /// Times it came back after a lost link.
    pub recoveries: u32,
    /// The way to its landing spot on the way out, once planned (empty: land where it is).
    landing_route: Option<Vec<Vec3>>,
    /// Its companion-loss failsafe being set, once its flavour is known.
    pub failsafe: Option<failsafe::Setter>,
    /// Why it cannot be set as asked.
    failsafe_problem: Option<String>,
}

impl Vehicle {
    /// A vehicle, connecting, commanded by the daemon's system `us`.
    pub fn new(cfg: VehicleConfig, us: u8, now: Instant) -> Self {
        Self {
            cmd: Commander::new(cfg.sysid, us),
            cfg,
            phase: Phase::Connecting,
            tel: Telemetry::default(),
            outbox: Vec::new(),
            transitions: Vec::new(),
            since: now,
            attempts: 0,
            retry_at: None,
            hold: Vec3::ZERO,
            ground_z: None,
            mode_confirmed: false,
            mode_requested_at: None,
            armed_at: None,
            resume_airborne: false,
            local_offset: None,
            offset_jump: None,
            paired: None,
            flight_start: None,
            arrived_at: None,
            recoveries: 0,
            landing_route: None,
            failsafe: None,
            failsafe_problem: None,
        }
    }

    /// Starts setting the companion-loss failsafe its configuration asks for, now that
    /// its flavour is known; a plan the flavour cannot do leaves it unset, which is refused
    /// later unless it is accepted.
    fn plan_failsafe(&mut self) {
        let (Some(plan), Some(flavour)) = (self.cfg.failsafe, self.flavour()) else {
            return;
        };
        match failsafe::params(flavour, &plan) {
            Ok(todo) => {
                let reads = failsafe::reads(flavour);
                let setter = failsafe::Setter::new(
                    self.cfg.sysid,
                    flavour,
                    todo,
                    reads,
                    plan.max_reaction_s,
                );
                self.failsafe = Some(setter);
            }
            Err(why) => self.failsafe_problem = Some(why),
        }
    }

    /// Whether its failsafe is set: `Some(Ok)` set and verified (or nothing to set, or a
    /// problem accepted), `Some(Err)` refused, `None` still being set.
    fn failsafe_set(&mut self, now: Instant) -> Option<Result<(), String>> {
        let accept = self.cfg.failsafe.is_some_and(|p| p.accept_unsafe);
        let outcome = match (&mut self.failsafe, &self.failsafe_problem) {
            (_, Some(why)) => Err(why.clone()),
            (Some(s), None) => s.poll(now, &mut self.outbox)?,
            (None, None) => Ok(()),
        };
        match outcome {
            Err(why) if accept => {
                tracing::warn!(vehicle = %self.cfg.name, "companion-loss failsafe not set, flying anyway (accept_unsafe_failsafe): {why}");
                Some(Ok(()))
            }
            Err(why) => Some(Err(format!("companion-loss failsafe: {why}"))),
            Ok(()) => {
                if let Some(f) = &self.failsafe {
                    let after = f
                        .reaction_s
                        .map_or("an unknown time".into(), |t| format!("{t} s"));
                    tracing::info!(vehicle = %self.cfg.name, "companion-loss failsafe set ({}), acting {after} after the daemon goes silent (read: {})", f.verified.join(", "), f.read.join(", "));
                }
                Some(Ok(()))
            }
        }
    }

    fn go(&mut self, to: Phase, now: Instant, why: impl Into<String>) {
        let why = why.into();
        // A stage's requests get their own tries: a take-off that took four must not leave
        // the landing one refusal from giving up.
        if matches!(to, Phase::Flying | Phase::Holding | Phase::Landing) && to != self.phase {
            self.attempts = 0;
        }
        tracing::info!(vehicle = %self.cfg.name, from = self.phase.name(), to = to.name(), "{why}");
        self.transitions.push(Transition {
            at: now,
            from: self.phase.name(),
            to: to.name(),
            why,
        });
        self.phase = to;
        self.since = now;
        self.retry_at = None;
    }

    /// Aborts it on the ground, before take-off: it is not flown.
    pub fn refuse(&mut self, now: Instant, why: String) {
        tracing::warn!(vehicle = %self.cfg.name, "refused: {why}");
        self.go(Phase::Aborted(why.clone()), now, why);
    }

    /// Whether the daemon commands it: a companion's heartbeat may speak for it (not when
    /// quarantined or another process's). A lost one still gets it: on `udpout` the heartbeat
    /// is what shows a restarted autopilot where to send, so the vehicle can be recovered.
    pub fn in_charge(&self) -> bool {
        self.cfg.commanded
            && !matches!(self.phase, Phase::Quarantined(_) | Phase::Observed)
            && !self.given_up_in_the_air()
    }

    /// Aborted in the air and still in our mode (a landing refused five times): the daemon
    /// will do nothing more, so its heartbeat stops and the companion-loss failsafe it set
    /// takes over, where ArduPilot would hover in GUIDED for as long as the daemon runs. One
    /// that left our mode (a pilot's) keeps it: that failsafe would land under the pilot.
    fn given_up_in_the_air(&self) -> bool {
        matches!(self.phase, Phase::Aborted(_)) && self.tel.airborne() && self.in_control_mode()
    }

    /// Quarantines the vehicle: it is never commanded again.
    pub fn quarantine(&mut self, now: Instant, reason: String) {
        if !matches!(self.phase, Phase::Quarantined(_)) {
            tracing::warn!(vehicle = %self.cfg.name, sysid = self.cfg.sysid, "quarantined: {reason}");
            self.cmd.cancel();
            self.outbox.clear();
            self.go(Phase::Quarantined(reason.clone()), now, reason);
        }
    }

    /// How the shields of the other drones treat this one: fresh, trusted telemetry makes
    /// a moving neighbour (cooperative when it is flying under the policy too); stale,
    /// lost or quarantined ones are a static ball of `stale_radius` at the last known
    /// position, since nothing says where they are going. None when unseen, or landed:
    /// on the ground, disarmed and within a metre of its ground (a land detector's "on
    /// the ground" alone does not hide a drone that is still armed, or up in the air).
    pub fn as_neighbour(&self, now: Instant, safety: &SafetyConfig) -> Option<Neighbour> {
        let up = |z: f32| z < self.ground_z.unwrap_or(0.0) - 1.0;
        let last = self
            .tel
            .global
            .filter(|s| self.tel.airborne() || self.tel.armed || up(s.pos.z))?;
        let trusted = !matches!(self.phase, Phase::Quarantined(_) | Phase::LinkLost);
        Some(match self.tel.fresh(now, safety.telemetry_timeout_s) {
            Some(f) if trusted => Neighbour {
                pos: f.pos,
                vel: f.vel,
                keep_out: safety.min_separation,
                cooperative: matches!(self.phase, Phase::Flying | Phase::Clearing)
                    && self.cfg.commanded,
            },
            _ => Neighbour {
                pos: last.pos,
                vel: Vec3::ZERO,
                keep_out: safety.stale_radius,
                cooperative: false,
            },
        })
    }

    /// Its flavour, once a heartbeat said.
    pub fn flavour(&self) -> Option<Flavour> {
        self.tel.flavour
    }

    /// Distance to its goal, if its position is known.
    pub fn goal_distance(&self) -> Option<f32> {
        self.tel.global.map(|s| s.pos.distance(self.cfg.goal))
    }

    /// Advances the state machine and says what to send this tick.
    pub fn tick(&mut self, ctx: &Ctx) -> Intent {
        let now = ctx.now;
        let outcome = self.cmd.poll(now, &mut self.outbox);
        if self.phase.is_final() {
            return Intent::None;
        }
        if !self.cfg.commanded {
            if self.phase != Phase::Observed {
                self.go(Phase::Observed, now, "commanded by another process");
            }
            return Intent::None;
        }
        let link_ok = self
            .tel
            .last_frame
            .is_some_and(|t| now.saturating_duration_since(t).as_secs_f32() <= ctx.link_timeout_s);
        if !link_ok && !matches!(self.phase, Phase::Connecting | Phase::LinkLost) {
            self.lose_link(now);
            return Intent::None;
        }
        let fresh = self.tel.fresh(now, ctx.telemetry_timeout_s);
        if self.stood_down(ctx) {
            return Intent::None;
        }
        if ctx.shutdown && self.shutdown_step(now, fresh.is_some()) {
            return self.intent_for_phase(fresh);
        }
        let retry_due = self.retry_at.is_none_or(|t| now >= t);
        match self.phase.clone() {
            Phase::Connecting => self.on_connecting(now),
            Phase::ConfiguringStreams(i) => {
                self.configure_streams(i, outcome, fresh.is_some(), ctx)
            }
            Phase::Ready => self.ready_step(ctx, fresh),
            Phase::PreStreaming => self.pre_streaming_step(retry_due, fresh.is_some(), now),
            Phase::EnteringControl => self.entering_control(outcome, now),
            Phase::Arming => self.arming_step(outcome, now),
            Phase::TakingOff => self.taking_off_step(outcome, fresh, now),
            Phase::Flying => self.flying_step(ctx, fresh),
            Phase::Arrived => self.arrived_step(ctx, retry_due),
            Phase::Clearing => self.clearing_step(fresh, now),
            Phase::Holding => self.holding_step(outcome, now),
            Phase::Landing => self.landing_step(outcome, now),
            Phase::LinkLost => self.link_back(link_ok, fresh, now),
            Phase::Observed | Phase::Landed | Phase::Quarantined(_) | Phase::Aborted(_) => {}
        }
        self.intent_for_phase(fresh)
    }

    fn intent_for_phase(&self, fresh: Option<Sample>) -> Intent {
        // Stale telemetry: nothing is sent; the autopilot's own failsafe takes over.
        if fresh.is_none() {
            return Intent::None;
        }
        match self.phase {
            Phase::PreStreaming | Phase::EnteringControl | Phase::Arming => Intent::Hold(self.hold),
            Phase::TakingOff => match (self.flavour(), self.ground_z) {
                (Some(Flavour::ArduPilot), _) | (_, None) => Intent::None,
                (_, Some(_)) => Intent::Hold(self.hold),
            },
            Phase::Flying => Intent::Policy,
            Phase::Arrived => Intent::Hold(self.cfg.goal),
            Phase::Clearing => self.clearing_intent(),
            _ => Intent::None,
        }
    }
}

#[cfg(test)]
mod tests;
