//! The real-time SITL loop: one MAVLink endpoint per drone (PX4: UDP, ArduPilot: TCP
//! server), physics at 100 Hz on the simulator core, message streams per link, a tlog.
//!
//! One thread does everything with non-blocking sockets: a swarm of tens of drones at
//! PX4's default rates is a few thousand messages a second, far below what one core
//! handles, and a single thread keeps the simulation deterministic in its ordering.
//!
//! The loop and its physics are here; what a run is given is in `config`, start-up in
//! `bind`, each drone's sockets and links in `links`, the wire side in `io`, and the
//! handle of a SITL on its own thread in `handle`.

use std::io::Write;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

use serde::Serialize;

pub use config::{Endpoint, SitlConfig, SitlError};
pub use handle::SitlHandle;
pub use io::MAX_CLIENTS;
use links::{DroneIo, add_stats};
use truth::Truth;
pub use truth::TruthSample;

use super::drone::{Collider, Drone, DroneCounters, Outbox};
use super::geo::LocalFrame;
use super::wire::LinkStats;
use crate::Vec3;
use crate::geometry::{RangeSensor, World};
use crate::rng::SimRng;

/// A drone's state as the SITL reports it.
#[derive(Clone, Debug, Serialize)]
pub struct DroneReport {
    /// MAV_SYS_ID.
    pub sysid: u8,
    /// The endpoint actually bound.
    pub endpoint: Endpoint,
    /// Mode name.
    pub mode: String,
    /// Whether its motors are armed.
    pub armed: bool,
    /// What a collision crashed it into (motors off), if one did.
    pub crashed_into: Option<Collider>,
    /// World position (NED, m).
    pub position: [f32; 3],
    /// Framing counters summed over its links.
    pub link: LinkStats,
    /// Autopilot counters.
    pub counters: DroneCounters,
}

impl DroneReport {
    /// Whether a collision crashed it.
    pub fn crashed(&self) -> bool {
        self.crashed_into.is_some()
    }
}

/// The SITL, bound and ready to run.
pub struct Sitl {
    cfg: SitlConfig,
    world: World,
    frame: LocalFrame,
    sensor: RangeSensor,
    drones: Vec<Drone>,
    io: Vec<DroneIo>,
    touching: Vec<(bool, bool)>,
    touched_now: Vec<(bool, bool)>,
    rng: SimRng,
    tlog: Option<std::io::BufWriter<std::fs::File>>,
    buf: Vec<u8>,
    report: Arc<Mutex<Vec<DroneReport>>>,
    truth: Arc<Truth>,
    /// Per drone: its radio is down (traffic both ways is dropped), for link-loss tests.
    silenced: Arc<Vec<AtomicBool>>,
}

/// The autopilot clock's reading (`time_boot_ms`) at `sim` seconds of simulated time.
pub(crate) fn boot_ms(sim: f64) -> u32 {
    (sim * 1000.0) as u32
}

impl Sitl {
    /// The bound endpoints, drone by drone (ports chosen by the OS are filled in).
    pub fn endpoints(&self) -> Vec<Endpoint> {
        self.io.iter().map(|d| d.endpoint).collect()
    }

    /// Runs until `stop` is set.
    pub fn run(&mut self, stop: &AtomicBool) {
        let dt = 0.01f64;
        let t0 = Instant::now();
        let mut sim = 0.0f64;
        let mut next_report = 0.0;
        while !stop.load(Ordering::Relaxed) {
            self.poll(sim);
            let target = t0.elapsed().as_secs_f64() * self.cfg.speed;
            let mut steps = 0;
            while sim + dt <= target && steps < 200 {
                self.physics(dt as f32, sim);
                sim += dt;
                steps += 1;
                self.truth.record(&self.drones, sim);
            }
            self.streams(sim);
            if sim >= next_report {
                self.publish();
                next_report = sim + 0.1;
            }
            std::thread::sleep(Duration::from_millis(1));
        }
        if let Some(t) = &mut self.tlog {
            let _ = t.flush();
        }
        self.publish();
    }

    fn publish(&self) {
        let reports = self
            .drones
            .iter()
            .zip(&self.io)
            .map(|(d, io)| {
                let mut link = io.retired;
                for l in &io.links {
                    add_stats(&mut link, &l.scanner.stats);
                }
                DroneReport {
                    sysid: d.sysid,
                    endpoint: io.endpoint,
                    mode: d.mode_name(),
                    armed: d.armed(),
                    crashed_into: d.crashed_into(),
                    position: d.vehicle.pos.to_array(),
                    link,
                    counters: d.counters,
                }
            })
            .collect();
        if let Ok(mut r) = self.report.lock() {
            *r = reports;
        }
    }

    fn physics(&mut self, dt: f32, now: f64) {
        for d in &mut self.drones {
            d.vehicle.step(dt, &mut self.rng);
        }
        let n = self.drones.len();
        // Reused scratch: this runs at 100 Hz.
        let mut touched = std::mem::take(&mut self.touched_now);
        touched.clear();
        touched.resize(n, (false, false));
        for (i, d) in self.drones.iter_mut().enumerate() {
            let r = d.vehicle.params.radius;
            if let Some((_, prox)) = self.world.obstacle_contact(d.vehicle.pos, r) {
                d.vehicle.push_out(prox.normal, r - prox.distance);
                touched[i].0 = true;
            }
        }
        for i in 0..n {
            for j in i + 1..n {
                let (lo, hi) = self.drones.split_at_mut(j);
                let (a, b) = (&mut lo[i].vehicle, &mut hi[0].vehicle);
                let delta = b.pos - a.pos;
                let dist = delta.length();
                let contact = a.params.radius + b.params.radius;
                // Drones resting on the ground side by side do not count.
                if dist < contact && (a.altitude() > 0.05 || b.altitude() > 0.05) {
                    let normal = if dist > 1e-6 { delta / dist } else { Vec3::X };
                    a.push_out(-normal, (contact - dist) / 2.0);
                    b.push_out(normal, (contact - dist) / 2.0);
                    touched[i].1 = true;
                    touched[j].1 = true;
                }
            }
        }
        for (i, &now_touching) in touched.iter().enumerate() {
            let mut out = Outbox::default();
            let (was_o, was_d) = self.touching[i];
            if now_touching.0 && !was_o {
                self.drones[i].on_collision(false, &mut out);
            }
            if now_touching.1 && !was_d {
                self.drones[i].on_collision(true, &mut out);
            }
            self.touching[i] = now_touching;
            self.drones[i].tick(now, &mut out);
            self.deliver(i, None, out);
        }
        self.touched_now = touched;
    }
}

mod bind;
mod config;
mod handle;
mod io;
mod links;
mod truth;
