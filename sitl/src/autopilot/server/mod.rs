//! The real-time SITL loop: one MAVLink endpoint per drone (PX4: UDP, ArduPilot: TCP
//! server), physics at 100 Hz on the simulator core, message streams per link, a tlog.
//!
//! One thread does everything with non-blocking sockets: a swarm of tens of drones at
//! PX4's default rates is a few thousand messages a second, far below what one core
//! handles, and a single thread keeps the simulation deterministic in its ordering.

use std::io::Write;
use std::net::{SocketAddr, TcpListener, TcpStream, UdpSocket};
use std::path::PathBuf;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

use mavlink::{SigningConfig, SigningData};
use serde::Serialize;

use truth::Truth;
pub use truth::TruthSample;

use super::drone::{AutopilotConfig, Collider, Drone, DroneCounters, Outbox};
use super::flavour::Flavour;
use super::geo::LocalFrame;
use super::protocol::msg;
use super::wire::{LinkStats, Scanner};
use crate::Vec3;
use crate::dynamics::{ParamRanges, Vehicle};
use crate::geometry::{RangeSensor, World};
use crate::rng::{self, SimRng};
use crate::scene::Scene;

/// How a drone is reached.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize)]
pub enum Endpoint {
    /// PX4 style: listen on `bind`, send to `remote` until a peer speaks, then to that peer.
    Udp {
        /// Local address.
        bind: SocketAddr,
        /// Where telemetry goes before anyone has spoken.
        remote: SocketAddr,
    },
    /// ArduPilot style: a TCP server; every client is a link of its own.
    TcpServer {
        /// Local address.
        bind: SocketAddr,
    },
}

impl std::fmt::Display for Endpoint {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            Endpoint::Udp { bind, remote } => write!(f, "udp {bind} -> {remote}"),
            Endpoint::TcpServer { bind } => write!(f, "tcp server {bind}"),
        }
    }
}

/// Everything a SITL run needs.
#[derive(Clone, Debug)]
pub struct SitlConfig {
    /// Autopilot flavour of every drone.
    pub flavour: Flavour,
    /// The scene: obstacles, and drone `i` starts on the ground below `starts[i]`.
    pub scene: Scene,
    /// One endpoint per drone (their count is the number of drones).
    pub endpoints: Vec<Endpoint>,
    /// Simulation seconds per wall-clock second.
    pub speed: f64,
    /// MAV_SYS_ID of drone 0 (drone i gets `sysid_base + i`).
    pub sysid_base: u8,
    /// With a key, every link requires and sends MAVLink 2 signed frames.
    pub signing_key: Option<[u8; 32]>,
    /// Record all traffic here in the tlog format.
    pub tlog: Option<PathBuf>,
    /// Autopilot parameters.
    pub autopilot: AutopilotConfig,
    /// Airframe randomisation.
    pub dynamics: ParamRanges,
    /// Seed for the airframes and gusts.
    pub seed: u64,
}

impl SitlConfig {
    /// The conventional endpoints for `n` drones of `flavour` on `host`: PX4 instance i
    /// listens on `listen_base + i` and sends to `remote_base + i`
    /// (14580 + i and 14540 + i by default); ArduPilot instance i serves TCP on
    /// `remote_base + 10 i` (5760 + 10 i).
    pub fn conventional_endpoints(
        flavour: Flavour,
        n: usize,
        host: std::net::IpAddr,
        remote_base: u16,
        listen_base: u16,
    ) -> Vec<Endpoint> {
        (0..n as u16)
            .map(|i| match flavour {
                Flavour::Px4 => Endpoint::Udp {
                    bind: SocketAddr::new(host, listen_base + i),
                    remote: SocketAddr::new(host, remote_base + i),
                },
                Flavour::ArduPilot => Endpoint::TcpServer {
                    bind: SocketAddr::new(host, remote_base + 10 * i),
                },
            })
            .collect()
    }
}

