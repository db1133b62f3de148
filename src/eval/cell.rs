//! A table row of the evaluation (a scene x density cell) and the seeds of its episodes.

use std::sync::Arc;

use swarmpilot_sitl::geometry::Arena;
use swarmpilot_sitl::rng::splitmix64;
use swarmpilot_sitl::scene::{GenerateError, Scene, SceneKind, SceneSpec, generate, place_drones};

/// Where a cell's scenes come from.
#[derive(Clone, Debug)]
pub enum CellScene {
    /// A fresh generated scene every episode.
    Generated {
        /// Scene family.
        kind: SceneKind,
        /// Share of 5 m cells holding an obstacle.
        density: f32,
        /// The box the scenes fill.
        arena: Arena,
    },
    /// The same scene every episode (its starts and goals place the drones); episodes
    /// differ in the drones' randomised dynamics and noise.
    Fixed(Arc<Scene>),
    /// A map that places no drones: every episode draws starts and goals on it as the
    /// generators do (`place_drones`).
    Placed(Arc<Scene>),
}

/// One row of the results: a scene source and the label it is reported under.
#[derive(Clone, Debug)]
pub struct Cell {
    /// Row label (`forest 25%`, or a fixed scene's name).
    pub label: String,
    /// Where its episodes' scenes come from: generated per episode, or fixed.
    pub scene: CellScene,
    /// Mixed into every episode seed, so a cell's episodes do not depend on which other
    /// cells run beside it (`--scenes forest` flies the same forest episodes as `all`).
    key: u64,
}

impl Cell {
    /// Generated scenes of `kind` at `density` on `arena` (`empty` at 0, whatever is asked:
    /// the generator ignores an empty scene's density).
    pub fn generated(kind: SceneKind, density: f32, arena: Arena) -> Self {
        let density = if kind == SceneKind::Empty {
            0.0
        } else {
            density
        };
        let family = match kind {
            SceneKind::Forest => 1,
            SceneKind::Urban => 2,
            SceneKind::Cluttered => 3,
            SceneKind::Empty => 4,
        };
        // Densities are keyed to 0.01% so `25` and `0.25` give the same episodes.
        let key = (family << 32) | (f64::from(density) * 1e4).round() as u64;
        Self {
            label: format!("{kind} {:.0}%", density * 100.0),
            scene: CellScene::Generated {
                kind,
                density,
                arena,
            },
            key: splitmix64(key ^ arena_bits(&arena)),
        }
    }

    /// Always `scene`, reported as `label`.
    pub fn fixed(label: impl Into<String>, scene: Arc<Scene>) -> Self {
        Self::labelled(label.into(), CellScene::Fixed(scene))
    }

    /// A map with starts and goals drawn per episode, reported as `label`.
    pub fn placed(label: impl Into<String>, scene: Arc<Scene>) -> Self {
        Self::labelled(label.into(), CellScene::Placed(scene))
    }

    /// A cell whose episodes are keyed by its label: FNV-1a of it, stable across runs and
    /// platforms.
    fn labelled(label: String, scene: CellScene) -> Self {
        let key = label.bytes().fold(0xcbf2_9ce4_8422_2325u64, |h, b| {
            (h ^ u64::from(b)).wrapping_mul(0x0100_0000_01b3)
        });
        Self { label, scene, key }
    }

    /// The scene family, if generated.
    pub fn kind(&self) -> Option<SceneKind> {
        match &self.scene {
            CellScene::Generated { kind, .. } => Some(*kind),
            CellScene::Fixed(s) | CellScene::Placed(s) => s.kind,
        }
    }

    /// The density, if generated.
    pub fn density(&self) -> Option<f32> {
        match &self.scene {
            CellScene::Generated { density, .. } => Some(*density),
            CellScene::Fixed(s) | CellScene::Placed(s) => s.density,
        }
    }

    /// The seeds of episode `episode` of this cell under the run seed `seed`: a function
    /// of the three alone, so the episode is the same whichever worker flies it and
    /// whatever policy does.
    pub fn seeds(&self, seed: u64, episode: usize) -> EpisodeSeeds {
        let base = splitmix64(seed ^ splitmix64(self.key ^ splitmix64(episode as u64 + 1)));
        EpisodeSeeds {
            scene: base,
            env: splitmix64(base ^ 0x656e_765f_7365_6564),
            policy: splitmix64(base ^ 0x706f_6c69_6379_5f73),
        }
    }

    /// The scene of an episode whose seeds are `seeds`, for `drones` drones.
    pub fn scene_for(
        &self,
        seeds: &EpisodeSeeds,
        drones: usize,
    ) -> Result<Arc<Scene>, GenerateError> {
        match &self.scene {
            CellScene::Generated {
                kind,
                density,
                arena,
            } => {
                let spec = SceneSpec {
                    arena: *arena,
                    ..SceneSpec::new(*kind, *density, drones, seeds.scene)
                };
                Ok(Arc::new(generate(&spec)?))
            }
            CellScene::Fixed(s) => Ok(s.clone()),
            CellScene::Placed(s) => Ok(Arc::new(place_drones(s, drones, seeds.scene)?)),
        }
    }
}

/// The independent seeds of one episode.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct EpisodeSeeds {
    /// The generated scene.
    pub scene: u64,
    /// The environment: per-drone dynamics draws, noise, gusts.
    pub env: u64,
    /// A stochastic controller (`random`).
    pub policy: u64,
}

fn arena_bits(a: &Arena) -> u64 {
    // The default arena keys to 0, so cells keep their seeds when the arena is spelled out.
    if *a == Arena::default() {
        return 0;
    }
    [a.size_x, a.size_y, a.floor, a.ceiling]
        .iter()
        .fold(0u64, |h, x| splitmix64(h ^ u64::from(x.to_bits())))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn seeds_depend_on_cell_episode_and_seed_only() {
        let a = Cell::generated(SceneKind::Forest, 0.25, Arena::default());
        let b = Cell::generated(SceneKind::Forest, 0.25, Arena::default());
        let c = Cell::generated(SceneKind::Forest, 0.5, Arena::default());
        let d = Cell::generated(SceneKind::Urban, 0.25, Arena::default());
        assert_eq!(a.seeds(1, 3), b.seeds(1, 3));
        assert_ne!(a.seeds(1, 3), a.seeds(1, 4));
        assert_ne!(a.seeds(1, 3), a.seeds(2, 3));
        assert_ne!(a.seeds(1, 3), c.seeds(1, 3));
        assert_ne!(a.seeds(1, 3), d.seeds(1, 3));
        let s = a.seeds(1, 3);
        assert!(s.scene != s.env && s.env != s.policy);
        assert_eq!(a.label, "forest 25%");
    }
}
