//! What it asks of its autopilot: the control and hold modes, take-off and landing, and
//! a refused request retried or, after [`ATTEMPTS`], the end of its flight.

use mavlink::dialects::common::MavCmd;
use swarmpilot_sitl::autopilot::Flavour;
use swarmpilot_sitl::autopilot::flavour::{ardupilot, px4};
use tokio::time::Instant;

use super::{ATTEMPTS, Outcome, Phase, RETRY_WAIT, Vehicle};

impl Vehicle {
    /// " (autopilot: <its last STATUSTEXT>)", or nothing: appended to reasons it gave.
    pub(super) fn autopilot_says(&self) -> String {
        self.tel
            .last_text
            .as_ref()
            .map(|t| format!(" (autopilot: {t})"))
            .unwrap_or_default()
    }

    pub(super) fn control_mode(&self) -> (f32, f32) {
        match self.flavour() {
            Some(Flavour::ArduPilot) => (ardupilot::GUIDED as f32, 0.0),
            _ => (f32::from(px4::OFFBOARD), 0.0),
        }
    }

    pub(super) fn in_control_mode(&self) -> bool {
        match self.flavour() {
            Some(Flavour::ArduPilot) => self.tel.custom_mode == ardupilot::GUIDED,
            _ => (self.tel.custom_mode >> 16) & 0xFF == u32::from(px4::OFFBOARD),
        }
    }

    pub(super) fn send_mode(&mut self, main: f32, sub: f32, now: Instant) {
        // Only a heartbeat that follows the request may confirm it: the last one may still
        // show our mode from before a link loss, or the mode being left.
        self.mode_confirmed = false;
        self.mode_requested_at = Some(now);
        let armed = if self.tel.armed { 128.0 } else { 0.0 };
        self.cmd.send(
            MavCmd::MAV_CMD_DO_SET_MODE,
            [1.0 + armed, main, sub, 0.0, 0.0, 0.0, 0.0],
            now,
            &mut self.outbox,
        );
    }

    pub(super) fn send_hold_mode(&mut self, now: Instant) {
        match self.flavour() {
            Some(Flavour::ArduPilot) => self.send_mode(ardupilot::LOITER as f32, 0.0, now),
            _ => self.send_mode(f32::from(px4::AUTO), f32::from(px4::AUTO_LOITER), now),
        }
    }

    pub(super) fn send_land(&mut self, now: Instant) {
        self.cmd.send(
            MavCmd::MAV_CMD_NAV_LAND,
            [0.0, 0.0, 0.0, f32::NAN, f32::NAN, f32::NAN, f32::NAN],
            now,
            &mut self.outbox,
        );
    }

    pub(super) fn start_takeoff(&mut self, now: Instant, alt: f32) {
        let g = self.ground_z.unwrap_or(self.hold.z);
        self.ground_z = Some(g);
        // PX4 climbs on OFFBOARD position setpoints; ArduPilot needs NAV_TAKEOFF in GUIDED.
        self.hold.z = g - alt;
        if self.flavour() == Some(Flavour::ArduPilot) {
            self.send_takeoff(alt, now);
        }
        self.go(Phase::TakingOff, now, "armed; taking off");
    }

    pub(super) fn send_takeoff(&mut self, alt: f32, now: Instant) {
        self.cmd.send(
            MavCmd::MAV_CMD_NAV_TAKEOFF,
            [0.0, 0.0, 0.0, f32::NAN, f32::NAN, f32::NAN, alt],
            now,
            &mut self.outbox,
        );
    }

    pub(super) fn refused(&mut self, o: Outcome, back_to: Phase, now: Instant) {
        self.attempts += 1;
        let what = match o {
            Outcome::Refused(c, r) => format!("{c:?} refused: {r:?}"),
            Outcome::NoAnswer(c) => format!("{c:?} unanswered"),
            Outcome::Accepted(c) => format!("{c:?} accepted"),
        };
        let text = self.autopilot_says();
        if self.attempts >= ATTEMPTS {
            let why = format!("{what}{text}, {} times", self.attempts);
            tracing::warn!(vehicle = %self.cfg.name, "aborting: {why}");
            self.go(Phase::Aborted(why.clone()), now, why);
        } else {
            tracing::warn!(vehicle = %self.cfg.name, "{what}{text}; retrying");
            if self.phase != back_to {
                self.go(back_to, now, what);
            }
            self.retry_at = Some(now + RETRY_WAIT);
        }
    }
}
