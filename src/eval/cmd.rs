//! `swarmpilot eval` on the command line: the flags, their validation into [`EvalSettings`],
//! and the command (progress bar, output files, the markdown printed).

use std::path::PathBuf;

use anyhow::Context;
use clap::Args;
use indicatif::{ProgressBar, ProgressStyle};
use swarmpilot_sitl::geometry::Arena;
use swarmpilot_sitl::scene::SceneKind;
use swarmpilot_sitl::task::{CollisionMode, TaskConfig};

use super::runner::EvalSettings;
use super::{Cell, Controller, EvalError};
use crate::cli::{parse_density, parse_kind};

/// Scene families as `--scenes` gives them: `all` or a comma-separated list.
#[derive(Clone, Debug, PartialEq)]
pub struct SceneList(pub Vec<SceneKind>);

/// `swarmpilot eval` flags.
#[derive(Debug, Args)]
pub struct EvalArgs {
    /// The policy: a model folder (model.toml + model.onnx) or a built-in reference:
    /// potential-field, zero, random.
    #[arg(long)]
    pub model: String,
    /// Scenes: `all` (forest, urban, cluttered) or a comma-separated list of forest
    /// (scene-i), urban (scene-ii), cluttered (scene-iii), empty.
    #[arg(long, default_value = "all", value_parser = parse_scenes)]
    pub scenes: SceneList,
    /// Densities, comma-separated ("25,50", "25%", "0.5").
    #[arg(long, default_value = "25,50", value_delimiter = ',', value_parser = parse_density)]
    pub densities: Vec<f32>,
    /// Episodes per scene and density.
    #[arg(long, default_value_t = 200)]
    pub episodes: usize,
    /// Drones per episode (the policy's batch).
    #[arg(long, default_value_t = 8)]
    pub drones: usize,
    /// Seed: the same seed flies the same episodes for every policy.
    #[arg(long, default_value_t = 1)]
    pub seed: u64,
    /// Arena side length (m).
    #[arg(long, default_value_t = 100.0)]
    pub arena: f32,
    /// Drones are lost on contact instead of bouncing off.
    #[arg(long)]
    pub crash: bool,
    /// Worker threads, each with its own policy instance (default: every core). Results do
    /// not depend on it.
    #[arg(long)]
    pub threads: Option<usize>,
    /// Output folder for eval.json, summary.csv, episodes.csv and eval.md
    /// (default: runs/eval/<model>/).
    #[arg(long)]
    pub out: Option<PathBuf>,
    /// Also fly the first N episodes of every cell through the whole stack (the built-in
    /// MAVLink SITL on loopback and the daemon, in real time) and set their metrics beside
    /// the core's for the same episodes; written to OUT/via-mavlink/.
    #[arg(long, value_name = "N")]
    pub via_mavlink: Option<usize>,
    /// With --via-mavlink: the daemon's separation, obstacle and fence shields off, so the
    /// comparison measures the stack (SITL, links, daemon) without the safety layer's
    /// braking. Simulation only.
    #[arg(long, requires = "via_mavlink")]
    pub unshielded: bool,
}

fn parse_scenes(s: &str) -> Result<SceneList, String> {
    let mut kinds = Vec::new();
    for part in s.split(',').map(str::trim).filter(|p| !p.is_empty()) {
        let add: Vec<SceneKind> = if part.eq_ignore_ascii_case("all") {
            SceneKind::PAPER.to_vec()
        } else {
            vec![parse_kind(part)?]
        };
        for k in add {
            if !kinds.contains(&k) {
                kinds.push(k);
            }
        }
    }
    if kinds.is_empty() {
        return Err("no scenes given: use all, or forest,urban,cluttered".into());
    }
    Ok(SceneList(kinds))
}