/// The SITL could not start.
#[derive(Debug, thiserror::Error)]
// Each variant's #[error] message says what its fields are.
#[allow(missing_docs)]
pub enum SitlError {
    /// An endpoint could not be bound.
    #[error("drone {drone} (sysid {sysid}): cannot bind {addr}: {source}")]
    Bind {
        /// Drone index.
        drone: usize,
        /// Its sysid.
        sysid: u8,
        /// Address.
        addr: SocketAddr,
        /// Cause (e.g. address in use).
        source: std::io::Error,
    },
    /// More drones than the scene places.
    #[error("the scene `{scene}` places {placed} drones, {asked} endpoints were given")]
    TooManyDrones {
        /// Scene name.
        scene: String,
        /// Starts in the scene.
        placed: usize,
        /// Endpoints given.
        asked: usize,
    },
    /// The tlog could not be created.
    #[error("cannot create tlog {path}: {source}")]
    Tlog {
        path: PathBuf,
        source: std::io::Error,
    },
    /// A sysid would exceed 255.
    #[error("sysid base {base} with {n} drones exceeds 255")]
    Sysid { base: u8, n: usize },
}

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

struct Link {
    scanner: Scanner,
    io: LinkIo,
    /// `(message id, interval s (infinite = off), next due)`.
    streams: Vec<(u32, f64, f64)>,
    closed: bool,
}

enum LinkIo {
    Udp { partner: SocketAddr },
    Tcp(TcpStream),
}

struct DroneIo {
    endpoint: Endpoint,
    udp: Option<UdpSocket>,
    tcp: Option<TcpListener>,
    links: Vec<Link>,
    retired: LinkStats,
    seq: u8,
    tx_signing: Option<SigningData>,
    /// Verification state shared by all of this drone's links (replays are per drone).
    rx_signing: RxSigning,
}

type RxSigning = Option<Arc<(SigningData, [u8; 32])>>;

/// Messages each drone streams by default and their rates (Hz), per flavour. PX4's are its
/// onboard-link defaults; ArduPilot's are typical SRx stream rates.
fn default_streams(f: Flavour) -> &'static [(u32, f64)] {
    match f {
        Flavour::Px4 => &[
            (msg::HEARTBEAT, 1.0),
            (msg::SYS_STATUS, 5.0),
            (msg::SYSTEM_TIME, 1.0),
            (msg::ATTITUDE, 100.0),
            (msg::LOCAL_POSITION_NED, 30.0),
            (msg::GLOBAL_POSITION_INT, 50.0),
            (msg::POSITION_TARGET_LOCAL_NED, 10.0),
            (msg::HOME_POSITION, 0.5),
            (msg::EXTENDED_SYS_STATE, 5.0),
            (msg::OBSTACLE_DISTANCE, 10.0),
        ],
        Flavour::ArduPilot => &[
            (msg::HEARTBEAT, 1.0),
            (msg::SYS_STATUS, 2.0),
            (msg::SYSTEM_TIME, 1.0),
            (msg::ATTITUDE, 10.0),
            (msg::LOCAL_POSITION_NED, 10.0),
            (msg::GLOBAL_POSITION_INT, 10.0),
            (msg::POSITION_TARGET_LOCAL_NED, 4.0),
            (msg::HOME_POSITION, 0.2),
            (msg::EXTENDED_SYS_STATE, 2.0),
            (msg::OBSTACLE_DISTANCE, 5.0),
        ],
    }
}

