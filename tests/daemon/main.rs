//! The daemon end to end against the built-in MAVLink SITL over real loopback sockets
//! (OS-chosen ports): flights with the shipped policy, link loss, a killed daemon, a hung
//! policy, a stop, a landing from a tight spot, and hostile input.

#![allow(clippy::unwrap_used, clippy::expect_used)]

use std::net::UdpSocket;
use std::path::{Path, PathBuf};
use std::sync::Arc;
use std::sync::atomic::Ordering;
use std::time::{Duration, Instant};

use mavlink::MavHeader;
use mavlink::dialects::common::*;
use swarmpilot::daemon::config::{
    CompanionLoss, DaemonSection, GoalSpec, OnArrival, RerunMode, RerunSection,
};
use swarmpilot::daemon::demo::{DemoSpec, Rig, rig, rig_for};
use swarmpilot::daemon::{Bound, Config, Control, FileConfig, RunSummary, run_blocking};
use swarmpilot_sitl::Vec3;
use swarmpilot_sitl::autopilot::wire;
use swarmpilot_sitl::autopilot::{AutopilotConfig, Flavour, SitlHandle};
use swarmpilot_sitl::geometry::{Arena, Obstacle, World};
use swarmpilot_sitl::scene::{GeoOrigin, Scene, SceneKind};

/// Logs to the test output when RUST_LOG is set (`RUST_LOG=info cargo test ...`).
fn logs() {
    if std::env::var_os("RUST_LOG").is_some() {
        let _ = tracing_subscriber::fmt()
            .with_env_filter(tracing_subscriber::EnvFilter::from_default_env())
            .with_test_writer()
            .try_init();
    }
}

fn model() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("models/mappo")
}

fn out_dir(name: &str) -> PathBuf {
    let d = std::env::temp_dir().join(format!("swarmpilot-test-{name}-{}", std::process::id()));
    std::fs::create_dir_all(&d).unwrap();
    d
}

fn spec(
    name: &str,
    flavour: Flavour,
    scene: SceneKind,
    density: f32,
    drones: usize,
    seed: u64,
) -> DemoSpec {
    // A 50 m arena keeps flights short.
    DemoSpec {
        arena: 50.0,
        scene,
        density,
        drones,
        seed,
        flavour,
        model: model(),
        cruise_headroom: DaemonSection::default().cruise_headroom,
        out_dir: out_dir(name),
        rerun: Some(RerunSection {
            mode: RerunMode::Off,
            url: None,
            path: None,
        }),
        signing_key: None,
    }
}

struct Flight {
    rig: Rig,
    control: Arc<Control>,
    bound: Arc<Bound>,
    daemon: std::thread::JoinHandle<anyhow::Result<RunSummary>>,
}

fn fly(s: &DemoSpec, autopilot: AutopilotConfig, tweak: impl FnOnce(&mut FileConfig)) -> Flight {
    fly_rig(rig(s, autopilot).unwrap(), tweak)
}

fn fly_rig(mut rig: Rig, tweak: impl FnOnce(&mut FileConfig)) -> Flight {
    logs();
    tweak(&mut rig.file);
    let cfg = Config::resolve(rig.file.clone(), Path::new("<test>")).unwrap();
    let control = Arc::new(Control::default());
    let bound = Arc::new(Bound::default());
    let (c, b) = (control.clone(), bound.clone());
    let daemon = std::thread::spawn(move || run_blocking(cfg, c, b));
    Flight {
        rig,
        control,
        bound,
        daemon,
    }
}

/// Polls `f` every 50 ms until it holds or `secs` pass.
fn wait_for(secs: f64, mut f: impl FnMut() -> bool) -> bool {
    let end = Instant::now() + Duration::from_secs_f64(secs);
    while Instant::now() < end {
        if f() {
            return true;
        }
        std::thread::sleep(Duration::from_millis(50));
    }
    false
}

/// Vehicle `i`'s state machine phase as the running daemon last reported it.
fn phase_of(bound: &Bound, i: usize) -> String {
    bound
        .phases
        .lock()
        .unwrap()
        .get(i)
        .cloned()
        .unwrap_or_default()
}

/// Starts `swarmpilot run` as a child process on the rig's configuration (no tlog).
fn spawn_daemon_process(s: &DemoSpec, rig: &Rig) -> std::process::Child {
    let mut file = rig.file.clone();
    file.daemon.tlog = None;
    let cfg_path = s.out_dir.join("swarm.toml");
    std::fs::write(&cfg_path, toml::to_string(&file).unwrap()).unwrap();
    std::process::Command::new(env!("CARGO_BIN_EXE_swarmpilot"))
        .args(["run", "--config"])
        .arg(&cfg_path)
        .stdout(std::process::Stdio::piped())
        .spawn()
        .unwrap()
}

fn altitude(sitl: &SitlHandle, i: usize) -> f32 {
    -sitl.report()[i].position[2]
}

fn check_clean_flight(summary: &RunSummary, sitl: &SitlHandle) {
    print!("{}", summary.render());
    let report = sitl.report();
    for (d, r) in summary.drones.iter().zip(&report) {
        assert!(d.reached_goal, "{} did not reach its goal: {d:?}", d.name);
        assert_eq!(d.final_phase, "landed", "{}: {d:?}", d.name);
        assert_eq!(d.contacts, 0, "{} touched something", d.name);
        // The shield's configured separation, centre to centre, as telemetry measured it.
        let keep = swarmpilot::daemon::config::SafetyConfig::default().min_separation;
        assert!(
            d.min_separation_m.unwrap() >= keep,
            "{}: separation {:?}, configured {keep} m",
            d.name,
            d.min_separation_m
        );
        assert!(
            d.policy_setpoints > 20,
            "{} was hardly flown by the policy",
            d.name
        );
        assert!(!r.crashed() && !r.armed, "SITL drone {}: {r:?}", r.sysid);
        assert_eq!(
            r.counters.obstacle_collisions + r.counters.drone_collisions,
            0,
            "SITL saw a collision: {r:?}"
        );
    }
}

mod failsafes;
mod flights;
mod hostile;
mod parity;
