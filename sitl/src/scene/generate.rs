//! Seeded scene generation for the three paper scenes, with a feasibility check per episode.
//!
//! The arena is divided into 5 m cells; a density of 25% means a quarter of all cells hold an
//! obstacle (one obstacle, centred in its cell). Drones start in a strip along one arena edge
//! and fly to goals in the strip along the opposite edge (goals shuffled so routes cross);
//! both strips are kept free. Every start-goal pair is checked for a collision-free path on a
//! conservative raster; a scene that fails is redrawn from the next sub-seed, so the result
//! is still a pure function of the spec.

use rand::Rng;
use rand::seq::SliceRandom;
use serde::{Deserialize, Serialize};

use super::{FreeSpace, GeoOrigin, Scene, SceneKind};
use crate::Vec3;
use crate::geometry::{Arena, Obstacle, World};
use crate::rng::{self, SimRng};

/// Side of a density cell (m), as the paper's density is defined on a 5 m grid.
pub const CELL: f32 = 5.0;
/// Clearance of starts and goals from obstacles (m).
const SPAWN_CLEARANCE: f32 = 1.0;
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
            min_separation: 3.0,
            drone_radius: crate::rules::DRONE_RADIUS,
            seed,
        }
    }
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
        "density {density}: the {kind} layout of this arena holds at most {max} of {cells} cells ({share:.0}%)"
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
        "no placement of {drones} drones on this map (starts on one edge, goals on the opposite, 3 m apart, 1 m clear, each goal reachable) after {attempts} draws"
    )]
    NoPlacement {
        /// Requested drones.
        drones: usize,
        /// Draws tried.
        attempts: u64,
    },
    /// No feasible draw was found.
    #[error("no feasible {kind} scene at density {density} for seed {seed} after {attempts} draws")]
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

struct Layout {
    nx: usize,
    ny: usize,
}

impl Layout {
    fn centre(&self, ix: usize, iy: usize) -> (f32, f32) {
        ((ix as f32 + 0.5) * CELL, (iy as f32 + 0.5) * CELL)
    }

    fn is_spawn_row(&self, travel: Travel, ix: usize, iy: usize) -> bool {
        let (i, n) = if travel.axis == 0 {
            (ix, self.nx)
        } else {
            (iy, self.ny)
        };
        i == 0 || i + 1 == n
    }

