//! `swarmpilot eval` on the command line: the flags, their validation into [`EvalSettings`],
//! and the command (progress bar, output files, the markdown printed).

use std::path::{Path, PathBuf};
use std::sync::Arc;

use anyhow::Context;
use clap::Args;
use indicatif::{ProgressBar, ProgressStyle};
use swarmpilot_sitl::geometry::Arena;
use swarmpilot_sitl::scene::{SceneKind, file};
use swarmpilot_sitl::task::{CollisionMode, TaskConfig};

use super::args::{parse_density, parse_kind};
use crate::eval::report::FILES;
use crate::eval::{Cell, Controller, EvalError, EvalSettings};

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
    /// (scene-i), urban (scene-ii), cluttered (scene-iii), empty [default: all, or none
    /// with --scene-file].
    #[arg(long, value_parser = parse_scenes)]
    pub scenes: Option<SceneList>,
    /// A scene file (the `sitl` format) to evaluate as a row of its own, or a folder of
    /// them (every .toml in it); repeatable. A file's own starts and goals place the drones
    /// every episode; a map without them gets starts and goals drawn per episode.
    #[arg(long, value_name = "FILE|DIR")]
    pub scene_file: Vec<PathBuf>,
    /// Densities of the generated scenes, comma-separated ("25,50", "25%", "0.5") [default:
    /// 25,50].
    #[arg(long, value_delimiter = ',', value_parser = parse_density)]
    pub densities: Option<Vec<f32>>,
    /// Episodes per scene and density.
    #[arg(long, default_value_t = 200, value_parser = super::args::parse_episodes)]
    pub episodes: usize,
    /// Drones per episode (the policy's batch) [default: 8, or the scene files' own count].
    #[arg(long, value_parser = super::args::parse_drones)]
    pub drones: Option<usize>,
    /// Seed: the same seed flies the same episodes for every policy.
    #[arg(long, default_value_t = 1)]
    pub seed: u64,
    /// Arena side length of the generated scenes (m) [default: 100].
    #[arg(long)]
    pub arena: Option<f32>,
    /// Drones are lost on contact instead of bouncing off.
    #[arg(long)]
    pub crash: bool,
    /// Worker threads, each with its own policy instance (default: every core). Results do
    /// not depend on it.
    #[arg(long, value_parser = super::args::parse_threads)]
    pub threads: Option<usize>,
    /// Each worker's policy batch, in episodes' worth of rows (times `--drones`): a flying
    /// drone holds a row, and an episode starts once it finds one for each of its drones (a
    /// bigger batch costs less per drone). Results do not depend on it.
    #[arg(long, default_value_t = 8, value_parser = super::args::parse_batch_episodes)]
    pub batch_episodes: usize,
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

/// The first scene file that places drones of its own, and how many.
type OwnDrones = Option<(PathBuf, usize)>;

/// The cells of `--scene-file` arguments, each with its file.
type FileCells = Vec<(PathBuf, Cell)>;

/// The cells of `--scene-file` arguments (folders expanded to their .toml files, sorted),
/// and the first file that places drones with its count (all that do must agree).
fn scene_files(args: &[PathBuf]) -> Result<(FileCells, OwnDrones), EvalError> {
    let mut paths = Vec::new();
    for a in args {
        if a.is_dir() {
            let mut found: Vec<PathBuf> = std::fs::read_dir(a)
                .map_err(|e| EvalError::Settings(format!("{}: {e}", a.display())))?
                .filter_map(|e| e.ok().map(|e| e.path()))
                .filter(|p| p.extension().is_some_and(|x| x == "toml"))
                .collect();
            if found.is_empty() {
                return Err(EvalError::Settings(format!(
                    "{}: no .toml scene files in it",
                    a.display()
                )));
            }
            found.sort();
            paths.extend(found);
        } else {
            paths.push(a.clone());
        }
    }
    // A file given twice (by name and in its folder) is one row, as a scene given twice is.
    let mut seen = Vec::new();
    paths.retain(|p| {
        let id = std::fs::canonicalize(p).unwrap_or_else(|_| p.clone());
        let new = !seen.contains(&id);
        seen.push(id);
        new
    });
    let mut cells = Vec::new();
    let mut placed: Option<(PathBuf, usize)> = None;
    for p in paths {
        let scene = file::load(&p).map_err(|e| EvalError::Settings(e.to_string()))?;
        let label = p.file_stem().map_or_else(
            || p.display().to_string(),
            |s| s.to_string_lossy().into_owned(),
        );
        let n = scene.drones();
        if n == 0 {
            cells.push((p, Cell::placed(label, Arc::new(scene))));
            continue;
        }
        match &placed {
            Some((first, m)) if *m != n => {
                return Err(EvalError::Settings(format!(
                    "{} places {n} drones and {} places {m}: one run flies one batch size",
                    p.display(),
                    first.display()
                )));
            }
            None => placed = Some((p.clone(), n)),
            Some(_) => {}
        }
        cells.push((p, Cell::fixed(label, Arc::new(scene))));
    }
    Ok((cells, placed))
}