/// Messages that can be requested or streamed on request.
const PRODUCIBLE: [u32; 11] = [
    msg::HEARTBEAT,
    msg::SYS_STATUS,
    msg::SYSTEM_TIME,
    msg::ATTITUDE,
    msg::LOCAL_POSITION_NED,
    msg::GLOBAL_POSITION_INT,
    msg::POSITION_TARGET_LOCAL_NED,
    msg::AUTOPILOT_VERSION,
    msg::HOME_POSITION,
    msg::EXTENDED_SYS_STATE,
    msg::OBSTACLE_DISTANCE,
];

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
    /// Builds the drones and binds every endpoint.
    pub fn bind(cfg: SitlConfig) -> Result<Self, SitlError> {
        let n = cfg.endpoints.len();
        if n > cfg.scene.starts.len() {
            return Err(SitlError::TooManyDrones {
                scene: cfg.scene.name.clone(),
                placed: cfg.scene.starts.len(),
                asked: n,
            });
        }
        if usize::from(cfg.sysid_base) + n > 256 || cfg.sysid_base == 0 {
            return Err(SitlError::Sysid {
                base: cfg.sysid_base,
                n,
            });
        }
        let mut r = rng::stream(cfg.seed, 0x5171);
        let mut drones = Vec::with_capacity(n);
        let mut io = Vec::with_capacity(n);
        for (i, ep) in cfg.endpoints.iter().enumerate() {
            let sysid = cfg.sysid_base + i as u8;
            let start = cfg.scene.starts[i];
            let vehicle = Vehicle::new(
                cfg.dynamics.sample(&mut r),
                Vec3::new(start.x, start.y, 0.0),
            );
            drones.push(Drone::new(
                i,
                sysid,
                cfg.flavour,
                cfg.autopilot.clone(),
                vehicle,
            ));
            let rx_signing: RxSigning = cfg.signing_key.map(|k| {
                Arc::new((
                    SigningData::from_config(SigningConfig::new(k, 0, true, false)),
                    k,
                ))
            });
            let bind_err = |addr, source| SitlError::Bind {
                drone: i,
                sysid,
                addr,
                source,
            };
            let (endpoint, udp, tcp, links) = match *ep {
                Endpoint::Udp { bind, remote } => {
                    let s = UdpSocket::bind(bind).map_err(|e| bind_err(bind, e))?;
                    s.set_nonblocking(true).map_err(|e| bind_err(bind, e))?;
                    let local = s.local_addr().map_err(|e| bind_err(bind, e))?;
                    let link = Link::new(
                        cfg.flavour,
                        rx_signing.clone(),
                        LinkIo::Udp { partner: remote },
                    );
                    (
                        Endpoint::Udp {
                            bind: local,
                            remote,
                        },
                        Some(s),
                        None,
                        vec![link],
                    )
                }
                Endpoint::TcpServer { bind } => {
                    let l = TcpListener::bind(bind).map_err(|e| bind_err(bind, e))?;
                    l.set_nonblocking(true).map_err(|e| bind_err(bind, e))?;
                    let local = l.local_addr().map_err(|e| bind_err(bind, e))?;
                    (
                        Endpoint::TcpServer { bind: local },
                        None,
                        Some(l),
                        Vec::new(),
                    )
                }
            };
            let tx_signing = cfg
                .signing_key
                .map(|k| SigningData::from_config(SigningConfig::new(k, 0, true, false)));
            io.push(DroneIo {
                endpoint,
                udp,
                tcp,
                links,
                retired: LinkStats::default(),
                seq: 0,
                tx_signing,
                rx_signing,
            });
        }
        let tlog = match &cfg.tlog {
            Some(p) => Some(std::io::BufWriter::new(std::fs::File::create(p).map_err(
                |source| SitlError::Tlog {
                    path: p.clone(),
                    source,
                },
            )?)),
            None => None,
        };
        let s = Self {
            world: cfg.scene.world(),
            frame: LocalFrame::new(cfg.scene.origin),
            sensor: RangeSensor::new(72, 20.0, false),
            touching: vec![(false, false); n],
            touched_now: Vec::with_capacity(n),
            drones,
            io,
            rng: rng::stream(cfg.seed, 0x5172),
            tlog,
            buf: Vec::with_capacity(300),
            report: Arc::new(Mutex::new(Vec::new())),
            truth: Arc::new(Truth::default()),
            silenced: Arc::new((0..n).map(|_| AtomicBool::new(false)).collect()),
            cfg,
        };
        s.publish();
        Ok(s)
    }

    /// The bound endpoints, drone by drone (ports chosen by the OS are filled in).
    pub fn endpoints(&self) -> Vec<Endpoint> {
        self.io.iter().map(|d| d.endpoint).collect()
    }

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

impl Link {
    fn new(flavour: Flavour, signing: RxSigning, io: LinkIo) -> Self {
        let streams = default_streams(flavour)
            .iter()
            .map(|&(id, hz)| (id, 1.0 / hz, 0.0))
            .collect();
        Self {
            scanner: Scanner::with_signing(signing),
            io,
            streams,
            closed: false,
        }
    }
}

fn add_stats(into: &mut LinkStats, s: &LinkStats) {
    into.frames += s.frames;
    into.garbage_bytes += s.garbage_bytes;
    into.truncated += s.truncated;
    into.bad_crc += s.bad_crc;
    into.unknown_id += s.unknown_id;
    into.undecodable += s.undecodable;
    into.bad_flags += s.bad_flags;
    into.unsigned_rejected += s.unsigned_rejected;
    into.bad_signature += s.bad_signature;
    into.replayed += s.replayed;
    into.sent += s.sent;
    into.send_failed += s.send_failed;
}

mod io;
mod truth;
