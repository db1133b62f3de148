//! The control loop: telemetry in, state machines, observations, the policy, the safety
//! layer, setpoints out, every tick; and the orderly stop.
//!
//! The loop and its tick are here; what one tick does to telemetry is in [`observe`],
//! what goes out in [`setpoints`], and what is shown and summarised in [`report`].

mod member;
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
use swarmpilot_sitl::task::{Encoder, History, TaskConfig};
use tokio::sync::{mpsc, watch};
use tokio::time::{Duration, Instant};

use super::config::Config;
use super::link::{self, Inbound, LinkSpec, OpenError, Tlog};
use super::safety::{Interventions, Shield};
use super::summary::RunSummary;
use super::vehicle::{Ctx, Intent, Phase, Vehicle};
use super::viz::{Level, Viz};
use super::worker::Worker;
use crate::policy::PolicyError;
use member::Member;

/// Why the daemon could not run.
#[derive(Debug, thiserror::Error)]
// Each variant's #[error] message says what its fields are.
#[allow(missing_docs)]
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
    Rate { rate: f32, trained: f32 },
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

/// Runs the swarm until every vehicle is done, or a stop.
pub async fn run(
    cfg: Config,
    control: Arc<Control>,
    bound: Arc<Bound>,
) -> Result<RunSummary, DaemonError> {
    let (mut s, io) = open(cfg).await?;
    let Io {
        inbound: mut in_rx,
        health: health_tx,
        tlog,
    } = io;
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
                    *a = s.members.iter().map(|m| *m.link.local.borrow()).collect();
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
                    *p = s.vehicles().map(|v| v.phase.name().to_string()).collect();
                }
                if let Ok(mut c) = bound.commanding.lock() {
                    *c = s.members.iter().map(|m| m.commanding).collect();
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

/// What the loop reads and feeds besides the swarm: frames from the links, the health
/// beat their heartbeats follow, the tlog.
struct Io {
    inbound: mpsc::Receiver<Inbound>,
    health: watch::Sender<Instant>,
    tlog: Option<Tlog>,
}

/// Every vehicle's link, opened at start (a port in use fails the run, naming the
/// vehicle), and the channel their frames arrive on.
async fn open_links(
    cfg: &Config,
    t0: Instant,
    health: &watch::Receiver<Instant>,
    tlog: &Option<Tlog>,
) -> Result<(Vec<Member>, mpsc::Receiver<Inbound>), DaemonError> {
    let (in_tx, in_rx) = mpsc::channel::<Inbound>(8192);
    let mut members = Vec::with_capacity(cfg.vehicles.len());
    for (i, v) in cfg.vehicles.iter().enumerate() {
        let spec = LinkSpec {
            endpoint: v.endpoint.clone(),
            vehicle_sysid: v.sysid,
            sysid: cfg.daemon.sysid,
            key: v.signing_key,
        };
        let link = link::spawn(i, spec, in_tx.clone(), health.clone(), tlog.clone())
            .await
            .map_err(|source| DaemonError::Endpoint {
                vehicle: v.name.clone(),
                source,
            })?;
        members.push(Member::new(Vehicle::new(v.clone(), t0), link));
    }
    Ok((members, in_rx))
}

/// Checks the rate, loads the policy, opens the outputs and every vehicle's link.
async fn open(cfg: Config) -> Result<(Swarm, Io), DaemonError> {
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
    let t0 = Instant::now();
    let (health_tx, health_rx) = watch::channel(t0);
    let (members, in_rx) = open_links(&cfg, t0, &health_rx, &tlog).await?;
    tracing::info!(vehicles = n, model = %worker.model, "daemon up");
    let s = Swarm {
        period: Duration::from_secs_f32(1.0 / cfg.daemon.rate_hz),
        members,
        shield: Shield::new(cfg.safety.clone(), &cfg.map.arena),
        encoder: Encoder::new(&task),
        history: History::new(task.history, n, task.step_obs_len()),
        obs: vec![0.0; n * task.step_obs_len()],
        ranges: vec![0.0; n * task.sensor.rays()],
        bufs: Some((Vec::new(), Vec::new())),
        lat_excl: Vec::new(),
        lat_incl: Vec::new(),
        infer: Vec::new(),
        started: false,
        stop_at: None,
        mission_end: None,
        last_clearing: None,
        ticks: 0,
        commanded,
        obs_log,
        task,
        world,
        worker,
        viz,
        cfg,
        t0,
    };
    Ok((
        s,
        Io {
            inbound: in_rx,
            health: health_tx,
            tlog,
        },
    ))
}

struct Swarm {
    cfg: Config,
    task: TaskConfig,
    world: World,
    worker: Worker,
    viz: Viz,
    /// Every vehicle, commanded or observed, in the configuration's order.
    members: Vec<Member>,
    commanded: Vec<usize>,
    obs_log: Option<obslog::ObsLog>,
    shield: Shield,
    encoder: Encoder,
    history: History,
    obs: Vec<f32>,
    ranges: Vec<f32>,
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
}

impl Swarm {
    fn vehicles(&self) -> impl Iterator<Item = &Vehicle> {
        self.members.iter().map(|m| &m.vehicle)
    }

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
        if sysid != self.members[i].vehicle.cfg.sysid || f.header.component_id != 1 {
            return;
        }
        if is_autopilot_beat && let Some(peer) = f.peer {
            match self.members[i].peer {
                None => self.members[i].peer = Some(peer),
                Some(p) if p != peer => {
                    let why = format!("sysid {sysid} claimed by two sources: {p} and {peer}");
                    self.members[i].vehicle.quarantine(f.at, why.clone());
                    self.viz.event(
                        self.t(),
                        &self.members[i].vehicle.cfg.name.clone(),
                        Level::Error,
                        &why,
                    );
                    return;
                }
                Some(_) => {}
            }
        }
        let was = matches!(self.members[i].vehicle.phase, Phase::Quarantined(_));
        self.members[i]
            .vehicle
            .on_message(&f.msg, f.at, &self.cfg.frame);
        if !was && let Phase::Quarantined(why) = &self.members[i].vehicle.phase {
            let why = why.clone();
            self.viz.event(
                self.t(),
                &self.members[i].vehicle.cfg.name.clone(),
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
            let v = &mut self.members[i].vehicle;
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
        if !self.started {
            self.start_when_ready(start);
        }
        self.check_mission_timeout(start);
        let ctx = self.ctx(start);
        if ctx.shutdown {
            self.guide_landings(start);
        }
        let intents: Vec<Intent> = self
            .members
            .iter_mut()
            .map(|m| m.vehicle.tick(&ctx))
            .collect();
        if self.vehicles().any(|v| v.phase == Phase::Clearing) {
            self.last_clearing = Some(start);
        }
        self.report_transitions();
        self.observe(start);
        let (actions, infer_s) = self.infer(&intents).await;
        let (sent_vel, policy_vel) = self.command(&intents, actions.as_deref(), start);
        self.flush_outboxes();
        let total = Instant::now()
            .saturating_duration_since(start)
            .as_secs_f64();
        if actions.is_some() {
            self.lat_incl.push(total);
            self.lat_excl.push((total - infer_s).max(0.0));
        }
        self.draw(&sent_vel, &policy_vel);
        self.log_obs(&intents, actions.is_some());
    }

    /// Starts once every commanded vehicle is ready, or at the start timeout without the
    /// ones that are not.
    fn start_when_ready(&mut self, now: Instant) {
        let ready = self.commanded.iter().all(|&i| {
            let p = &self.members[i].vehicle.phase;
            matches!(p, Phase::Ready) || p.is_final()
        });
        let timed_out =
            now.saturating_duration_since(self.t0).as_secs_f32() > self.cfg.daemon.start_timeout_s;
        if !(ready || timed_out) {
            return;
        }
        self.started = true;
        for &i in &self.commanded {
            let v = &mut self.members[i].vehicle;
            if !matches!(v.phase, Phase::Ready) && !v.phase.is_final() {
                let why = format!(
                    "not ready within {} s ({})",
                    self.cfg.daemon.start_timeout_s,
                    v.phase.name()
                );
                v.quarantine(now, why);
            }
        }
        self.refuse_starts_outside(now);
        self.viz.event(self.t(), "swarm", Level::Info, "start");
    }

    /// Ends the mission (everything lands) once the first flight is older than its limit.
    fn check_mission_timeout(&mut self, now: Instant) {
        if self.mission_end.is_none()
            && let Some(first) = self.vehicles().filter_map(|v| v.flight_start).min()
            && now.saturating_duration_since(first).as_secs_f32()
                > self.cfg.daemon.mission_timeout_s
        {
            tracing::warn!("mission timeout: everything lands");
            self.mission_end = Some(now);
        }
    }

    /// One policy batch for the commanded drones that fly under it, within the deadline:
    /// their actions (`[commanded][3]`) and the inference time, or none.
    async fn infer(&mut self, intents: &[Intent]) -> (Option<Vec<f32>>, f64) {
        if !self.commanded.iter().any(|&i| intents[i] == Intent::Policy) {
            return (None, 0.0);
        }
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
        let Some(rx) = self.worker.submit(obs, mask) else {
            tracing::warn!("policy still busy with an earlier batch: no setpoints this tick");
            return (None, 0.0);
        };
        match tokio::time::timeout(deadline, rx).await {
            Ok(Ok(reply)) => {
                let infer_s = reply.took.as_secs_f64();
                self.infer.push(infer_s);
                self.bufs = Some((reply.obs, reply.mask));
                match reply.actions {
                    Ok(a) => (Some(a), infer_s),
                    Err(e) => {
                        tracing::error!("policy failed: {e}");
                        (None, infer_s)
                    }
                }
            }
            // Late: its answer is dropped when it comes; nothing stale is flown.
            _ => {
                tracing::warn!(
                    "policy missed its {:.0} ms deadline: no setpoints this tick",
                    deadline.as_secs_f32() * 1e3
                );
                (None, 0.0)
            }
        }
    }

    /// Each commanded vehicle's setpoint for its intent: the velocities sent and the
    /// policy's own before the shield, per vehicle.
    fn command(
        &mut self,
        intents: &[Intent],
        actions: Option<&[f32]>,
        now: Instant,
    ) -> (Vec<Option<Vec3>>, Vec<Option<Vec3>>) {
        let n = self.members.len();
        let (mut sent, mut policy) = (vec![None; n], vec![None; n]);
        for m in &mut self.members {
            m.commanding = false;
        }
        for r in 0..self.commanded.len() {
            let i = self.commanded[r];
            match intents[i] {
                Intent::Policy => {
                    let a = actions.map(|a| [a[r * 3], a[r * 3 + 1], a[r * 3 + 2]]);
                    (policy[i], sent[i]) = self.fly_policy(i, a, now);
                }
                Intent::Goto(target) => {
                    if let Some(v) = self.clearing_velocity(i, target, now) {
                        self.members[i].commanding = self.send_setpoint(i, None, Some(v));
                        sent[i] = Some(v);
                    }
                }
                Intent::Hold(p) => {
                    if let Some(local) = self.members[i].vehicle.to_local(p) {
                        self.members[i].commanding = self.send_setpoint(i, Some(local), None);
                    }
                }
                Intent::None => {
                    if self.members[i].vehicle.phase == Phase::Flying {
                        self.members[i].track.interventions.telemetry_stale += 1;
                    }
                }
            }
        }
        (sent, policy)
    }

    /// Vehicle `i` under the policy's `action`: mapped, shielded and sent. Returns the
    /// policy's velocity and the one sent.
    fn fly_policy(
        &mut self,
        i: usize,
        action: Option<[f32; 3]>,
        now: Instant,
    ) -> (Option<Vec3>, Option<Vec3>) {
        let Some(a) = action else {
            self.members[i].track.interventions.policy_stale += 1;
            return (None, None);
        };
        let san = self.task.action_map().map(a);
        let track = &mut self.members[i].track;
        if san.repaired {
            track.interventions.non_finite += 1;
        }
        track.ledger.last_action = san.action;
        let wanted = Some(san.velocity);
        let tmo = self.cfg.safety.telemetry_timeout_s;
        let Some(me) = self.members[i].vehicle.tel.fresh(now, tmo) else {
            self.members[i].track.interventions.telemetry_stale += 1;
            return (wanted, None);
        };
        let others = self.neighbours(i, now);
        let mut count = Interventions::default();
        let v = self.shield.filter(
            me.pos,
            me.vel,
            san.velocity,
            &others,
            &self.world,
            &mut count,
        );
        let track = &mut self.members[i].track;
        track.interventions.add(&count);
        track.policy_shield.add(&count);
        if count.total() > 0 {
            track.shielded += 1;
            let t = self.t();
            self.viz.event(
                t,
                &self.members[i].vehicle.cfg.name.clone(),
                Level::Debug,
                &format!("shield: {}", count.names()),
            );
        }
        if !self.send_setpoint(i, None, Some(v)) {
            return (wanted, None);
        }
        self.members[i].commanding = true;
        self.members[i].track.policy_setpoints += 1;
        (wanted, Some(v))
    }
}