/// Refuses a scene file's cell whose first episode cannot be set up for `drones` (a map
/// with no room to place them), naming the file, before anything flies.
fn check_first_episode(
    path: &Path,
    cell: &Cell,
    drones: usize,
    seed: u64,
) -> Result<(), EvalError> {
    cell.scene_for(&cell.seeds(seed, 0), drones)
        .map(|_| ())
        .map_err(|e| EvalError::Settings(format!("{}: {e}", path.display())))
}

/// Refuses, before anything flies, a `--via-mavlink` episode (the first `n` of each cell)
/// with a goal the model's braking band cannot reach: the daemon would refuse it at its
/// start, after the core's episodes had flown.
fn via_mavlink_goals_reachable(
    dir: &Path,
    cells: &[Cell],
    n: usize,
    drones: usize,
    seed: u64,
) -> Result<(), EvalError> {
    let card = crate::policy::ModelCard::read(dir)?;
    for cell in cells {
        for e in 0..n {
            let scene = cell
                .scene_for(&cell.seeds(seed, e), drones)
                .map_err(|err| EvalError::Settings(format!("{}: {err}", cell.label)))?;
            crate::daemon::demo::goals_reachable(&card, dir, &scene).map_err(|m| {
                EvalError::Settings(format!("--via-mavlink, {} episode {e}: {m}", cell.label))
            })?;
        }
    }
    Ok(())
}

/// Checks, before anything flies, that every file the run writes can be: into `out`, and
/// with `--via-mavlink` into `out/via-mavlink/` (a path in the way found after the
/// episodes would lose them).
fn prepare_out(out: &Path, via_mavlink: bool) -> Result<(), EvalError> {
    let checked = crate::outfile::check_all(out, &FILES).and_then(|()| {
        if !via_mavlink {
            return Ok(());
        }
        let dir = out.join("via-mavlink");
        crate::outfile::check_all(&dir, &FILES)?;
        crate::outfile::check(&dir.join("comparison.md"))
    });
    checked.map_err(|e| {
        EvalError::Settings(format!(
            "--out {}: not a folder this run can write to: {e}",
            out.display()
        ))
    })
}