    fn is_street(&self, ix: usize, iy: usize) -> bool {
        let street = |i: usize, n: usize| i.is_multiple_of(5) || i + 1 == n;
        street(ix, self.nx) || street(iy, self.ny)
    }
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
    let target = (spec.density.clamp(0.0, 1.0) * cells as f32).round() as usize;
    let kind_id = spec.kind as u64 + 1;
    for attempt in 0..ATTEMPTS {
        let mut r = rng::stream(
            spec.seed,
            (kind_id << 32) ^ (u64::from(spec.density.to_bits()) << 8) ^ attempt,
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
                name: format!(
                    "{}-{:.0}-seed{}",
                    spec.kind,
                    spec.density * 100.0,
                    spec.seed
                ),
                kind: Some(spec.kind),
                density: Some(spec.density),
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
        density: spec.density,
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

/// Starts, and the goals that go with them.
type Pairs = (Vec<Vec3>, Vec<Vec3>);

/// One draw of starts near the travel's first edge and shuffled goals near the other: an
/// error when a strip has no room for the drones, `None` when a goal is not reachable from
/// its start (another draw may do).
fn draw_pairs(
    r: &mut SimRng,
    spec: &SceneSpec,
    world: &World,
    free: &FreeSpace,
    travel: Travel,
) -> Result<Option<Pairs>, GenerateError> {
    let no_room = || GenerateError::TooManyDrones {
        drones: spec.drones,
        min_separation: spec.min_separation,
    };
    let starts = spawn(r, spec, world, free, travel, true).ok_or_else(no_room)?;
    let mut goals = spawn(r, spec, world, free, travel, false).ok_or_else(no_room)?;
    goals.shuffle(r);
    let reachable = starts
        .iter()
        .zip(&goals)
        .all(|(s, g)| free.connected((s.x, s.y), (g.x, g.y)));
    Ok(reachable.then_some((starts, goals)))
}

fn pick(r: &mut SimRng, mut cells: Vec<(usize, usize)>, n: usize) -> Vec<(usize, usize)> {
    cells.shuffle(r);
    cells.truncate(n);
    // Emit in cell order so the obstacle list reads like a map, whatever the draw order.
    cells.sort_unstable();
    cells
}

fn cylinder_in(r: &mut SimRng, (cx, cy): (f32, f32)) -> Obstacle {
    let radius = r.random_range(0.4..1.4);
    let slack = CELL / 2.0 - radius - 0.25;
    Obstacle::Cylinder {
        x: cx + r.random_range(-slack..=slack),
        y: cy + r.random_range(-slack..=slack),
        radius,
        height: r.random_range(10.0..30.0),
    }
}

/// Scene-I: one tree per chosen cell, jittered inside it.
fn forest(r: &mut SimRng, l: &Layout, available: Vec<(usize, usize)>, n: usize) -> Vec<Obstacle> {
    pick(r, available, n)
        .into_iter()
        .map(|(ix, iy)| cylinder_in(r, l.centre(ix, iy)))
        .collect()
}

/// Scene-II: a building per chosen block cell; every fifth row and column is a street.
/// Heights vary widely, so some buildings can be overflown within the flight band.
fn urban(r: &mut SimRng, l: &Layout, available: Vec<(usize, usize)>, n: usize) -> Vec<Obstacle> {
    pick(r, available, n)
        .into_iter()
        .map(|(ix, iy)| {
            let (cx, cy) = l.centre(ix, iy);
            let (hx, hy) = (r.random_range(1.6..2.4), r.random_range(1.6..2.4));
            let (jx, jy) = (CELL / 2.0 - hx - 0.05, CELL / 2.0 - hy - 0.05);
            Obstacle::Box {
                x: cx + r.random_range(-jx..=jx),
                y: cy + r.random_range(-jy..=jy),
                half_x: hx,
                half_y: hy,
                yaw: 0.0,
                height: r.random_range(6.0..45.0),
            }
        })
        .collect()
}

/// Scene-III: walls across the direction of travel, each with one narrow gap, built of
/// one segment per cell; then a mix of trees and yawed boxes in other cells.
fn cluttered(
    r: &mut SimRng,
    l: &Layout,
    travel: Travel,
    available: Vec<(usize, usize)>,
    n: usize,
) -> Vec<Obstacle> {
    let mut free: std::collections::BTreeSet<(usize, usize)> = available.into_iter().collect();
    let mut out = Vec::with_capacity(n);
    // Walls take about a third of the obstacle cells.
    let mut wall_budget = n / 3;
    let (n_along, n_across) = if travel.axis == 0 {
        (l.nx, l.ny)
    } else {
        (l.ny, l.nx)
    };
    let mut tries = 0;
    while wall_budget >= 3 && tries < 32 {
        tries += 1;
        let row = r.random_range(1..n_along - 1);
        let len = r.random_range(3..=10usize.min(n_across)).min(wall_budget);
        let start = r.random_range(0..=n_across - len);
        let cells: Vec<(usize, usize)> = (start..start + len)
            .map(|j| if travel.axis == 0 { (row, j) } else { (j, row) })
            .collect();
        if !cells.iter().all(|c| free.contains(c)) {
            continue;
        }
        // The gap lies inside one interior segment (or the only one).
        let gap_cell = if len > 2 {
            r.random_range(1..len - 1)
        } else {
            0
        };
        let gap_width = r.random_range(2.2..3.0);
        let gap_centre = r.random_range(gap_width / 2.0..CELL - gap_width / 2.0);
        let height = r.random_range(20.0..30.0);
        for (k, &(ix, iy)) in cells.iter().enumerate() {
            free.remove(&(ix, iy));
            let (cx, cy) = l.centre(ix, iy);
            // Segment extent along the wall, in cell-local coordinates [0, CELL].
            let pieces: Vec<(f32, f32)> = if k == gap_cell {
                vec![
                    (0.0, gap_centre - gap_width / 2.0),
                    (gap_centre + gap_width / 2.0, CELL),
                ]
            } else {
                vec![(0.0, CELL)]
            };
            for (a, b) in pieces {
                if b - a < 0.1 {
                    continue;
                }
                let mid = a + (b - a) / 2.0 - CELL / 2.0;
                let (x, y, half_x, half_y) = if travel.axis == 0 {
                    (cx, cy + mid, 0.2, (b - a) / 2.0)
                } else {
                    (cx + mid, cy, (b - a) / 2.0, 0.2)
                };
                out.push(Obstacle::Box {
                    x,
                    y,
                    half_x,
                    half_y,
                    yaw: 0.0,
                    height,
                });
            }
        }
        wall_budget -= len;
    }
    let used_cells = out
        .iter()
        .map(|o| {
            let (x, y) = o.centre();
            ((x / CELL) as usize, (y / CELL) as usize)
        })
        .collect::<std::collections::BTreeSet<_>>()
        .len();
    let rest = pick(r, free.into_iter().collect(), n.saturating_sub(used_cells));
    for (ix, iy) in rest {
        let c = l.centre(ix, iy);
        if r.random_bool(0.5) {
            out.push(cylinder_in(r, c));
        } else {
            let (hx, hy): (f32, f32) = (r.random_range(0.8..2.0), r.random_range(0.4..1.2));
            let slack = CELL / 2.0 - (hx * hx + hy * hy).sqrt() - 0.1;
            let slack = slack.max(0.0);
            out.push(Obstacle::Box {
                x: c.0 + r.random_range(-slack..=slack),
                y: c.1 + r.random_range(-slack..=slack),
                half_x: hx,
                half_y: hy,
                yaw: r.random_range(-std::f32::consts::PI..std::f32::consts::PI),
                height: r.random_range(6.0..40.0),
            });
        }
    }
    out
}

/// Draws one position per drone in the start (or goal) strip, apart and clear of obstacles.
fn spawn(
    r: &mut SimRng,
    spec: &SceneSpec,
    world: &World,
    free: &FreeSpace,
    travel: Travel,
    start: bool,
) -> Option<Vec<Vec3>> {
    let a = spec.arena;
    let low = travel.from_low == start;
    let (len_along, len_across) = if travel.axis == 0 {
        (a.size_x, a.size_y)
    } else {
        (a.size_y, a.size_x)
    };
    let (d0, d1) = if low {
        (1.0, CELL - 1.0)
    } else {
        (len_along - CELL + 1.0, len_along - 1.0)
    };
    let alt = (a.floor + 2.0).min(a.ceiling)..=(a.ceiling - 2.0).max(a.floor);
    let mut out: Vec<Vec3> = Vec::with_capacity(spec.drones);
    let mut tries = 0;
    while out.len() < spec.drones {
        tries += 1;
        if tries > 200 * (spec.drones + 10) {
            return None;
        }
        let along = r.random_range(d0..d1);
        let across = r.random_range(2.0..len_across - 2.0);
        let h = r.random_range(alt.clone());
        let p = if travel.axis == 0 {
            Vec3::new(along, across, -h)
        } else {
            Vec3::new(across, along, -h)
        };
        if out
            .iter()
            .any(|q| q.truncate().distance(p.truncate()) < spec.min_separation)
        {
            continue;
        }
        if world.clearance_fast(p, SPAWN_CLEARANCE) < SPAWN_CLEARANCE
            || free.component(p.x, p.y).is_none()
        {
            continue;
        }
        out.push(p);
    }
    Some(out)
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
    fn too_dense_is_an_error_not_a_hang() {
        let e = generate(&SceneSpec::new(SceneKind::Urban, 0.6, 8, 1)).unwrap_err();
        assert!(matches!(e, GenerateError::TooDense { .. }), "{e}");
        let e = generate(&SceneSpec::new(SceneKind::Forest, 0.25, 5000, 1)).unwrap_err();
        assert!(matches!(e, GenerateError::TooManyDrones { .. }), "{e}");
    }
}
