//! `swarmpilot scene` and `swarmpilot task`: scene files and the task contract's layout.

use std::path::{Path, PathBuf};

use anyhow::Context;
use clap::Subcommand;
use swarmpilot_sitl::geometry::Arena;
use swarmpilot_sitl::rules::DRONE_RADIUS;
use swarmpilot_sitl::scene::{FreeSpace, SceneSpec, file, generate};
use swarmpilot_sitl::task::{TASK_VERSION, TaskConfig};

use super::args::SceneArgs;

/// Generates the scene of `a` and writes it to `out`.
pub fn generate_to_file(a: &SceneArgs, out: &Path) -> anyhow::Result<()> {
    if let Some(p) = &a.scene_file {
        anyhow::bail!(
            "--scene-file {}: `scene generate` writes a scene it generates (--scene, --density, \
             --drones, --seed); `scene check` reads a file",
            p.display()
        );
    }
    let spec = SceneSpec {
        arena: Arena::square(a.arena),
        ..SceneSpec::new(a.scene, a.density, a.drones(), a.seed)
    };
    let scene = generate(&spec)?;
    file::save(&scene, out)?;
    println!(
        "wrote {} ({} obstacles, {} drones) to {}",
        scene.name,
        scene.obstacles.len(),
        scene.drones(),
        out.display()
    );
    Ok(())
}

/// Loads `path`, reports what it holds and whether every drone can reach its goal.
pub fn check_file(path: &Path) -> anyhow::Result<()> {
    let scene = file::load(path)?;
    let world = scene.world();
    let free = FreeSpace::for_drone(&world, DRONE_RADIUS);
    println!(
        "{}: scene `{}`, arena {} x {} m, band {}-{} m, {} obstacles, {} drones",
        path.display(),
        scene.name,
        scene.arena.size_x,
        scene.arena.size_y,
        scene.arena.floor,
        scene.arena.ceiling,
        scene.obstacles.len(),
        scene.drones()
    );
    let blocked: Vec<usize> = scene
        .starts
        .iter()
        .zip(&scene.goals)
        .enumerate()
        .filter(|(_, (s, g))| !free.connected((s.x, s.y), (g.x, g.y)))
        .map(|(i, _)| i)
        .collect();
    anyhow::ensure!(
        blocked.is_empty(),
        "{}: no collision-free path for drones {blocked:?}",
        path.display()
    );
    println!("every drone has a collision-free path to its goal");
    Ok(())
}

/// The task contract as a table (or JSON).
pub fn task_layout(json: bool) -> String {
    let task = TaskConfig::default();
    let layout = task.layout();
    if json {
        let v = serde_json::json!({
            "task_version": TASK_VERSION,
            "tokens": task.tokens(),
            "token_width": layout.width(),
            "history": task.history,
            "fields": layout.fields(),
            "reward_terms": swarmpilot_sitl::task::RewardTerms::NAMES,
            "config": task,
        });
        return serde_json::to_string_pretty(&v)
            .context("serialise")
            .map(|s| s + "\n")
            .unwrap_or_default();
    }
    let mut o = format!(
        "task contract v{TASK_VERSION}: observation [L = {}][1 + n = {}][D = {}], action [3] in [-1, 1]\n",
        task.history,
        task.tokens(),
        layout.width()
    );
    for f in layout.fields() {
        o += &format!(
            "  {:>2}..{:<2} {:<12} {:<7} {}\n",
            f.offset,
            f.offset + f.len,
            f.name,
            f.unit,
            f.doc
        );
    }
    o
}

/// `swarmpilot scene` subcommands.
#[derive(Debug, Subcommand)]
pub enum SceneCommand {
    /// Generate a scene and write it as a scene file.
    // It generates: the shared scene flags' --scene-file (refused if given) is not its.
    #[command(mut_arg("scene_file", |a| a.hide(true)))]
    Generate {
        /// The scene.
        #[command(flatten)]
        scene: SceneArgs,
        /// Output file (TOML).
        #[arg(short, long)]
        output: PathBuf,
    },
    /// Load a scene file, validate it and check every start-goal pair is connected.
    Check {
        /// The scene file (TOML).
        file: PathBuf,
    },
}

/// Runs `swarmpilot scene ...`.
pub fn run(c: SceneCommand) -> anyhow::Result<()> {
    match c {
        SceneCommand::Generate { scene, output } => generate_to_file(&scene, &output),
        SceneCommand::Check { file } => check_file(&file),
    }
}