impl EvalSettings {
    /// Validates the `eval` flags.
    pub fn from_args(a: &EvalArgs) -> Result<Self, EvalError> {
        if a.via_mavlink == Some(0) {
            return Err(EvalError::Settings(
                "--via-mavlink N needs N >= 1 episodes per cell".into(),
            ));
        }
        let controller = Controller::parse(&a.model)?;
        // Refused now, not after the core's episodes have flown.
        if a.via_mavlink.is_some() && !matches!(controller, Controller::Model(_)) {
            return Err(EvalError::Settings(format!(
                "--via-mavlink flies a model folder through the daemon; {} runs on the core only",
                a.model
            )));
        }
        let (files, placed_by_file) = scene_files(&a.scene_file)?;
        let drones = match (a.drones, placed_by_file) {
            (Some(n), Some((file, m))) if n != m => {
                return Err(EvalError::Settings(format!(
                    "{}: the scene places {m} drones, but --drones is {n}",
                    file.display()
                )));
            }
            (Some(n), _) => n,
            (None, Some((_, m))) => m,
            (None, None) => 8,
        };
        if a.episodes == 0 || drones == 0 {
            return Err(EvalError::Settings(
                "--episodes and --drones must be at least 1".into(),
            ));
        }
        let threads = match a.threads {
            Some(0) => return Err(EvalError::Settings("--threads must be at least 1".into())),
            Some(t) => t,
            None => std::thread::available_parallelism().map_or(1, usize::from),
        };
        if let Some(n) = a.via_mavlink
            && n > a.episodes
        {
            return Err(EvalError::Settings(format!(
                "--via-mavlink {n}: a cell has only --episodes {} to fly again",
                a.episodes
            )));
        }
        if a.scenes.is_none() && !files.is_empty() {
            let given = [
                ("--densities", a.densities.is_some()),
                ("--arena", a.arena.is_some()),
            ];
            if let Some((flag, _)) = given.iter().find(|(_, g)| *g) {
                return Err(EvalError::Settings(format!(
                    "{flag} shapes generated scenes, and with --scene-file alone none are flown: \
                     give --scenes too, or leave {flag} out"
                )));
            }
        }
        let arena = Arena::square(a.arena.unwrap_or(100.0));
        arena.validate().map_err(|(field, problem)| {
            EvalError::Settings(format!("--arena ({field}): {problem}"))
        })?;
        let mut densities: Vec<f32> = Vec::new();
        for &d in a.densities.as_deref().unwrap_or(&[0.25, 0.5]) {
            if !densities.contains(&d) {
                densities.push(d);
            }
        }
        let kinds = match &a.scenes {
            Some(list) => list.0.clone(),
            None if files.is_empty() => SceneKind::PAPER.to_vec(),
            None => Vec::new(),
        };
        let mut cells: Vec<Cell> = kinds
            .iter()
            .flat_map(|&k| densities.iter().map(move |&d| Cell::generated(k, d, arena)))
            .collect();
        // `empty` at several densities is one cell (it has none).
        cells.dedup_by(|a, b| a.label == b.label);
        for (path, cell) in &files {
            check_first_episode(path, cell, drones, a.seed)?;
        }
        cells.extend(files.into_iter().map(|(_, c)| c));
        if let (Some(n), Controller::Model(dir)) = (a.via_mavlink, &controller) {
            via_mavlink_goals_reachable(dir, &cells, n, drones, a.seed)?;
        }
        Ok(Self {
            controller,
            cells,
            episodes: a.episodes,
            drones,
            seed: a.seed,
            threads,
            batch_episodes: a.batch_episodes,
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

/// Runs `swarmpilot eval`: flies the episodes with a progress bar, prints the markdown
/// table and writes the results.
pub fn run(a: &EvalArgs) -> anyhow::Result<()> {
    let s = EvalSettings::from_args(a)?;
    let out = a
        .out
        .clone()
        .unwrap_or_else(|| PathBuf::from("runs/eval").join(s.controller.label()));
    // The outermost folder this run makes for its files, if it makes any.
    let first_made = out
        .ancestors()
        .take_while(|p| !p.exists())
        .last()
        .map(Path::to_path_buf);
    prepare_out(&out, a.via_mavlink.is_some())?;
    // A run that fails takes back the folders it made (remove_dir takes only empty ones).
    let made_here = |e: anyhow::Error| {
        if let Some(top) = &first_made {
            let _ = std::fs::remove_dir(out.join("via-mavlink"));
            for p in out.ancestors().take_while(|p| p.starts_with(top)) {
                let _ = std::fs::remove_dir(p);
            }
        }
        e
    };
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
    let report = crate::eval::run(&s, &bar)
        .context("evaluation failed")
        .map_err(made_here)?;
    bar.finish_and_clear();
    // Printed first: should the files fail to write after all, the table is not lost.
    print!("{}", report.markdown());
    let mut written = report.write_to(&out)?;
    if let Some(n) = a.via_mavlink {
        eprintln!(
            "flying {n} episode(s) per cell through the MAVLink SITL and the daemon (real time)"
        );
        bar.reset();
        let mav = crate::eval::mavlink::run(&s, n, a.unshielded, &bar)
            .context("evaluation via MAVLink failed")?;
        bar.finish_and_clear();
        let dir = out.join("via-mavlink");
        let table = crate::eval::mavlink::comparison(&report, &mav);
        print!("{table}");
        written.extend(mav.write_to(&dir)?);
        let path = dir.join("comparison.md");
        crate::outfile::write(&path, &table)?;
        written.push(path);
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
