//! The control loop: telemetry in, state machines, observations, the policy, the safety
//! layer, setpoints out, every tick; and the orderly stop.
//!
//! The loop and its tick are here; what one tick does to telemetry is in [`observe`],
//! what goes out in [`setpoints`], and what is shown and summarised in [`report`].

mod observe;
mod obslog;
mod report;
mod setpoints;

use std::net::SocketAddr;
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};

use mavlink::dialects::common::MavMessage;
use swarmpilot_sitl::Vec3;
use swarmpilot_sitl::geometry::World;
use swarmpilot_sitl::rules::Ledger;
use swarmpilot_sitl::task::{Encoder, History, TaskConfig};
use tokio::sync::{mpsc, watch};
use tokio::time::{Duration, Instant};

use super::config::Config;
use super::link::{self, Inbound, LinkHandle, LinkSpec, OpenError, Tlog};
use super::safety::{Interventions, Shield};
use super::summary::RunSummary;
use super::vehicle::{Ctx, Intent, Phase, Vehicle};
use super::viz::{Level, Viz};
use super::worker::Worker;
use crate::policy::PolicyError;

/// Why the daemon could not run.
#[derive(Debug, thiserror::Error)]
pub enum DaemonError {
    /// The model folder is unusable.
    #[error(transparent)]
    Policy(#[from] PolicyError),
    /// An output file could not be created.
    #[error("{path}: {source}")]
    Output {
        /// The file.
        path: std::path::PathBuf,
        /// The cause.
        source: std::io::Error,
    },
    /// A vehicle's endpoint could not be opened (a port in use, a missing device).
    #[error("vehicle {vehicle}: cannot open {source}")]
    Endpoint {
        /// The vehicle's name.
        vehicle: String,
        /// The endpoint and the cause.
        source: OpenError,
    },
    /// The visualisation sink failed to open.
    #[error("{0}")]
    Viz(String),
    /// The model's step does not match the control rate.
    #[error(
        "daemon.rate_hz = {rate} Hz, but the policy was trained at {trained} Hz (task policy_dt)"
    )]
    Rate {
        /// Configured.
        rate: f32,
        /// Trained.
        trained: f32,
    },
}

/// The tlog is flushed every this many ticks (a second at 10 Hz).
const TLOG_FLUSH_TICKS: u32 = 10;

/// Knobs for the caller (tests, the demo): stop the run, stall the policy.
#[derive(Debug, Default)]
pub struct Control {
    /// Set to stop as on Ctrl-C (hold, then land, then exit).
    pub stop: AtomicBool,
    /// Every later policy batch waits this long first (a hung policy, for tests).
    pub stall_policy_ms: AtomicU64,
}

/// What the caller can watch while the daemon runs (updated every tick).
#[derive(Debug, Default)]
pub struct Bound {
    /// Local address of each vehicle's link.
    pub addrs: std::sync::Mutex<Vec<Option<SocketAddr>>>,
    /// Each vehicle's state machine phase.
    pub phases: std::sync::Mutex<Vec<String>>,
    /// Whether each vehicle was sent a setpoint in the last tick.
    pub commanding: std::sync::Mutex<Vec<bool>>,
}

/// What the summary reports of one vehicle's flight, accumulated tick by tick.
#[derive(Default)]
struct Track {
    path: f32,
    last: Option<Vec3>,
    start: Option<Vec3>,
    min_sep: Option<f32>,
    min_clear: Option<f32>,
    /// The policy's episode as training counts it, from telemetry: restarted at each
    /// take-off, its contact and reward sums over the run.
    ledger: Ledger,
    interventions: Interventions,
    policy_setpoints: u32,
    /// What the shield did to the policy's setpoints alone (not to take-off, clearing or
    /// landing), and how many it changed.
    policy_shield: Interventions,
    shielded: u32,
    /// This tick's distances to the nearest other drone and the nearest obstacle.
    separation_now: Option<f32>,
    clearance_now: Option<f32>,
}

