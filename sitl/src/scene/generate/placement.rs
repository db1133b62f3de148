//! Where the drones go: starts in the strip along the travel's first edge, goals along
//! the opposite one, apart and clear of obstacles, each goal reachable from its start.

use rand::Rng;
use rand::seq::SliceRandom;

use super::{CELL, GenerateError, SceneSpec, Travel};
use crate::Vec3;
use crate::geometry::World;
use crate::rng::SimRng;
use crate::scene::{FreeSpace, takeoff_obstacle};

/// Clearance of starts and goals from obstacles (m).
const SPAWN_CLEARANCE: f32 = 1.0;

/// Starts, and the goals that go with them.
type Pairs = (Vec<Vec3>, Vec<Vec3>);

/// One draw of starts near the travel's first edge and shuffled goals near the other: an
/// error when a strip has no room for the drones, `None` when a goal is not reachable from
/// its start (another draw may do).
pub(super) fn draw_pairs(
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
    // 2 m inside the band, or its middle where it is thinner than 4 m (an empty range
    // panics).
    let inset = (0.5 * (a.ceiling - a.floor)).min(2.0);
    let alt = a.floor + inset..=a.ceiling - inset;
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
            // A scene file refuses such a start: the SITL's drone takes off from the
            // ground below it.
            || (start && takeoff_obstacle(world, p).is_some())
        {
            continue;
        }
        out.push(p);
    }
    Some(out)
}
