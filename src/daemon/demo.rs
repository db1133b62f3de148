//! `swarmpilot demo`: the built-in MAVLink SITL in-process on loopback, and the daemon
//! flying it over real UDP (or TCP for the ArduPilot flavour) with a shipped policy.

use std::net::SocketAddr;
use std::path::{Path, PathBuf};
use std::sync::Arc;

use anyhow::Context;
use swarmpilot_sitl::autopilot::{
    AutopilotConfig, Endpoint as SitlEndpoint, Flavour, Sitl, SitlConfig, SitlHandle,
};
use swarmpilot_sitl::dynamics::ParamRanges;
use swarmpilot_sitl::geometry::Arena;
use swarmpilot_sitl::scene::{Scene, SceneKind, SceneSpec, file, generate};

use super::config::{
    Config, DaemonSection, FailsafeSection, FileConfig, GoalSpec, RerunMode, RerunSection,
    SafetyConfig, SigningSection, VehicleSection,
};
use super::summary::RunSummary;
use super::swarm::{Bound, Control};
use crate::policy::ModelCard;

/// What the demo flies.
#[derive(Clone, Debug)]
pub struct DemoSpec {
    /// Scene family.
    pub scene: SceneKind,
    /// Obstacle density (share).
    pub density: f32,
    /// Drones in the swarm, one SITL autopilot each.
    pub drones: usize,
    /// Arena side (m).
    pub arena: f32,
    /// Seed of the scene and the airframes.
    pub seed: u64,
    /// Autopilot flavour.
    pub flavour: Flavour,
    /// Model folder.
    pub model: PathBuf,
    /// `daemon.cruise_headroom` (m; `f32::INFINITY`: the whole band).
    pub cruise_headroom: f32,
    /// Where the run's files go (`demo.rrd`, `demo.tlog`, `demo-scene.toml`, `demo-summary.json`).
    pub out_dir: PathBuf,
    /// Rerun sink (default: save `out_dir/demo.rrd`).
    pub rerun: Option<RerunSection>,
    /// MAVLink 2 signing key of every link, the SITL's and the daemon's alike.
    pub signing_key: Option<[u8; 32]>,
}

/// A running SITL and the daemon configuration that flies it.
pub struct Rig {
    /// The SITL thread.
    pub sitl: SitlHandle,
    /// The scene it simulates.
    pub scene: Scene,
    /// The daemon's configuration file (before resolution).
    pub file: FileConfig,
    /// Where the scene file was written.
    pub scene_path: PathBuf,
}

/// Generates the scene, starts the SITL on loopback with OS-chosen ports and writes the
/// daemon configuration for it.
pub fn rig(spec: &DemoSpec, autopilot: AutopilotConfig) -> anyhow::Result<Rig> {
    let scene = generate(&SceneSpec {
        arena: Arena::square(spec.arena),
        ..SceneSpec::new(spec.scene, spec.density, spec.drones, spec.seed)
    })?;
    rig_for(scene, spec, autopilot)
}

/// The rig's name for drone `i` (sysid i + 1).
fn vehicle_name(i: usize) -> String {
    format!("uav{}", i + 1)
}

/// Refuses a scene whose goals `card`'s braking band cannot reach (the daemon's start
/// check, [`crate::policy::goals_within_band`]), each named as the rig names its drone.
pub fn goals_reachable(card: &ModelCard, model: &Path, scene: &Scene) -> Result<(), String> {
    let names: Vec<String> = (0..scene.goals.len()).map(vehicle_name).collect();
    let goals = names
        .iter()
        .map(String::as_str)
        .zip(scene.goals.iter().copied());
    crate::policy::goals_within_band(card, model, goals)
}

