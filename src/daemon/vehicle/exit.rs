//! The way out: a stop or mission end holds and lands every airborne vehicle, first
//! clearing the ones stopped too tight to land (`safety::landing`) to a spot with room.

use swarmpilot_sitl::Vec3;
use tokio::time::{Duration, Instant};

use super::{Intent, Phase, Sample, Vehicle};
use crate::daemon::safety::landing::WAYPOINT_TOLERANCE;
use mavlink::dialects::common::MavCmd;

/// At the last waypoint, the drone must also have slowed below this (m/s) before the
/// autopilot takes over.
pub const SETTLED_SPEED: f32 = 0.5;
/// Clearing that takes longer than this is given up: hold and land where it is.
pub const CLEARING_TIMEOUT: Duration = Duration::from_secs(30);

impl Vehicle {
    /// Whether the swarm should plan this vehicle's landing now: it is flying under the
    /// policy, the way out has begun, and nothing is planned yet.
    pub fn wants_landing_plan(&self) -> bool {
        self.phase == Phase::Flying && self.landing_route.is_none()
    }

    /// The planned way to its landing spot (shared frame; empty: land where it is).
    pub fn set_landing_route(&mut self, route: Vec<Vec3>) {
        self.landing_route = Some(route);
    }

    /// The clearing route still to fly.
    pub fn landing_route(&self) -> &[Vec3] {
        self.landing_route.as_deref().unwrap_or_default()
    }

    /// Passes the next waypoint of the clearing route (the swarm saw the one after it in
    /// plain sight); the last one stays.
    pub fn skip_waypoint(&mut self) {
        if let Some(r) = self.landing_route.as_mut()
            && r.len() > 1
        {
            r.remove(0);
        }
    }

    /// Where this vehicle comes down, or is down, if that is known: its landing spot once
    /// planned, or where it is when it is landing, holding to land, at its goal or on the
    /// ground. The swarm keeps other drones' landing spots clear of these.
    pub fn landing_spot(&self) -> Option<Vec3> {
        let here = self.tel.global.map(|g| g.pos);
        match (&self.landing_route, &self.phase) {
            (Some(r), _) if !r.is_empty() => r.last().copied(),
            (_, Phase::Flying | Phase::TakingOff) if self.landing_route.is_none() => None,
            (_, Phase::Observed) if self.tel.airborne() => None,
            _ => here,
        }
    }

    /// Shutdown: airborne vehicles hold, then land, a vehicle in a tight spot after
    /// clearing it. A flying vehicle waits for fresh telemetry to be planned for. Returns
    /// true when it took this tick.
    pub(super) fn shutdown_step(&mut self, now: Instant, fresh: bool) -> bool {
        match self.phase {
            // No plan without a position: nothing is sent while stale, and the link-loss
            // rule takes over if it stays so.
            Phase::Flying if self.landing_route.is_none() && !fresh => true,
            Phase::PreStreaming
            | Phase::EnteringControl
            | Phase::Arming
            | Phase::Ready
            | Phase::ConfiguringStreams(_)
            | Phase::Connecting
                if !self.tel.airborne() =>
            {
                if self.tel.armed && !self.cmd.busy() {
                    self.cmd.send(
                        MavCmd::MAV_CMD_COMPONENT_ARM_DISARM,
                        [0.0; 7],
                        now,
                        &mut self.outbox,
                    );
                }
                self.go(
                    Phase::Aborted("shut down before take-off".into()),
                    now,
                    "shutdown",
                );
                true
            }
            Phase::Flying if self.landing_route.as_ref().is_some_and(|r| !r.is_empty()) => {
                let route = self.landing_route.as_deref().unwrap_or_default();
                let why = format!(
                    "shutdown: too tight to land here; clearing to ({:.1}, {:.1}) first",
                    route[route.len() - 1].x,
                    route[route.len() - 1].y
                );
                self.go(Phase::Clearing, now, why);
                true
            }
            Phase::PreStreaming
            | Phase::EnteringControl
            | Phase::Arming
            | Phase::TakingOff
            | Phase::Flying
            | Phase::Arrived => {
                self.send_hold_mode(now);
                self.go(Phase::Holding, now, "shutdown: hold, then land");
                true
            }
            _ => false,
        }
    }

    /// One tick of clearing: pass waypoints as they are reached; at the last, once slow,
    /// hand over to the autopilot's hold and land. Gives up after [`CLEARING_TIMEOUT`], and
    /// stands down if a pilot took the vehicle out of our mode.
    pub(super) fn clearing_step(&mut self, fresh: Option<Sample>, now: Instant) {
        if self.mode_confirmed && !self.in_control_mode() {
            let why = format!(
                "the autopilot left our mode while clearing (custom_mode {:#x}): standing down",
                self.tel.custom_mode
            );
            self.go(Phase::Aborted(why.clone()), now, why);
            return;
        }
        if now.saturating_duration_since(self.since) > CLEARING_TIMEOUT {
            tracing::warn!(vehicle = %self.cfg.name, "clearing took too long: landing where it is");
            self.send_hold_mode(now);
            self.go(Phase::Holding, now, "clearing timed out; hold, then land");
            return;
        }
        let Some(s) = fresh else { return };
        let route = self.landing_route.get_or_insert_with(Vec::new);
        while route.len() > 1 && s.pos.distance(route[0]) < WAYPOINT_TOLERANCE {
            route.remove(0);
        }
        let settled = route.first().is_none_or(|&p| {
            s.pos.distance(p) < WAYPOINT_TOLERANCE && s.vel.length() < SETTLED_SPEED
        });
        if settled {
            route.clear();
            self.send_hold_mode(now);
            self.go(Phase::Holding, now, "clear of obstacles; hold, then land");
        }
    }

    /// Toward the next waypoint of the clearing route.
    pub(super) fn clearing_intent(&self) -> Intent {
        match self.landing_route().first() {
            Some(&p) => Intent::Goto(p),
            None => Intent::None,
        }
    }
}
