//! ArduPilot's GCS failsafe: the GCS's heartbeats heard, and what the drone does when they
//! stop.

use mavlink::dialects::common::MavSeverity;

use super::super::flavour::{Behaviour, Flavour};
use super::{Drone, Outbox};

impl Drone {
    /// A heartbeat from `sysid`: the GCS's, when it is SYSID_MYGCS.
    pub(super) fn heard(&mut self, sysid: u8, now: f64) {
        if sysid == self.cfg.gcs_sysid {
            self.last_gcs = Some(now);
            self.gcs_lost = false;
        }
    }

    /// ArduPilot's GCS failsafe (FS_GCS_ENABLE): in flight, once the GCS it heard has been
    /// silent for FS_GCS_TIMEOUT, land or return home, once per loss.
    pub(super) fn gcs_failsafe(&mut self, now: f64, on_ground: bool, out: &mut Outbox) {
        let Some(last) = self.last_gcs else { return };
        if self.flavour != Flavour::ArduPilot
            || self.cfg.gcs_failsafe == 0
            || self.gcs_lost
            || !self.armed
            || on_ground
            || now - last <= f64::from(self.cfg.gcs_timeout)
        {
            return;
        }
        self.gcs_lost = true;
        self.counters.failsafes += 1;
        let b = match self.cfg.gcs_failsafe {
            5 | 7 => Behaviour::Land,
            _ => Behaviour::Return,
        };
        if !matches!(self.behaviour, Behaviour::Land | Behaviour::Return) {
            self.set_behaviour(b, self.flavour.mode_for(b), now);
        }
        self.text(out, MavSeverity::MAV_SEVERITY_CRITICAL, "GCS Failsafe");
    }
}
