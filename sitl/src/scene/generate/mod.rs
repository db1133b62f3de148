//! Seeded scene generation for the three paper scenes, with a feasibility check per episode.
//!
//! The arena is divided into 5 m cells; a density of 25% means a quarter of all cells hold an
//! obstacle (one obstacle, centred in its cell). Drones start in a strip along one arena edge
//! and fly to goals in the strip along the opposite edge (goals shuffled so routes cross);
//! both strips are kept free. Every start-goal pair is checked for a collision-free path on a
//! conservative raster; a scene that fails is redrawn from the next sub-seed, so the result
//! is still a pure function of the spec.

mod obstacles;
mod placement;

use rand::Rng;
use serde::{Deserialize, Serialize};

use super::{FreeSpace, GeoOrigin, Scene, SceneKind};
use crate::geometry::{Arena, World};
use crate::rng;
use obstacles::{Layout, cluttered, forest, urban};
use placement::draw_pairs;

/// Side of a density cell (m), as the paper's density is defined on a 5 m grid.
pub const CELL: f32 = 5.0;
/// The least horizontal distance (m) between two starts, or two goals, that
/// [`SceneSpec::new`] asks for; a scene file's drones are held to it too.
pub const MIN_SEPARATION: f32 = 3.0;
/// Redraws allowed before a spec is declared infeasible.
const ATTEMPTS: u64 = 64;

/// Everything that determines a generated scene.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct SceneSpec {
    /// Family.
    pub kind: SceneKind,
    /// Share of 5 m cells holding an obstacle, in `[0, 0.6]`.
    pub density: f32,
    /// Bounds.
    pub arena: Arena,
    /// Number of drones.
    pub drones: usize,
    /// Minimum horizontal distance between any two starts and any two goals (m). Horizontal,
    /// because a real or MAVLink-simulated drone takes off from the ground below its start and
    /// lands below its goal: two starts apart in 3-D but stacked would collide on the ground.
    pub min_separation: f32,
    /// Drone collision radius (m); the feasibility check inflates obstacles by more.
    pub drone_radius: f32,
    /// Seeds the obstacles, starts and goals.
    pub seed: u64,
}

impl SceneSpec {
    /// A spec with the default arena, 3 m separation and 0.3 m drones.
    pub fn new(kind: SceneKind, density: f32, drones: usize, seed: u64) -> Self {
        Self {
            kind,
            density,
            arena: Arena::default(),
            drones,
            min_separation: MIN_SEPARATION,
            drone_radius: crate::rules::DRONE_RADIUS,
            seed,
        }
    }
}

/// A density share as the CLI takes it: 0.6 -> "60%" (f32 noise rounded away).
fn percent(share: f32) -> String {
    format!("{}%", (f64::from(share) * 1e6).round() / 1e4)
}

/// Why a spec cannot give a scene.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
// Each variant's #[error] message says what its fields are.
#[allow(missing_docs)]
pub enum GenerateError {
    /// The arena numbers are unusable.
    #[error("arena.{field}: {problem}")]
    Arena {
        /// Field at fault.
        field: &'static str,
        /// What is wrong.
        problem: String,
    },
    /// The density asks for more obstacle cells than the layout can hold.
    #[error(
        "density {}: the {kind} layout of this arena holds at most {max} of {cells} cells ({share:.0}%)",
        percent(*.density)
    )]
    TooDense {
        kind: SceneKind,
        /// Requested density.
        density: f32,
        /// Cells available to obstacles.
        max: usize,
        /// All cells.
        cells: usize,
        /// `max / cells` in percent.
        share: f32,
    },
    /// The spawn strips cannot hold this many drones at the requested separation.
    #[error("{drones} drones do not fit {min_separation} m apart in a spawn strip of this arena")]
    TooManyDrones {
        /// Requested drones.
        drones: usize,
        /// Requested separation.
        min_separation: f32,
    },
    /// A map has no room for the drones: no draw put every start and goal clear of its
    /// obstacles, apart, and each goal reachable from its start.
    #[error(
        "no placement of {drones} drones on this map (starts on one edge, goals on the opposite, {MIN_SEPARATION} m apart, 1 m clear, each goal reachable) after {attempts} draws"
    )]
    NoPlacement {
        /// Requested drones.
        drones: usize,
        /// Draws tried.
        attempts: u64,
    },
    /// No feasible draw was found.
    #[error("no feasible {kind} scene at density {} for seed {seed} after {attempts} draws", percent(*.density))]
    Infeasible {
        kind: SceneKind,
        density: f32,
        seed: u64,
        /// Draws tried.
        attempts: u64,
    },
}