impl EvalSettings {
    /// Validates the `eval` flags.
    pub fn from_args(a: &EvalArgs) -> Result<Self, EvalError> {
        if a.via_mavlink == Some(0) {
            return Err(EvalError::Settings(
                "--via-mavlink N needs N >= 1 episodes per cell".into(),
            ));
        }
        if a.episodes == 0 || a.drones == 0 {
            return Err(EvalError::Settings(
                "--episodes and --drones must be at least 1".into(),
            ));
        }
        let threads = match a.threads {
            Some(0) => return Err(EvalError::Settings("--threads must be at least 1".into())),
            Some(t) => t,
            None => std::thread::available_parallelism().map_or(1, usize::from),
        };
        let arena = Arena::square(a.arena);
        arena.validate().map_err(|(field, problem)| {
            EvalError::Settings(format!("--arena ({field}): {problem}"))
        })?;
        let mut densities: Vec<f32> = Vec::new();
        for &d in &a.densities {
            if !densities.contains(&d) {
                densities.push(d);
            }
        }
        let cells = a
            .scenes
            .0
            .iter()
            .flat_map(|&k| densities.iter().map(move |&d| Cell::generated(k, d, arena)))
            .collect();
        Ok(Self {
            controller: Controller::parse(&a.model)?,
            cells,
            episodes: a.episodes,
            drones: a.drones,
            seed: a.seed,
            threads,
            task: TaskConfig {
                collision: if a.crash {
                    CollisionMode::Crash
                } else {
                    CollisionMode::Bounce
                },
                ..TaskConfig::default()
            },
        })
    }
}

/// Runs `swarmpilot eval`: flies the episodes with a progress bar, writes the results and
/// prints the markdown table.
pub fn command(a: &EvalArgs) -> anyhow::Result<()> {
    let s = EvalSettings::from_args(a)?;
    let out = a
        .out
        .clone()
        .unwrap_or_else(|| PathBuf::from("runs/eval").join(s.controller.label()));
    let bar = ProgressBar::new(0);
    bar.set_style(
        ProgressStyle::with_template(
            "{elapsed_precise} [{bar:30}] {pos}/{len} episodes, {per_sec}, eta {eta} {msg}",
        )
        .unwrap_or_else(|_| ProgressStyle::default_bar())
        .progress_chars("=> "),
    );
    bar.set_message(format!(
        "({} on {} threads)",
        s.controller.label(),
        s.threads
    ));
    let report = super::run(&s, &bar).context("evaluation failed")?;
    bar.finish_and_clear();
    let mut written = report.write_to(&out)?;
    print!("{}", report.markdown());
    if let Some(n) = a.via_mavlink {
        eprintln!(
            "flying {n} episode(s) per cell through the MAVLink SITL and the daemon (real time)"
        );
        bar.reset();
        let mav = super::mavlink::run(&s, n, a.unshielded, &bar)
            .context("evaluation via MAVLink failed")?;
        bar.finish_and_clear();
        let dir = out.join("via-mavlink");
        written.extend(mav.write_to(&dir)?);
        let table = super::mavlink::comparison(&report, &mav);
        let path = dir.join("comparison.md");
        std::fs::write(&path, &table)
            .with_context(|| format!("cannot write {}", path.display()))?;
        written.push(path);
        print!("{table}");
    }
    let names: Vec<String> = written.iter().map(|p| p.display().to_string()).collect();
    eprintln!("wrote {}", names.join(", "));
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn scene_lists_expand_all_and_keep_order_without_repeats() {
        assert_eq!(parse_scenes("all").unwrap().0, SceneKind::PAPER.to_vec());
        assert_eq!(
            parse_scenes("urban,forest,urban").unwrap().0,
            vec![SceneKind::Urban, SceneKind::Forest]
        );
        assert_eq!(
            parse_scenes("scene-iii, empty").unwrap().0,
            vec![SceneKind::Cluttered, SceneKind::Empty]
        );
        assert!(parse_scenes("moon").is_err());
        assert!(parse_scenes(",").is_err());
    }
}
