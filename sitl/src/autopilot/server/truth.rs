//! The drones' true states, recorded on demand for comparing what a ground station made
//! of their telemetry.

use std::sync::Mutex;
use std::sync::atomic::{AtomicBool, Ordering};

use super::super::drone::Drone;
use super::boot_ms;
use crate::Vec3;

/// A drone's true state at one instant of its autopilot's clock (the `time_boot_ms` its
/// telemetry of that instant carries), for comparing what a ground station made of it.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct TruthSample {
    /// The autopilot's clock (ms since boot).
    pub boot_ms: u32,
    /// World position (NED, m).
    pub pos: Vec3,
    /// World velocity (NED, m/s).
    pub vel: Vec3,
}

/// Every drone's true states after each physics step, once recording is switched on.
#[derive(Default)]
pub(super) struct Truth {
    on: AtomicBool,
    samples: Mutex<Vec<Vec<TruthSample>>>,
}

impl Truth {
    /// Records from the next physics step on.
    pub(super) fn start(&self) {
        self.on.store(true, Ordering::SeqCst);
    }

    /// Drone `i`'s recorded states, oldest first.
    pub(super) fn of(&self, i: usize) -> Vec<TruthSample> {
        self.samples
            .lock()
            .ok()
            .and_then(|t| t.get(i).cloned())
            .unwrap_or_default()
    }

    /// Every drone's state at `sim`, stamped as its telemetry of this instant is.
    pub(super) fn record(&self, drones: &[Drone], sim: f64) {
        if !self.on.load(Ordering::Relaxed) {
            return;
        }
        let Ok(mut t) = self.samples.lock() else {
            return;
        };
        t.resize_with(drones.len(), Vec::new);
        for (d, out) in drones.iter().zip(t.iter_mut()) {
            out.push(TruthSample {
                boot_ms: boot_ms(sim),
                pos: d.vehicle.pos,
                vel: d.vehicle.vel,
            });
        }
    }
}
