//! `swarmpilot demo`: the built-in SITL's swarm flown by the daemon, saved for Rerun.

use std::path::PathBuf;

use anyhow::{Context, bail};
use clap::Args;
use swarmpilot_sitl::autopilot::Flavour;
use swarmpilot_sitl::scene::SceneKind;

use super::args::parse_density;
use super::run::parse_rerun;
use crate::daemon::config::{DaemonSection, RerunMode, RerunSection};
use crate::daemon::demo::{self, DemoSpec};

/// `swarmpilot demo` flags.
#[derive(Debug, Args)]
pub struct DemoArgs {
    /// Drones in the swarm [default: 8, or a scene file's own].
    #[arg(long, value_parser = super::args::parse_drones)]
    pub drones: Option<usize>,
    /// Scene family (default Scene-II, urban).
    #[arg(long, default_value = "urban", value_parser = |s: &str| s.parse::<SceneKind>())]
    pub scene: SceneKind,
    /// Obstacle density.
    #[arg(long, default_value = "25", value_parser = parse_density)]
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
    /// `daemon.cruise_headroom` (m): how far above the higher of its start and its goal the
    /// policy may climb a drone; `inf` for the whole band.
    #[arg(long, default_value_t = DaemonSection::default().cruise_headroom)]
    pub cruise_headroom: f32,
    /// Output folder (demo.rrd, demo.tlog, demo-scene.toml, demo-summary.json).
    #[arg(long, default_value = "runs")]
    pub out: PathBuf,
    /// Where the run goes: `save` (the default, OUT/demo.rrd), `spawn` a viewer, `connect`
    /// to one (at `--rerun-url`), or `off` (nothing recorded).
    #[arg(long, value_parser = parse_rerun)]
    pub rerun: Option<RerunMode>,
    /// The viewer `--rerun connect` streams to (default: Rerun's local viewer).
    #[arg(long)]
    pub rerun_url: Option<String>,
    /// Fly this scene file (the `sitl` format) instead of a generated scene: its own drones,
    /// or `--drones` placed on it (from `--seed`) when it has none.
    #[arg(long, conflicts_with_all = ["scene", "density", "arena"])]
    pub scene_file: Option<PathBuf>,
}

/// Runs the demo.
pub fn run(a: &DemoArgs) -> anyhow::Result<()> {
    if a.rerun_url.is_some() && a.rerun != Some(RerunMode::Connect) {
        bail!("--rerun-url is where `--rerun connect` streams; give --rerun connect with it");
    }
    let drones = a.drones.unwrap_or(8);
    let rerun = a.rerun.map(|mode| RerunSection {
        mode,
        url: a.rerun_url.clone(),
        path: Some(a.out.join("demo.rrd")),
    });
    let spec = DemoSpec {
        scene: a.scene,
        density: a.density,
        drones,
        arena: a.arena,
        seed: a.seed,
        flavour: a.flavour,
        model: a.model.clone(),
        cruise_headroom: a.cruise_headroom,
        out_dir: a.out.clone(),
        rerun,
        signing_key: None,
    };
    match &a.scene_file {
        Some(path) => {
            let scene = swarmpilot_sitl::scene::file::load(path)?;
            let scene = match (scene.drones(), a.drones) {
                (0, _) => swarmpilot_sitl::scene::place_drones(&scene, drones, a.seed)
                    .with_context(|| format!("{}", path.display()))?,
                (own, Some(n)) if n != own => bail!(
                    "{}: the scene places {own} drones, but --drones is {n}",
                    path.display()
                ),
                _ => scene,
            };
            demo::run_on(scene, &spec)?
        }
        None => demo::run(&spec)?,
    };
    Ok(())
}
