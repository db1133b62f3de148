//! `swarmpilot sim`: the flags, validated into [`SimSettings`], and the report printed.

use std::path::PathBuf;
use std::sync::Arc;

use anyhow::{Context, bail};
use clap::Args;
use swarmpilot_sitl::env::SceneSource;
use swarmpilot_sitl::geometry::Arena;
use swarmpilot_sitl::scene::file;
use swarmpilot_sitl::task::{CollisionMode, TaskConfig};

use super::args::SceneArgs;
use crate::sim::{self, PolicyKind, SimSettings};

/// `swarmpilot sim` flags.
#[derive(Debug, Args)]
pub struct SimArgs {
    /// The scene.
    #[command(flatten)]
    pub scene: SceneArgs,
    /// Episodes to run.
    #[arg(long, default_value_t = 8, value_parser = super::args::parse_episodes)]
    pub episodes: usize,
    /// Environments stepped in parallel.
    #[arg(long, default_value_t = 4)]
    pub envs: usize,
    /// The controller.
    #[arg(long, value_enum, default_value_t = PolicyKind::PotentialField)]
    pub policy: PolicyKind,
    /// Drones are lost on contact instead of bouncing off.
    #[arg(long)]
    pub crash: bool,
    /// Write every drone episode and the summary as JSON here.
    #[arg(long)]
    pub json: Option<PathBuf>,
}

/// Validates the `sim` flags (loading the scene file if one is named).
fn settings(a: &SimArgs) -> anyhow::Result<SimSettings> {
    let task = TaskConfig {
        collision: if a.crash {
            CollisionMode::Crash
        } else {
            CollisionMode::Bounce
        },
        ..TaskConfig::default()
    };
    let (source, label, drones) = match &a.scene.scene_file {
        Some(path) => {
            let scene = file::load(path)?;
            let label = path.display().to_string();
            // One placement now (or the file's own drones, checked against `--drones`), so
            // a map with no room says so before anything flies.
            let n = a.scene.file_drones(scene.clone(), path)?.drones();
            if scene.drones() > 0 {
                (SceneSource::Fixed(Arc::new(scene)), label, n)
            } else {
                // A map: `--drones` placed on it each episode, as the trainer and eval do.
                (SceneSource::Placed(Arc::new(scene)), label, n)
            }
        }
        None => (
            SceneSource::Generated {
                kind: a.scene.scene,
                density: a.scene.density,
                arena: Arena::square(a.scene.arena),
                episodes_per_scene: 1,
            },
            format!(
                "{} ({}) {:.0}%",
                a.scene.scene,
                a.scene.scene.paper_label(),
                a.scene.density * 100.0
            ),
            a.scene.drones(),
        ),
    };
    Ok(SimSettings {
        source,
        scene_label: label,
        drones,
        episodes: a.episodes,
        envs: a.envs.min(a.episodes),
        policy: a.policy,
        task,
        seed: a.scene.seed,
    })
}

/// Runs `swarmpilot sim`.
pub fn run(args: &SimArgs) -> anyhow::Result<()> {
    if args.episodes == 0 || args.envs == 0 {
        bail!("--episodes and --envs must be at least 1");
    }
    let settings = settings(args)?;
    // Checked before the episodes, which an unwritable path found after them would lose.
    if let Some(path) = &args.json {
        crate::outfile::check(path)?;
    }
    let report = sim::run(&settings).context("simulation failed")?;
    print!("{}", report.render());
    if let Some(path) = &args.json {
        crate::outfile::write(path, report.to_json())?;
    }
    Ok(())
}
