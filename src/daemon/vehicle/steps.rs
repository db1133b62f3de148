//! The phase steps `Vehicle::tick` dispatches to: connecting, streams, taking control,
//! arming, take-off, flying, arrival, holding, landing, a lost and a recovered link.

use mavlink::dialects::common::MavCmd;
use swarmpilot_sitl::autopilot::Flavour;
use swarmpilot_sitl::autopilot::protocol::msg;
use tokio::time::Instant;

use super::command::Outcome;
use super::{
    Ctx, OPTIONAL_STREAM, PRE_STREAM, Phase, STREAMS, Sample, TAKEOFF_TIMEOUT, TAKEOFF_TOLERANCE,
    Vehicle,
};
use crate::daemon::config::OnArrival;

impl Vehicle {
    /// The first heartbeat that names its autopilot: configure its streams.
    pub(super) fn on_connecting(&mut self, now: Instant) {
        if self.tel.last_heartbeat.is_some() && self.flavour().is_some() {
            let fl = self.flavour().map_or("?", |f| match f {
                Flavour::Px4 => "PX4",
                Flavour::ArduPilot => "ArduPilot",
            });
            self.go(
                Phase::ConfiguringStreams(0),
                now,
                format!("heartbeat from a {fl} autopilot"),
            );
            self.plan_failsafe();
        }
    }

    /// The answer to the offboard/guided request: arm, take off, or fly an airborne
    /// vehicle on; a refusal goes back to pre-streaming.
    pub(super) fn entering_control(&mut self, outcome: Option<Outcome>, now: Instant) {
        match outcome {
            Some(Outcome::Accepted(_)) => {
                if !self.tel.armed {
                    self.cmd.send(
                        MavCmd::MAV_CMD_COMPONENT_ARM_DISARM,
                        [1.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0],
                        now,
                        &mut self.outbox,
                    );
                    self.go(Phase::Arming, now, "in control; arming");
                } else if self.tel.airborne() {
                    self.armed_at = Some(now);
                    self.go(Phase::Flying, now, "in control of an airborne vehicle");
                    self.flight_start.get_or_insert(now);
                } else {
                    self.armed_at = Some(now);
                    self.start_takeoff(now, self.cfg.takeoff_alt);
                }
            }
            Some(o) => self.refused(o, Phase::PreStreaming, now),
            None => {}
        }
    }

    /// No frame within the link timeout: the autopilot's failsafe is in charge.
    pub(super) fn lose_link(&mut self, now: Instant) {
        self.resume_airborne = self.tel.airborne();
        self.cmd.cancel();
        self.go(
            Phase::LinkLost,
            now,
            "no telemetry: the autopilot's failsafe is in charge",
        );
    }

    /// Whether the vehicle is no longer ours to fly: a pilot or ground station took it out
    /// of our mode, or it disarmed in the air (aborted, then).
    pub(super) fn stood_down(&mut self, ctx: &Ctx) -> bool {
        let now = ctx.now;
        // A pilot or ground station that takes the vehicle out of our mode wins.
        let controlled = matches!(
            self.phase,
            Phase::Arming | Phase::TakingOff | Phase::Flying | Phase::Arrived
        );
        let beat_after_request = self
            .tel
            .last_heartbeat
            .is_some_and(|h| self.mode_requested_at.is_none_or(|r| h > r));
        if self.in_control_mode() && beat_after_request {
            self.mode_confirmed = true;
        } else if controlled && self.mode_confirmed && !ctx.shutdown {
            let why = format!(
                "the autopilot left our mode (custom_mode {:#x}): standing down",
                self.tel.custom_mode
            );
            self.go(Phase::Aborted(why.clone()), now, why);
            return true;
        }
        // Disarmed in the air (a crash, a kill switch, the autopilot's own decision): the
        // vehicle is not ours to fly any more.
        let airborne_phase = matches!(
            self.phase,
            Phase::TakingOff | Phase::Flying | Phase::Arrived | Phase::Clearing
        );
        // Judged only on heartbeats sent after the vehicle was armed: the arm ack comes
        // before the first heartbeat that shows it armed.
        let beat_since_armed = self
            .armed_at
            .is_some_and(|t| self.tel.last_heartbeat.is_some_and(|h| h > t));
        if airborne_phase && beat_since_armed && !self.tel.armed {
            let text = self.autopilot_says();
            let why = format!("disarmed in flight{text}");
            tracing::warn!(vehicle = %self.cfg.name, "{why}");
            self.go(Phase::Aborted(why.clone()), now, why);
            return true;
        }
        false
    }