/// Direction of travel: drones start near one edge and fly to the opposite one.
#[derive(Clone, Copy, Debug)]
struct Travel {
    /// 0: along north (x), 1: along east (y).
    axis: usize,
    /// Start at the low edge (true) or the high edge.
    from_low: bool,
}

/// Generates the scene of `spec`: deterministic, feasible, or an error saying why not.
pub fn generate(spec: &SceneSpec) -> Result<Scene, GenerateError> {
    spec.arena
        .validate()
        .map_err(|(field, problem)| GenerateError::Arena { field, problem })?;
    let layout = Layout {
        nx: ((spec.arena.size_x / CELL).floor() as usize).max(3),
        ny: ((spec.arena.size_y / CELL).floor() as usize).max(3),
    };
    let cells = layout.nx * layout.ny;
    // An empty scene has no density: whatever one asks for, one name and one draw.
    let density = match spec.kind {
        SceneKind::Empty => 0.0,
        _ => spec.density,
    };
    let target = (density.clamp(0.0, 1.0) * cells as f32).round() as usize;
    let kind_id = spec.kind as u64 + 1;
    for attempt in 0..ATTEMPTS {
        let mut r = rng::stream(
            spec.seed,
            (kind_id << 32) ^ (u64::from(density.to_bits()) << 8) ^ attempt,
        );
        let travel = Travel {
            axis: r.random_range(0..2),
            from_low: r.random(),
        };
        let available: Vec<(usize, usize)> = (0..layout.nx)
            .flat_map(|ix| (0..layout.ny).map(move |iy| (ix, iy)))
            .filter(|&(ix, iy)| {
                !layout.is_spawn_row(travel, ix, iy)
                    && (spec.kind != SceneKind::Urban || !layout.is_street(ix, iy))
            })
            .collect();
        if spec.kind != SceneKind::Empty && target > available.len() {
            // Travel direction does not change the count, so this is final.
            return Err(GenerateError::TooDense {
                kind: spec.kind,
                density: spec.density,
                max: available.len(),
                cells,
                share: 100.0 * available.len() as f32 / cells as f32,
            });
        }
        let obstacles = match spec.kind {
            SceneKind::Empty => Vec::new(),
            SceneKind::Forest => forest(&mut r, &layout, available, target),
            SceneKind::Urban => urban(&mut r, &layout, available, target),
            SceneKind::Cluttered => cluttered(&mut r, &layout, travel, available, target),
        };
        let world = World::new(spec.arena, obstacles);
        let free = FreeSpace::for_drone(&world, spec.drone_radius);
        if let Some((starts, goals)) = draw_pairs(&mut r, spec, &world, &free, travel)? {
            return Ok(Scene {
                name: match spec.kind {
                    SceneKind::Empty => format!("empty-seed{}", spec.seed),
                    kind => format!("{kind}-{:.0}-seed{}", density * 100.0, spec.seed),
                },
                kind: Some(spec.kind),
                density: Some(density),
                seed: Some(spec.seed),
                arena: spec.arena,
                origin: GeoOrigin::default(),
                obstacles: world.obstacles().to_vec(),
                starts,
                goals,
            });
        }
    }
    Err(GenerateError::Infeasible {
        kind: spec.kind,
        density,
        seed: spec.seed,
        attempts: ATTEMPTS,
    })
}