/// As [`rig`], for a given scene (its drones; `spec`'s scene fields are not used).
pub fn rig_for(scene: Scene, spec: &DemoSpec, autopilot: AutopilotConfig) -> anyhow::Result<Rig> {
    let drones = scene.drones();
    // Loaded once here, before anything is written or bound, so a bad model (or goals it
    // cannot reach) is refused without a SITL started or a scene left in --out; the daemon
    // loads its own.
    let policy = crate::policy::Policy::load(&spec.model, drones)?;
    goals_reachable(&policy.card, &spec.model, &scene).map_err(anyhow::Error::msg)?;
    std::fs::create_dir_all(&spec.out_dir)
        .with_context(|| format!("cannot create {}", spec.out_dir.display()))?;
    // Written after the flight: a path in the way found then would lose its result.
    let summary = spec.out_dir.join("demo-summary.json");
    crate::outfile::check(&summary)?;
    let scene_path = spec.out_dir.join("demo-scene.toml");
    file::save(&scene, &scene_path)?;
    let host: std::net::IpAddr = [127, 0, 0, 1].into();
    // Telemetry goes to the discard port until the daemon speaks; then to the daemon.
    let endpoints = (0..drones)
        .map(|_| match spec.flavour {
            Flavour::Px4 => SitlEndpoint::Udp {
                bind: SocketAddr::new(host, 0),
                remote: SocketAddr::new(host, 9),
            },
            Flavour::ArduPilot => SitlEndpoint::TcpServer {
                bind: SocketAddr::new(host, 0),
            },
        })
        .collect();
    let sitl = bind_sitl(&scene, spec, autopilot, endpoints)?;
    let bound = sitl.endpoints();
    let vehicles = bound
        .iter()
        .enumerate()
        .map(|(i, ep)| VehicleSection {
            name: Some(vehicle_name(i)),
            endpoint: match ep {
                SitlEndpoint::Udp { bind, .. } => format!("udpout:{bind}"),
                SitlEndpoint::TcpServer { bind } => format!("tcpout:{bind}"),
            },
            sysid: (i + 1) as u8,
            goal: GoalSpec::Ned {
                ned: scene.goals[i].to_array(),
            },
            takeoff_alt: Some(-scene.starts[i].z),
            signing: None,
        })
        .collect();
    let file = FileConfig {
        daemon: DaemonSection {
            policy: spec.model.clone(),
            map: Some(scene_path.clone()),
            tlog: Some(spec.out_dir.join("demo.tlog")),
            summary: Some(summary),
            mission_timeout_s: 120.0,
            cruise_headroom: spec.cruise_headroom,
            ..DaemonSection::default()
        },
        safety: SafetyConfig::default(),
        rerun: spec.rerun.clone().unwrap_or(RerunSection {
            mode: RerunMode::Save,
            url: None,
            path: Some(spec.out_dir.join("demo.rrd")),
        }),
        failsafe: FailsafeSection::default(),
        signing: spec.signing_key.map(|k| SigningSection {
            key: Some(k.iter().map(|b| format!("{b:02x}")).collect()),
            ..SigningSection::default()
        }),
        vehicles,
    };
    Ok(Rig {
        sitl: sitl.spawn(),
        scene,
        file,
        scene_path,
    })
}

/// The SITL of `scene` at real time on the given endpoints, drone i with sysid i + 1.
pub fn bind_sitl(
    scene: &Scene,
    spec: &DemoSpec,
    autopilot: AutopilotConfig,
    endpoints: Vec<SitlEndpoint>,
) -> anyhow::Result<Sitl> {
    Ok(Sitl::bind(SitlConfig {
        flavour: spec.flavour,
        scene: scene.clone(),
        endpoints,
        speed: 1.0,
        sysid_base: 1,
        signing_key: spec.signing_key,
        tlog: None,
        autopilot,
        dynamics: ParamRanges::default(),
        seed: spec.seed,
    })?)
}

/// Runs the demo to the end and returns the summary (also written as JSON).
pub fn run(spec: &DemoSpec) -> anyhow::Result<RunSummary> {
    fly(rig(spec, AutopilotConfig::default())?, spec)
}

/// As [`run`], on `scene` (a user's scene file) instead of a generated one.
pub fn run_on(scene: Scene, spec: &DemoSpec) -> anyhow::Result<RunSummary> {
    fly(rig_for(scene, spec, AutopilotConfig::default())?, spec)
}

fn fly(rig: Rig, spec: &DemoSpec) -> anyhow::Result<RunSummary> {
    let cfg = Config::resolve(rig.file.clone(), Path::new("<demo>"))?;
    println!(
        "swarmpilot demo: {} drones ({:?} flavour) in `{}`, policy {}",
        rig.scene.drones(),
        spec.flavour,
        rig.scene.name,
        spec.model.display()
    );
    let summary = super::run_blocking(
        cfg.clone(),
        Arc::new(Control::default()),
        Arc::new(Bound::default()),
    )?;
    let report = rig.sitl.stop();
    let crashed = report.iter().filter(|r| r.crashed()).count();
    // Printed first: should the file fail to write after all, the result is not lost.
    println!("{}", summary.render());
    println!("SITL: {crashed} of {} drones crashed", report.len());
    for r in report.iter().filter(|r| r.crashed()) {
        let c = &r.counters;
        println!(
            "  sysid {} crashed: {} obstacle and {} drone contacts, came down at N {:.1} E {:.1}, altitude {:.1} m",
            r.sysid,
            c.obstacle_collisions,
            c.drone_collisions,
            r.position[0],
            r.position[1],
            -r.position[2]
        );
    }
    if let Some(p) = cfg
        .rerun
        .path
        .as_ref()
        .filter(|_| cfg.rerun.mode == RerunMode::Save)
    {
        println!(
            "Rerun recording: {} (view with `rerun {}`; pip install rerun-sdk==0.36.*)",
            p.display(),
            p.display()
        );
    }
    if let Some(p) = &cfg.daemon.summary {
        crate::outfile::write(p, serde_json::to_string_pretty(&summary)?)?;
    }
    Ok(summary)
}
