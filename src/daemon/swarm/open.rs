//! Start-up: the rate checked against the policy's, the policy and output files opened,
//! and every vehicle's link bound before the first tick.

use swarmpilot_sitl::task::{Encoder, History, TaskConfig};
use tokio::sync::{mpsc, watch};
use tokio::time::{Duration, Instant};

use super::member::Member;
use super::{DaemonError, Io, Stage, Swarm, TickStats, Tokens, obslog};
use crate::daemon::config::Config;
use crate::daemon::link::{self, Inbound, LinkSpec, Tlog};
use crate::daemon::safety::Shield;
use crate::daemon::vehicle::Vehicle;
use crate::daemon::viz::Viz;
use crate::daemon::worker::Worker;
use crate::policy::{ModelCard, goals_within_band};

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
        members.push(Member::new(
            Vehicle::new(v.clone(), cfg.daemon.sysid, t0),
            link,
        ));
    }
    Ok((members, in_rx))
}

/// Checks the rate, loads the policy, opens the outputs and every vehicle's link.
pub(super) async fn open(cfg: Config) -> Result<(Swarm, Io), DaemonError> {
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
    let shield = Shield::new(cfg.safety.clone(), &cfg.map.arena);
    let tops: Vec<f32> = commanded
        .iter()
        .map(|&i| cfg.vehicles[i].cruise_ceiling)
        .collect();
    let card = ModelCard::read(&cfg.daemon.policy)?;
    let goals = cfg.vehicles.iter().filter(|v| v.commanded);
    goals_within_band(
        &card,
        &cfg.daemon.policy,
        goals.map(|v| (v.name.as_str(), v.goal)),
    )
    .map_err(DaemonError::OutsideBand)?;
    let worker = Worker::start(&cfg.daemon.policy, tops.len().max(1), shield.band(), &tops)?;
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
        shield,
        tokens: Tokens {
            encoder: Encoder::new(&task),
            history: History::new(task.history, n, task.step_obs_len()),
            obs: vec![0.0; n * task.step_obs_len()],
            ranges: vec![0.0; n * task.sensor.rays()],
            bufs: Some((Vec::new(), Vec::new())),
        },
        stage: Stage::default(),
        stats: TickStats::default(),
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
