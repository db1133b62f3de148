//! `swarmpilot run` and `swarmpilot demo`: flags over the config file, then the daemon.

use std::path::{Path, PathBuf};
use std::sync::Arc;

use anyhow::Context;
use clap::Args;
use swarmpilot_sitl::autopilot::Flavour;
use swarmpilot_sitl::scene::SceneKind;

use crate::daemon::config::{ControlMode, RerunMode, RerunSection};
use crate::daemon::demo::{self, DemoSpec};
use crate::daemon::{Bound, Config, Control, FileConfig};

/// `swarmpilot run` flags; each overrides its key in the file.
#[derive(Debug, Args)]
pub struct RunArgs {
    /// The swarm configuration (TOML; see examples/).
    #[arg(long, short)]
    pub config: PathBuf,
    /// `daemon.policy`: the model folder.
    #[arg(long)]
    pub policy: Option<PathBuf>,
    /// `daemon.map`: the scene file.
    #[arg(long)]
    pub map: Option<PathBuf>,
    /// `daemon.control`: centralised or decentralised.
    #[arg(long, value_parser = parse_control)]
    pub control: Option<ControlMode>,
    /// `daemon.own`: the sysid this process commands (decentralised).
    #[arg(long)]
    pub own: Option<u8>,
    /// `daemon.takeoff_alt` (m).
    #[arg(long)]
    pub takeoff_alt: Option<f32>,
    /// `daemon.tlog`: record all MAVLink traffic here.
    #[arg(long)]
    pub tlog: Option<PathBuf>,
    /// `daemon.summary`: write the run summary as JSON here.
    #[arg(long)]
    pub summary: Option<PathBuf>,
    /// `rerun.mode`: off, spawn (start a viewer), connect, save.
    #[arg(long, value_parser = parse_rerun)]
    pub rerun: Option<RerunMode>,
    /// `rerun.url` for connect.
    #[arg(long)]
    pub rerun_url: Option<String>,
    /// `rerun.path`: the .rrd file for save.
    #[arg(long)]
    pub rrd: Option<PathBuf>,
}

fn parse_control(s: &str) -> Result<ControlMode, String> {
    match s {
        "centralised" | "centralized" => Ok(ControlMode::Centralised),
        "decentralised" | "decentralized" => Ok(ControlMode::Decentralised),
        o => Err(format!("`{o}`: centralised or decentralised")),
    }
}

fn parse_rerun(s: &str) -> Result<RerunMode, String> {
    match s {
        "off" => Ok(RerunMode::Off),
        "spawn" => Ok(RerunMode::Spawn),
        "connect" => Ok(RerunMode::Connect),
        "save" => Ok(RerunMode::Save),
        o => Err(format!("`{o}`: off, spawn, connect or save")),
    }
}

/// The file with the flags applied, validated.
pub fn config(a: &RunArgs) -> anyhow::Result<Config> {
    let mut f = FileConfig::read(&a.config)?;
    let d = &mut f.daemon;
    if let Some(p) = &a.policy {
        d.policy = p.clone();
    }
    if let Some(m) = &a.map {
        d.map = Some(m.clone());
    }
    if let Some(c) = a.control {
        d.control = c;
    }
    if a.own.is_some() {
        d.own = a.own;
    }
    if let Some(t) = a.takeoff_alt {
        d.takeoff_alt = t;
    }
    if a.tlog.is_some() {
        d.tlog = a.tlog.clone();
    }
    if a.summary.is_some() {
        d.summary = a.summary.clone();
    }
    if let Some(m) = a.rerun {
        f.rerun.mode = m;
    }
    if a.rerun_url.is_some() {
        f.rerun.url = a.rerun_url.clone();
    }
    if a.rrd.is_some() {
        f.rerun.path = a.rrd.clone();
        if a.rerun.is_none() {
            f.rerun.mode = RerunMode::Save;
        }
    }
    Ok(Config::resolve(f, &a.config)?)
}

/// Runs the daemon and prints the summary.
pub fn run(a: &RunArgs) -> anyhow::Result<()> {
    let cfg = config(a)?;
    let summary_path = cfg.daemon.summary.clone();
    let s = crate::daemon::run_blocking(
        cfg,
        Arc::new(Control::default()),
        Arc::new(Bound::default()),
    )?;
    println!("{}", s.render());
    if let Some(p) = summary_path {
        write_json(&p, &s)?;
    }
    Ok(())
}

fn write_json(p: &Path, s: &crate::daemon::RunSummary) -> anyhow::Result<()> {
    std::fs::write(p, serde_json::to_string_pretty(s)?)
        .with_context(|| format!("cannot write {}", p.display()))
}

/// `swarmpilot demo` flags.
#[derive(Debug, Args)]
pub struct DemoArgs {
    /// Drones.
    #[arg(long, default_value_t = 8)]
    pub drones: usize,
    /// Scene family (default Scene-II, urban).
    #[arg(long, default_value = "urban", value_parser = |s: &str| s.parse::<SceneKind>())]
    pub scene: SceneKind,
    /// Obstacle density.
    #[arg(long, default_value = "25", value_parser = crate::cli::parse_density)]
    pub density: f32,
    /// Seed of the scene.
    #[arg(long, default_value_t = 1)]
    pub seed: u64,
    /// Arena side (m).
    #[arg(long, default_value_t = 100.0)]
    pub arena: f32,
    /// Autopilot flavour of the simulated drones: px4 (UDP) or ardupilot (TCP).
    #[arg(long, default_value = "px4", value_parser = |s: &str| s.parse::<Flavour>())]
    pub flavour: Flavour,
    /// Model folder.
    #[arg(long, default_value = "models/dtppo")]
    pub model: PathBuf,
    /// Output folder (demo.rrd, demo.tlog, demo-scene.toml, demo-summary.json).
    #[arg(long, default_value = "runs")]
    pub out: PathBuf,
    /// Stream to a viewer instead of saving: spawn or connect.
    #[arg(long, value_parser = parse_rerun)]
    pub rerun: Option<RerunMode>,
    /// Fly this scene file (the `sitl` format) instead of a generated scene: its own drones,
    /// or `--drones` placed on it (from `--seed`) when it has none.
    #[arg(long, conflicts_with_all = ["scene", "density", "arena"])]
    pub scene_file: Option<PathBuf>,
}

/// Runs the demo.
pub fn demo(a: &DemoArgs) -> anyhow::Result<()> {
    let rerun = a.rerun.map(|mode| RerunSection {
        mode,
        url: None,
        path: Some(a.out.join("demo.rrd")),
    });
    let spec = DemoSpec {
        scene: a.scene,
        density: a.density,
        drones: a.drones,
        arena: a.arena,
        seed: a.seed,
        flavour: a.flavour,
        model: a.model.clone(),
        out_dir: a.out.clone(),
        rerun,
        signing_key: None,
    };
    match &a.scene_file {
        Some(path) => {
            let scene = swarmpilot_sitl::scene::file::load(path)?;
            let scene = if scene.drones() == 0 {
                swarmpilot_sitl::scene::place_drones(&scene, a.drones, a.seed)
                    .with_context(|| format!("{}", path.display()))?
            } else {
                scene
            };
            demo::run_on(scene, &spec)?
        }
        None => demo::run(&spec)?,
    };
    Ok(())
}