/// Runs the swarm until every vehicle is done, or a stop.
pub async fn run(
    cfg: Config,
    control: Arc<Control>,
    bound: Arc<Bound>,
) -> Result<RunSummary, DaemonError> {
    let task = TaskConfig::default();
    let trained_hz = 1.0 / task.policy_dt;
    if (cfg.daemon.rate_hz - trained_hz).abs() > 0.01 {
        return Err(DaemonError::Rate {
            rate: cfg.daemon.rate_hz,
            trained: trained_hz,
        });
    }
    let n = cfg.vehicles.len();
    let commanded: Vec<usize> = (0..n).filter(|&i| cfg.vehicles[i].commanded).collect();
    let worker = Worker::start(&cfg.daemon.policy, commanded.len().max(1))?;
    let viz = Viz::open(&cfg.rerun).map_err(DaemonError::Viz)?;
    let tlog: Option<Tlog> = match &cfg.daemon.tlog {
        Some(p) => Some(link::open_tlog(p).map_err(|source| DaemonError::Output {
            path: p.clone(),
            source,
        })?),
        None => None,
    };
    let obs_log = match &cfg.daemon.obs_log {
        Some(p) => Some(
            obslog::ObsLog::create(p).map_err(|source| DaemonError::Output {
                path: p.clone(),
                source,
            })?,
        ),
        None => None,
    };
    let world = cfg.map.world();
    viz.map(
        &cfg.map,
        &cfg.vehicles
            .iter()
            .map(|v| (v.name.clone(), v.goal))
            .collect::<Vec<_>>(),
        &cfg.safety.geofence,
    );
    let (in_tx, mut in_rx) = mpsc::channel::<Inbound>(8192);
    let t0 = Instant::now();
    let (health_tx, health_rx) = watch::channel(t0);
    let mut links: Vec<LinkHandle> = Vec::with_capacity(n);
    for (i, v) in cfg.vehicles.iter().enumerate() {
        let spec = LinkSpec {
            endpoint: v.endpoint.clone(),
            vehicle_sysid: v.sysid,
            sysid: cfg.daemon.sysid,
            key: v.signing_key,
        };
        let link = link::spawn(i, spec, in_tx.clone(), health_rx.clone(), tlog.clone())
            .await
            .map_err(|source| DaemonError::Endpoint {
                vehicle: v.name.clone(),
                source,
            })?;
        links.push(link);
    }
    drop(in_tx);
    tracing::info!(vehicles = n, model = %worker.model, "daemon up");
    let mut s = Swarm {
        period: Duration::from_secs_f32(1.0 / cfg.daemon.rate_hz),
        vehicles: cfg
            .vehicles
            .iter()
            .map(|v| Vehicle::new(v.clone(), t0))
            .collect(),
        shield: Shield::new(cfg.safety.clone(), &cfg.map.arena),
        encoder: Encoder::new(&task),
        history: History::new(task.history, n, task.step_obs_len()),
        obs: vec![0.0; n * task.step_obs_len()],
        ranges: vec![0.0; n * task.sensor.rays()],
        was_flying: vec![false; n],
        peers: vec![None; n],
        tracks: (0..n).map(|_| Track::default()).collect(),
        bufs: Some((Vec::new(), Vec::new())),
        lat_excl: Vec::new(),
        lat_incl: Vec::new(),
        infer: Vec::new(),
        started: false,
        stop_at: None,
        mission_end: None,
        last_clearing: None,
        ticks: 0,
        commanding: vec![false; n],
        commanded,
        obs_log,
        task,
        world,
        worker,
        viz,
        links,
        cfg,
        t0,
    };
    let mut tick = tokio::time::interval(s.period);
    tick.set_missed_tick_behavior(tokio::time::MissedTickBehavior::Skip);
    #[cfg(unix)]
    let mut term = tokio::signal::unix::signal(tokio::signal::unix::SignalKind::terminate()).ok();
    let ctrl_c = tokio::signal::ctrl_c();
    tokio::pin!(ctrl_c);
    // A finished future must not be polled again: the branch is off after the first Ctrl-C.
    let mut ctrl_c_seen = false;
    loop {
        #[cfg(unix)]
        let term_fut = async {
            match term.as_mut() {
                Some(t) => {
                    t.recv().await;
                }
                None => std::future::pending::<()>().await,
            }
        };
        #[cfg(not(unix))]
        let term_fut = std::future::pending::<()>();
        tokio::select! {
            f = in_rx.recv() => match f {
                Some(f) => s.on_inbound(f),
                None => break,
            },
            _ = tick.tick() => {
                if let Ok(mut a) = bound.addrs.lock() {
                    *a = s.links.iter().map(|l| *l.local.borrow()).collect();
                }
                if control.stop.load(Ordering::Relaxed) {
                    s.begin_stop("stop requested");
                }
                s.worker.set_stall_ms(control.stall_policy_ms.load(Ordering::Relaxed));
                health_tx.send_replace(Instant::now());
                while let Ok(f) = in_rx.try_recv() {
                    s.on_inbound(f);
                }
                s.tick().await;
                // A tlog read while the daemon runs (a viewer, a test) is at most a second old.
                if let Some(t) = &tlog
                    && s.ticks.is_multiple_of(u64::from(TLOG_FLUSH_TICKS))
                {
                    link::flush_tlog(t);
                }
                if let Ok(mut p) = bound.phases.lock() {
                    *p = s.vehicles.iter().map(|v| v.phase.name().to_string()).collect();
                }
                if let Ok(mut c) = bound.commanding.lock() {
                    c.clone_from(&s.commanding);
                }
                if s.done() {
                    break;
                }
            }
            _ = &mut ctrl_c, if !ctrl_c_seen => {
                ctrl_c_seen = true;
                s.begin_stop("Ctrl-C");
            }
            _ = term_fut => s.begin_stop("SIGTERM"),
        }
    }
    // Let the links write out what is queued (acks of the final commands).
    tokio::time::sleep(Duration::from_millis(100)).await;
    if let Some(t) = &tlog {
        link::flush_tlog(t);
    }
    s.flush_obs_log();
    s.viz.close();
    Ok(s.summary())
}

