//! One vehicle as the control loop holds it: its state machine, its link, and what is summed
//! of its flight for the summary.

use std::net::SocketAddr;

use swarmpilot_sitl::Vec3;
use swarmpilot_sitl::rules::Ledger;

use crate::daemon::link::LinkHandle;
use crate::daemon::safety::Interventions;
use crate::daemon::summary::AltitudeRange;
use crate::daemon::vehicle::Vehicle;

/// One vehicle of the swarm.
pub(super) struct Member {
    pub vehicle: Vehicle,
    pub link: LinkHandle,
    /// Where its autopilot's heartbeats first came from: a second source quarantines it.
    pub peer: Option<SocketAddr>,
    pub track: Track,
    /// Whether it flew under the policy at the last tick (a new flight is a new episode).
    pub was_flying: bool,
    /// Whether it was sent a setpoint in this tick.
    pub commanding: bool,
}

impl Member {
    pub fn new(vehicle: Vehicle, link: LinkHandle) -> Self {
        Self {
            vehicle,
            link,
            peer: None,
            track: Track::default(),
            was_flying: false,
            commanding: false,
        }
    }
}

/// What the summary reports of one vehicle's flight, accumulated tick by tick.
#[derive(Default)]
pub(super) struct Track {
    pub path: f32,
    /// Altitudes under the policy: lowest, sum, count, highest.
    pub alt: Option<(f32, f64, u32, f32)>,
    pub last: Option<Vec3>,
    pub start: Option<Vec3>,
    pub min_sep: Option<f32>,
    pub min_clear: Option<f32>,
    /// The policy's episode as training counts it, from telemetry: restarted at each
    /// take-off, its contact and reward sums over the run.
    pub ledger: Ledger,
    pub interventions: Interventions,
    pub policy_setpoints: u32,
    /// What the shield did to the policy's setpoints alone (not to take-off, clearing or
    /// landing), and how many it changed.
    pub policy_shield: Interventions,
    pub shielded: u32,
    /// This tick's distances to the nearest other drone and the nearest obstacle.
    pub separation_now: Option<f32>,
    pub clearance_now: Option<f32>,
}

impl Track {
    /// Counts one policy tick flown at altitude `alt`.
    pub fn fly_at(&mut self, alt: f32) {
        let (lo, sum, n, hi) = self.alt.unwrap_or((alt, 0.0, 0, alt));
        self.alt = Some((lo.min(alt), sum + f64::from(alt), n + 1, hi.max(alt)));
    }

    /// The altitudes counted by [`Track::fly_at`].
    pub fn altitudes(&self) -> Option<AltitudeRange> {
        self.alt.map(|(min, sum, n, max)| AltitudeRange {
            min,
            mean: (sum / f64::from(n)) as f32,
            max,
        })
    }
}
