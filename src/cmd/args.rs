//! Flags several commands share: where a scene comes from, scene families and densities.

use std::path::{Path, PathBuf};

use anyhow::Context;
use clap::Args;
use swarmpilot_sitl::env::MAX_DRONES;
use swarmpilot_sitl::scene::{Scene, SceneKind, density_share, place_drones};

/// Where the scene comes from: a generator spec or a file.
#[derive(Debug, Args, Clone)]
pub struct SceneArgs {
    /// Scene family: forest (scene-i), urban (scene-ii), cluttered (scene-iii), empty.
    #[arg(long, default_value = "urban", value_parser = parse_kind)]
    pub scene: SceneKind,
    /// Obstacle density: share of 5 m cells holding an obstacle ("50", "50%" or "0.5").
    #[arg(long, default_value = "50", value_parser = parse_density)]
    pub density: f32,
    /// Arena side length (m).
    #[arg(long, default_value_t = 100.0)]
    pub arena: f32,
    /// Drones in the swarm [default: 8]; with a scene file that places its own, their count.
    #[arg(long, value_parser = parse_drones)]
    pub drones: Option<usize>,
    /// Seed of the scene, starts and goals.
    #[arg(long, default_value_t = 1)]
    pub seed: u64,
    /// Load the scene from this file instead: its drones' starts and goals, or `--drones`
    /// placed on it (from `--seed`) when it has none.
    #[arg(long, conflicts_with_all = ["scene", "density", "arena"])]
    pub scene_file: Option<PathBuf>,
}

impl SceneArgs {
    /// `--drones`, or the default swarm of 8.
    pub fn drones(&self) -> usize {
        self.drones.unwrap_or(8)
    }

    /// The drones of a scene file's `scene` (from `path`): its own, which a `--drones`
    /// given must agree with, or `--drones` placed on it from `--seed` when it has none.
    pub fn file_drones(&self, scene: Scene, path: &Path) -> anyhow::Result<Scene> {
        let m = scene.drones();
        match self.drones {
            Some(n) if m > 0 && n != m => anyhow::bail!(
                "{}: the scene places {m} drones, but --drones is {n}",
                path.display()
            ),
            _ if m > 0 => Ok(scene),
            _ => place_drones(&scene, self.drones(), self.seed)
                .with_context(|| path.display().to_string()),
        }
    }
}

/// Parses a swarm size: 1 to the environment's [`MAX_DRONES`].
pub fn parse_drones(s: &str) -> Result<usize, String> {
    count(s, "drones", MAX_DRONES)
}

/// The most episodes a command flies (per cell for `eval`): far above a table's 64, and a
/// bound on the job lists sized by it.
pub const MAX_EPISODES: usize = 1_000_000;

/// Parses an episode count: 1 to [`MAX_EPISODES`].
pub fn parse_episodes(s: &str) -> Result<usize, String> {
    count(s, "episodes", MAX_EPISODES)
}

/// Parses a worker thread count: 1 to 256 (each worker loads its own policy).
pub fn parse_threads(s: &str) -> Result<usize, String> {
    count(s, "threads", 256)
}

/// Parses `eval --batch-episodes`: 1 to 4096 (every worker's batch rows are sized by it).
pub fn parse_batch_episodes(s: &str) -> Result<usize, String> {
    count(s, "episodes per batch", 4096)
}

/// Parses a count of timed ticks: 1 to a million (each is kept to take the median).
pub fn parse_ticks(s: &str) -> Result<usize, String> {
    count(s, "ticks", 1_000_000)
}

/// A count of `what` from 1 to `max`.
fn count(s: &str, what: &str, max: usize) -> Result<usize, String> {
    match s.parse::<usize>() {
        Ok(n) if (1..=max).contains(&n) => Ok(n),
        _ => Err(format!("`{s}` {what}: use 1 to {max}")),
    }
}

/// Parses a scene family name (ours or the paper's).
pub fn parse_kind(s: &str) -> Result<SceneKind, String> {
    s.parse()
}

/// Parses a density given as a percentage ("50", "50%", "1" = 1%) or a share below 1
/// ("0.5"), as [`density_share`] reads a number.
pub fn parse_density(s: &str) -> Result<f32, String> {
    let t = s.trim().trim_end_matches('%');
    let v: f64 = t
        .parse()
        .map_err(|_| format!("`{s}` is not a density: use 25, 50%, or 0.25"))?;
    if !s.contains('%') {
        return density_share(v);
    }
    // "0.5%" is half a percent, not half the cells.
    let share = v / 100.0;
    if (0.0..=1.0).contains(&share) {
        Ok(share as f32)
    } else {
        Err(format!("density {s} is outside 0-100%"))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn densities_parse_as_percent_or_share() {
        assert_eq!(parse_density("50"), Ok(0.5));
        assert_eq!(parse_density("25%"), Ok(0.25));
        assert_eq!(parse_density("0.25"), Ok(0.25));
        assert_eq!(parse_density("1%"), Ok(0.01));
        assert_eq!(parse_density("0.5%"), Ok(0.005));
        // 1 and above are percentages: 1 is 1%, never all the cells.
        assert_eq!(parse_density("1"), Ok(0.01));
        assert_eq!(parse_density("0.99"), Ok(0.99));
        assert_eq!(parse_density("100%"), Ok(1.0));
        assert!(parse_density("150").is_err());
        assert!(parse_density("lots").is_err());
    }
}