struct Swarm {
    cfg: Config,
    task: TaskConfig,
    world: World,
    worker: Worker,
    viz: Viz,
    links: Vec<LinkHandle>,
    vehicles: Vec<Vehicle>,
    commanded: Vec<usize>,
    obs_log: Option<obslog::ObsLog>,
    shield: Shield,
    encoder: Encoder,
    history: History,
    obs: Vec<f32>,
    ranges: Vec<f32>,
    was_flying: Vec<bool>,
    peers: Vec<Option<SocketAddr>>,
    tracks: Vec<Track>,
    bufs: Option<(Vec<f32>, Vec<f32>)>,
    lat_excl: Vec<f64>,
    lat_incl: Vec<f64>,
    infer: Vec<f64>,
    started: bool,
    stop_at: Option<Instant>,
    mission_end: Option<Instant>,
    /// The last tick on which a vehicle was clearing to a landing spot (a stop waits).
    last_clearing: Option<Instant>,
    ticks: u64,
    period: Duration,
    t0: Instant,
    commanding: Vec<bool>,
}

impl Swarm {
    fn t(&self) -> f64 {
        self.t0.elapsed().as_secs_f64()
    }

    fn begin_stop(&mut self, why: &str) {
        if self.stop_at.is_none() {
            tracing::warn!("{why}: airborne vehicles hold, then land");
            self.stop_at = Some(Instant::now());
            self.viz
                .event(self.t(), "swarm", Level::Warn, &format!("{why}: stopping"));
        }
    }

    fn on_inbound(&mut self, f: Inbound) {
        let i = f.vehicle;
        let sysid = f.header.system_id as u8;
        let is_autopilot_beat = matches!(&f.msg, MavMessage::HEARTBEAT(h)
            if h.autopilot != mavlink::dialects::common::MavAutopilot::MAV_AUTOPILOT_INVALID);
        // The link passes on its own vehicle's frames only (it counts the others): a sysid
        // claimed on a link that is not its own never touches the vehicle that owns it.
        if sysid != self.vehicles[i].cfg.sysid || f.header.component_id != 1 {
            return;
        }
        if is_autopilot_beat && let Some(peer) = f.peer {
            match self.peers[i] {
                None => self.peers[i] = Some(peer),
                Some(p) if p != peer => {
                    let why = format!("sysid {sysid} claimed by two sources: {p} and {peer}");
                    self.vehicles[i].quarantine(f.at, why.clone());
                    self.viz.event(
                        self.t(),
                        &self.vehicles[i].cfg.name.clone(),
                        Level::Error,
                        &why,
                    );
                    return;
                }
                Some(_) => {}
            }
        }
        let was = matches!(self.vehicles[i].phase, Phase::Quarantined(_));
        self.vehicles[i].on_message(&f.msg, f.at, &self.cfg.frame);
        if !was && let Phase::Quarantined(why) = &self.vehicles[i].phase {
            let why = why.clone();
            self.viz.event(
                self.t(),
                &self.vehicles[i].cfg.name.clone(),
                Level::Error,
                &why,
            );
        }
    }

