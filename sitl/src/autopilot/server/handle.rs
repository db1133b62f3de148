//! A SITL on its own thread: its endpoints and reports, truth recording, radio cuts, and
//! the stop (also on drop).

use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{Arc, Mutex};

use super::truth::Truth;
use super::{DroneReport, Endpoint, Sitl, TruthSample};

/// A SITL running on its own thread.
pub struct SitlHandle {
    stop: Arc<AtomicBool>,
    silenced: Arc<Vec<AtomicBool>>,
    thread: Option<std::thread::JoinHandle<()>>,
    report: Arc<Mutex<Vec<DroneReport>>>,
    truth: Arc<Truth>,
    endpoints: Vec<Endpoint>,
}

impl SitlHandle {
    /// The bound endpoints, drone by drone.
    pub fn endpoints(&self) -> &[Endpoint] {
        &self.endpoints
    }

    /// A snapshot of every drone (refreshed ten times a simulated second).
    pub fn report(&self) -> Vec<DroneReport> {
        self.report.lock().map(|r| r.clone()).unwrap_or_default()
    }

    /// Starts recording every drone's true state after each physics step (100 Hz of
    /// simulated time; about 3 MB per drone-hour).
    pub fn record_truth(&self) {
        self.truth.start();
    }

    /// Drone `i`'s recorded true states, oldest first.
    pub fn truth(&self, i: usize) -> Vec<TruthSample> {
        self.truth.of(i)
    }

    /// Cuts (`true`) or restores drone `i`'s radio: while cut, everything it would send
    /// and everything sent to it is dropped, as when a link fails in flight.
    pub fn silence(&self, i: usize, cut: bool) {
        if let Some(f) = self.silenced.get(i) {
            f.store(cut, Ordering::SeqCst);
        }
    }

    /// Stops the loop and waits for it; returns the final report.
    pub fn stop(mut self) -> Vec<DroneReport> {
        self.stop.store(true, Ordering::SeqCst);
        if let Some(t) = self.thread.take() {
            let _ = t.join();
        }
        self.report()
    }
}

impl Drop for SitlHandle {
    fn drop(&mut self) {
        self.stop.store(true, Ordering::SeqCst);
        if let Some(t) = self.thread.take() {
            let _ = t.join();
        }
    }
}

impl Sitl {
    /// Runs on a new thread until the handle is stopped or dropped.
    pub fn spawn(mut self) -> SitlHandle {
        let stop = Arc::new(AtomicBool::new(false));
        let report = self.report.clone();
        let truth = self.truth.clone();
        let silenced = self.silenced.clone();
        let endpoints = self.endpoints();
        let flag = stop.clone();
        let thread = std::thread::Builder::new()
            .name("sitl".into())
            .spawn(move || self.run(&flag))
            .ok();
        SitlHandle {
            stop,
            silenced,
            thread,
            report,
            truth,
            endpoints,
        }
    }
}
