//! A vehicle's phases, what it asks the swarm to send, and what the swarm tells it each tick.

use swarmpilot_sitl::Vec3;
use tokio::time::Instant;

use super::super::config::OnArrival;

/// Where a vehicle is in its flight.
#[derive(Clone, Debug, PartialEq)]
pub enum Phase {
    /// Waiting for the autopilot's heartbeat.
    Connecting,
    /// Asking for telemetry streams (index of the next).
    ConfiguringStreams(usize),
    /// Telemetry flows; waiting for the swarm to start.
    Ready,
    /// Streaming hold setpoints before asking for offboard control.
    PreStreaming,
    /// OFFBOARD (PX4) or GUIDED (ArduPilot) requested.
    EnteringControl,
    /// Arm requested.
    Arming,
    /// Climbing to the take-off altitude.
    TakingOff,
    /// Flying under the policy.
    Flying,
    /// At the goal, holding there.
    Arrived,
    /// On the way out, flying (shielded) to a spot with room to land (`safety::landing`).
    Clearing,
    /// Hold requested on the way out (shutdown or mission end), where it has room to land.
    Holding,
    /// Landing.
    Landing,
    /// On the ground, disarmed. Final.
    Landed,
    /// No telemetry for the link timeout; the autopilot's failsafe is in charge.
    LinkLost,
    /// Its data cannot be trusted; never commanded again. Final.
    Quarantined(String),
    /// Stood down (refusals, a pilot took over, ...). Final.
    Aborted(String),
    /// Decentralised: another process commands it; we only watch.
    Observed,
}

impl Phase {
    /// Short name for logs and the viewer.
    pub fn name(&self) -> &'static str {
        match self {
            Phase::Connecting => "connecting",
            Phase::ConfiguringStreams(_) => "configuring streams",
            Phase::Ready => "ready",
            Phase::PreStreaming => "pre-streaming",
            Phase::EnteringControl => "entering control",
            Phase::Arming => "arming",
            Phase::TakingOff => "taking off",
            Phase::Flying => "flying",
            Phase::Arrived => "arrived",
            Phase::Clearing => "clearing",
            Phase::Holding => "holding",
            Phase::Landing => "landing",
            Phase::Landed => "landed",
            Phase::LinkLost => "link lost",
            Phase::Quarantined(_) => "quarantined",
            Phase::Aborted(_) => "aborted",
            Phase::Observed => "observed",
        }
    }

    /// No way out.
    pub fn is_final(&self) -> bool {
        matches!(
            self,
            Phase::Landed | Phase::Quarantined(_) | Phase::Aborted(_)
        )
    }
}

/// What the vehicle wants sent this tick.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum Intent {
    /// Nothing: not ours to command, stale, or the autopilot is flying itself.
    None,
    /// A position setpoint at this shared-frame point.
    Hold(Vec3),
    /// Fly (shielded, at the clearing speed) toward this shared-frame point.
    Goto(Vec3),
    /// The policy's velocity setpoint (after the safety layer).
    Policy,
}

/// What the swarm tells every vehicle each tick.
#[derive(Clone, Copy, Debug)]
pub struct Ctx {
    /// The tick's time.
    pub now: Instant,
    /// The swarm may start (every vehicle ready, or the start timeout passed).
    pub go: bool,
    /// Stop: hold, then land.
    pub shutdown: bool,
    /// Distance that counts as at the goal (m).
    pub goal_radius: f32,
    /// What to do at the goal.
    pub on_arrival: OnArrival,
    /// Seconds at the goal before landing.
    pub arrival_hold_s: f32,
    /// Position older than this: not commanded (s).
    pub telemetry_timeout_s: f32,
    /// No frame for this long: link lost (s).
    pub link_timeout_s: f32,
    /// Rate asked for GLOBAL_POSITION_INT and LOCAL_POSITION_NED (Hz).
    pub position_hz: f32,
}

/// A state change, for the log and the viewer.
#[derive(Clone, Debug, PartialEq)]
pub struct Transition {
    /// When.
    pub at: Instant,
    /// The phase left.
    pub from: &'static str,
    /// The phase entered.
    pub to: &'static str,
    /// What caused it, as logged.
    pub why: String,
}