    fn ctx(&self, now: Instant) -> Ctx {
        let d = &self.cfg.daemon;
        Ctx {
            now,
            go: self.started,
            shutdown: self.stop_at.is_some() || self.mission_end.is_some(),
            goal_radius: self.task.goal_radius,
            on_arrival: d.on_arrival,
            arrival_hold_s: d.arrival_hold_s,
            telemetry_timeout_s: self.cfg.safety.telemetry_timeout_s,
            link_timeout_s: self.cfg.safety.link_timeout_s,
            position_hz: d.position_hz,
        }
    }

    /// Refuses (aborts, on the ground) every ready vehicle that stands outside the flight
    /// area or on its boundary: the geofence's polygon, or the arena's box.
    fn refuse_starts_outside(&mut self, now: Instant) {
        for &i in &self.commanded {
            let v = &mut self.vehicles[i];
            let Some(s) = v.tel.global.filter(|_| matches!(v.phase, Phase::Ready)) else {
                continue;
            };
            let inset = self.shield.fence.inset(s.pos);
            if inset <= 0.0 {
                let why = format!(
                    "starts outside the flight area (safety.geofence, or the map's arena): at {:.1} m north, {:.1} m east, {:.1} m beyond its edge",
                    s.pos.x, s.pos.y, -inset
                );
                v.refuse(now, why);
            }
        }
    }