/// `scene` (a map: its obstacles and arena) with `drones` starts near one edge and goals
/// near the opposite one, placed as the generators place them (apart, clear of obstacles,
/// every goal reachable from its start), drawn from `seed`: for a scene file that places no
/// drones of its own.
pub fn place_drones(scene: &Scene, drones: usize, seed: u64) -> Result<Scene, GenerateError> {
    let kind = scene.kind.unwrap_or(SceneKind::Empty);
    let spec = SceneSpec {
        arena: scene.arena,
        ..SceneSpec::new(kind, scene.density.unwrap_or(0.0), drones, seed)
    };
    spec.arena
        .validate()
        .map_err(|(field, problem)| GenerateError::Arena { field, problem })?;
    let world = scene.world();
    let free = FreeSpace::for_drone(&world, spec.drone_radius);
    for attempt in 0..ATTEMPTS {
        let mut r = rng::stream(seed, 0x706c_6163_6500 ^ attempt);
        let travel = Travel {
            axis: r.random_range(0..2),
            from_low: r.random(),
        };
        if let Ok(Some((starts, goals))) = draw_pairs(&mut r, &spec, &world, &free, travel) {
            return Ok(Scene {
                starts,
                goals,
                ..scene.clone()
            });
        }
    }
    Err(GenerateError::NoPlacement {
        drones,
        attempts: ATTEMPTS,
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn same_seed_same_scene_other_seed_other_scene() {
        for kind in SceneKind::PAPER {
            let a = generate(&SceneSpec::new(kind, 0.5, 8, 11)).unwrap();
            let b = generate(&SceneSpec::new(kind, 0.5, 8, 11)).unwrap();
            let c = generate(&SceneSpec::new(kind, 0.5, 8, 12)).unwrap();
            assert_eq!(a, b);
            assert_ne!(a.obstacles, c.obstacles);
        }
    }

    #[test]
    fn an_empty_scene_is_the_same_whatever_density_is_asked() {
        let a = generate(&SceneSpec::new(SceneKind::Empty, 0.25, 8, 3)).unwrap();
        let b = generate(&SceneSpec::new(SceneKind::Empty, 0.0, 8, 3)).unwrap();
        assert_eq!(a, b);
        assert_eq!((a.name.as_str(), a.density), ("empty-seed3", Some(0.0)));
    }

    #[test]
    fn density_counts_cells_holding_an_obstacle() {
        for kind in SceneKind::PAPER {
            for density in [0.25f32, 0.5] {
                let s = generate(&SceneSpec::new(kind, density, 8, 3)).unwrap();
                let cells: std::collections::BTreeSet<(i32, i32)> = s
                    .obstacles
                    .iter()
                    .map(|o| {
                        let (x, y) = o.centre();
                        ((x / CELL).floor() as i32, (y / CELL).floor() as i32)
                    })
                    .collect();
                let share = cells.len() as f32 / 400.0;
                assert!((share - density).abs() <= 0.01, "{kind} {density}: {share}");
            }
        }
    }

    #[test]
    fn a_map_with_a_thin_flight_band_gets_drones_mid_band_not_a_panic() {
        let map = Scene {
            arena: Arena {
                floor: 2.0,
                ceiling: 3.0,
                ..Arena::default()
            },
            ..generate(&SceneSpec::new(SceneKind::Empty, 0.0, 1, 1)).unwrap()
        };
        let placed = place_drones(&map, 2, 7).unwrap();
        for p in placed.starts.iter().chain(&placed.goals) {
            assert_eq!(-p.z, 2.5, "{p}");
        }
    }

    #[test]
    fn too_dense_is_an_error_not_a_hang() {
        let e = generate(&SceneSpec::new(SceneKind::Urban, 0.6, 8, 1)).unwrap_err();
        assert!(matches!(e, GenerateError::TooDense { .. }), "{e}");
        assert!(e.to_string().starts_with("density 60%: "), "{e}");
        let e = generate(&SceneSpec::new(SceneKind::Forest, 0.25, 5000, 1)).unwrap_err();
        assert!(matches!(e, GenerateError::TooManyDrones { .. }), "{e}");
    }
}