    /// Asks for stream `i` (after the answer to `i - 1`), then waits for fresh telemetry
    /// and the failsafe's set before the vehicle is ready.
    pub(super) fn configure_streams(
        &mut self,
        i: usize,
        outcome: Option<Outcome>,
        fresh: bool,
        ctx: &Ctx,
    ) {
        let now = ctx.now;
        if outcome.is_some() || !self.cmd.busy() {
            match outcome {
                Some(Outcome::Refused(_, r)) => {
                    tracing::debug!(vehicle = %self.cfg.name, "stream {} not set: {r:?}", STREAMS[i.saturating_sub(1)].0);
                }
                Some(Outcome::NoAnswer(_)) => {
                    tracing::debug!(vehicle = %self.cfg.name, "stream {} request unanswered", STREAMS[i.saturating_sub(1)].0);
                }
                _ => {}
            }
            if i < STREAMS.len() {
                let (id, hz) = STREAMS[i];
                // Position streams at the configured rate; the rest as listed.
                let hz = if id == msg::GLOBAL_POSITION_INT || id == msg::LOCAL_POSITION_NED {
                    ctx.position_hz
                } else {
                    hz
                };
                let params = [id as f32, 1e6 / hz, 0.0, 0.0, 0.0, 0.0, 0.0];
                let cmd = MavCmd::MAV_CMD_SET_MESSAGE_INTERVAL;
                if id == OPTIONAL_STREAM {
                    self.cmd.send_optional(cmd, params, now, &mut self.outbox);
                } else {
                    self.cmd.send(cmd, params, now, &mut self.outbox);
                }
                self.phase = Phase::ConfiguringStreams(i + 1);
            } else if fresh && self.local_offset.is_some() {
                match self.failsafe_set(now) {
                    Some(Ok(())) => self.go(Phase::Ready, now, "telemetry flowing"),
                    Some(Err(why)) => self.go(Phase::Aborted(why.clone()), now, why),
                    None => {}
                }
            }
        }
    }

    /// Take-off: retried where refused or (ArduPilot) due, given up after its timeout,
    /// done at the take-off altitude.
    pub(super) fn taking_off_step(
        &mut self,
        outcome: Option<Outcome>,
        fresh: Option<Sample>,
        now: Instant,
    ) {
        if let Some(o @ (Outcome::Refused(..) | Outcome::NoAnswer(_))) = outcome {
            self.refused(o, Phase::TakingOff, now);
        }
        if self.phase == Phase::TakingOff
            && now.saturating_duration_since(self.since) > TAKEOFF_TIMEOUT
        {
            // Armed and perhaps off the ground: land it rather than leave it to
            // the offboard-loss failsafe (the command is retried until answered).
            self.send_land(now);
            let why = format!(
                "take-off not done after {} s: told to land",
                TAKEOFF_TIMEOUT.as_secs()
            );
            self.go(Phase::Aborted(why.clone()), now, why);
        }
        if self.phase == Phase::TakingOff {
            if self.flavour() == Some(Flavour::ArduPilot)
                && !self.cmd.busy()
                && self.retry_at.is_some_and(|t| now >= t)
            {
                self.retry_at = None;
                self.send_takeoff(self.cfg.takeoff_alt, now);
            }
            if let (Some(s), Some(g)) = (fresh, self.ground_z)
                && g - s.pos.z >= self.cfg.takeoff_alt - TAKEOFF_TOLERANCE
            {
                self.flight_start = Some(now);
                self.go(Phase::Flying, now, "at take-off altitude; the policy flies");
            }
        }
    }