    async fn tick(&mut self) {
        let start = Instant::now();
        self.ticks += 1;
        // Start once every commanded vehicle is ready, or at the start timeout without the
        // ones that are not.
        if !self.started {
            let ready = self.commanded.iter().all(|&i| {
                matches!(self.vehicles[i].phase, Phase::Ready) || self.vehicles[i].phase.is_final()
            });
            let timed_out = start.saturating_duration_since(self.t0).as_secs_f32()
                > self.cfg.daemon.start_timeout_s;
            if ready || timed_out {
                self.started = true;
                for &i in &self.commanded {
                    let v = &mut self.vehicles[i];
                    if !matches!(v.phase, Phase::Ready) && !v.phase.is_final() {
                        let why = format!(
                            "not ready within {} s ({})",
                            self.cfg.daemon.start_timeout_s,
                            v.phase.name()
                        );
                        v.quarantine(start, why);
                    }
                }
                self.refuse_starts_outside(start);
                self.viz.event(self.t(), "swarm", Level::Info, "start");
            }
        }
        if self.mission_end.is_none()
            && let Some(first) = self.vehicles.iter().filter_map(|v| v.flight_start).min()
            && start.saturating_duration_since(first).as_secs_f32()
                > self.cfg.daemon.mission_timeout_s
        {
            tracing::warn!("mission timeout: everything lands");
            self.mission_end = Some(start);
        }
        let ctx = self.ctx(start);
        if ctx.shutdown {
            self.guide_landings(start);
        }
        let mut intents = Vec::with_capacity(self.vehicles.len());
        for v in &mut self.vehicles {
            intents.push(v.tick(&ctx));
        }
        if self.vehicles.iter().any(|v| v.phase == Phase::Clearing) {
            self.last_clearing = Some(start);
        }
        self.report_transitions();
        self.observe(start);
        // Policy: one batch for the commanded drones that fly.
        let flying: Vec<bool> = intents.iter().map(|i| *i == Intent::Policy).collect();
        let mut actions: Option<Vec<f32>> = None;
        let mut infer_s = 0.0;
        if self.commanded.iter().any(|&i| flying[i]) {
            let (l, sl) = (self.task.history, self.task.step_obs_len());
            let (mut obs, mut mask) = self.bufs.take().unwrap_or_default();
            obs.resize(self.worker.batch * l * sl, 0.0);
            mask.resize(self.worker.batch * l, 0.0);
            for (r, &i) in self.commanded.iter().enumerate() {
                self.history.window(
                    i,
                    &mut obs[r * l * sl..(r + 1) * l * sl],
                    &mut mask[r * l..(r + 1) * l],
                );
            }
            let deadline = Duration::from_secs_f32(self.cfg.safety.policy_timeout_s);
            match self.worker.submit(obs, mask) {
                Some(rx) => match tokio::time::timeout(deadline, rx).await {
                    Ok(Ok(reply)) => {
                        infer_s = reply.took.as_secs_f64();
                        self.infer.push(infer_s);
                        match reply.actions {
                            Ok(a) => actions = Some(a),
                            Err(e) => tracing::error!("policy failed: {e}"),
                        }
                        self.bufs = Some((reply.obs, reply.mask));
                    }
                    // Late: its answer is dropped when it comes; nothing stale is flown.
                    _ => tracing::warn!(
                        "policy missed its {:.0} ms deadline: no setpoints this tick",
                        deadline.as_secs_f32() * 1e3
                    ),
                },
                None => tracing::warn!(
                    "policy still busy with an earlier batch: no setpoints this tick"
                ),
            }
        }
        // Setpoints.
        let amap = self.task.action_map();
        let mut sent_vel: Vec<Option<Vec3>> = vec![None; self.vehicles.len()];
        let mut policy_vel: Vec<Option<Vec3>> = vec![None; self.vehicles.len()];
        self.commanding.fill(false);
        for (r, &i) in self.commanded.clone().iter().enumerate() {
            match intents[i] {
                Intent::Policy => {
                    let Some(a) = actions
                        .as_ref()
                        .map(|a| [a[r * 3], a[r * 3 + 1], a[r * 3 + 2]])
                    else {
                        self.tracks[i].interventions.policy_stale += 1;
                        continue;
                    };
                    let san = amap.map(a);
                    if san.repaired {
                        self.tracks[i].interventions.non_finite += 1;
                    }
                    self.tracks[i].ledger.last_action = san.action;
                    policy_vel[i] = Some(san.velocity);
                    let Some(me) = self.vehicles[i]
                        .tel
                        .fresh(start, self.cfg.safety.telemetry_timeout_s)
                    else {
                        self.tracks[i].interventions.telemetry_stale += 1;
                        continue;
                    };
                    let others = self.neighbours(i, start);
                    let mut count = Interventions::default();
                    let v = self.shield.filter(
                        me.pos,
                        me.vel,
                        san.velocity,
                        &others,
                        &self.world,
                        &mut count,
                    );
                    self.tracks[i].interventions.add(&count);
                    self.tracks[i].policy_shield.add(&count);
                    if count.total() > 0 {
                        self.tracks[i].shielded += 1;
                        let t = self.t();
                        self.viz.event(
                            t,
                            &self.vehicles[i].cfg.name.clone(),
                            Level::Debug,
                            &format!("shield: {}", count.names()),
                        );
                    }
                    if self.send_setpoint(i, None, Some(v)) {
                        self.commanding[i] = true;
                        self.tracks[i].policy_setpoints += 1;
                        sent_vel[i] = Some(v);
                    }
                }
                Intent::Goto(target) => {
                    if let Some(v) = self.clearing_velocity(i, target, start) {
                        self.commanding[i] = self.send_setpoint(i, None, Some(v));
                        sent_vel[i] = Some(v);
                    }
                }
                Intent::Hold(p) => {
                    if let Some(local) = self.vehicles[i].to_local(p) {
                        self.commanding[i] = self.send_setpoint(i, Some(local), None);
                    }
                }
                Intent::None => {
                    if self.vehicles[i].phase == Phase::Flying {
                        self.tracks[i].interventions.telemetry_stale += 1;
                    }
                }
            }
        }
        self.flush_outboxes();
        let end = Instant::now();
        let total = end.saturating_duration_since(start).as_secs_f64();
        if actions.is_some() {
            self.lat_incl.push(total);
            self.lat_excl.push((total - infer_s).max(0.0));
        }
        self.draw(&sent_vel, &policy_vel);
        self.log_obs(&intents, actions.is_some());
    }
}