    /// Landing: retried where refused, done when disarmed on the ground.
    pub(super) fn landing_step(&mut self, outcome: Option<Outcome>, now: Instant) {
        if let Some(o @ (Outcome::Refused(..) | Outcome::NoAnswer(_))) = outcome {
            self.refused(o, Phase::Landing, now);
        }
        if self.phase == Phase::Landing {
            if self.retry_at.is_some_and(|t| now >= t) && !self.cmd.busy() {
                self.retry_at = None;
                self.send_land(now);
            }
            if !self.tel.armed && !self.tel.airborne() {
                self.go(Phase::Landed, now, "on the ground, disarmed");
            }
        }
    }

    /// The link is back: on the ground it is ready again (or landed by its failsafe), in
    /// the air it is taken back under control.
    pub(super) fn link_back(&mut self, link_ok: bool, fresh: Option<Sample>, now: Instant) {
        if link_ok && let Some(s) = fresh {
            if !self.tel.airborne() && !self.tel.armed {
                if self.resume_airborne || self.flight_start.is_some() {
                    self.go(Phase::Landed, now, "link back; the failsafe landed it");
                } else {
                    self.go(Phase::Ready, now, "link back, on the ground");
                }
            } else {
                self.recoveries += 1;
                self.hold = s.pos;
                self.attempts = 0;
                self.mode_confirmed = false;
                self.go(Phase::PreStreaming, now, "link back; taking control again");
            }
        }
    }

    /// Ready: on the go, with fresh telemetry, holds where it is and streams setpoints
    /// before it asks for control.
    pub(super) fn ready_step(&mut self, ctx: &Ctx, fresh: Option<Sample>) {
        let now = ctx.now;
        if ctx.go
            && let Some(s) = fresh
        {
            self.hold = s.pos;
            self.attempts = 0;
            if !self.tel.airborne() {
                self.ground_z = Some(s.pos.z);
            }
            self.go(
                Phase::PreStreaming,
                now,
                "streaming setpoints before taking control",
            );
        }
    }

    /// Pre-streaming: once setpoints have streamed for [`PRE_STREAM`], asks for the
    /// control mode.
    pub(super) fn pre_streaming_step(&mut self, retry_due: bool, fresh: bool, now: Instant) {
        if now.saturating_duration_since(self.since) >= PRE_STREAM && retry_due && fresh {
            let (main, sub) = self.control_mode();
            self.send_mode(main, sub, now);
            self.go(Phase::EnteringControl, now, "requesting offboard control");
        }
    }

    /// Arming: armed, it takes off; refused, it streams again before the next try.
    pub(super) fn arming_step(&mut self, outcome: Option<Outcome>, now: Instant) {
        match outcome {
            Some(Outcome::Accepted(_)) => {
                self.attempts = 0;
                self.armed_at = Some(now);
                self.start_takeoff(now, self.cfg.takeoff_alt);
            }
            Some(o) => self.refused(o, Phase::PreStreaming, now),
            None => {}
        }
    }

    /// Flying: arrives once fresh telemetry puts it within the goal radius.
    pub(super) fn flying_step(&mut self, ctx: &Ctx, fresh: Option<Sample>) {
        let now = ctx.now;
        if let Some(s) = fresh
            && s.pos.distance(self.cfg.goal) < ctx.goal_radius
        {
            self.arrived_at.get_or_insert(now);
            self.go(Phase::Arrived, now, "at the goal");
        }
    }

    /// Arrived: lands at the goal after its hold, when so configured.
    pub(super) fn arrived_step(&mut self, ctx: &Ctx, retry_due: bool) {
        let now = ctx.now;
        if ctx.on_arrival == OnArrival::Land
            && now.saturating_duration_since(self.since).as_secs_f32() >= ctx.arrival_hold_s
            && retry_due
        {
            self.send_land(now);
            self.go(Phase::Landing, now, "landing at the goal");
        }
    }

    /// Holding: lands once the hold request is answered, or at once with none in flight.
    pub(super) fn holding_step(&mut self, outcome: Option<Outcome>, now: Instant) {
        match outcome {
            Some(_) => {
                self.send_land(now);
                self.go(Phase::Landing, now, "holding; now landing");
            }
            None if !self.cmd.busy() => {
                self.send_land(now);
                self.go(Phase::Landing, now, "landing");
            }
            None => {}
        }
    }
}
