//! Where a drone stopped in a tight spot can land, and the route there at its altitude.
//!
//! The autopilot's own hold and LAND are not shielded: a drone that stopped in a gap
//! narrower than the shield's standoff drifts as it descends, and walls on both sides
//! leave no room for that. So before a stop or mission-end landing the daemon flies such
//! a drone, still through the shield, to the nearest point whose column down to the
//! ground has room to spare, and only there hands it to the autopilot.

use std::cmp::Ordering;
use std::collections::BinaryHeap;

use swarmpilot_sitl::Vec3;
use swarmpilot_sitl::geometry::World;

use super::{DRONE_RADIUS, Fence};

/// Raster of the search (m).
const CELL: f32 = 0.5;
/// A cell is passable at flight altitude when its centre clears every obstacle by this
/// much (m): the drone's radius and a little, not the shield's full standoff, which the
/// drone may already be inside (that is why it is here).
const PASS_CLEARANCE: f32 = DRONE_RADIUS + 0.15;

/// What the rule needs from the configuration.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct LandingRule {
    /// Horizontal room a landing column needs from every obstacle and the fence (m).
    pub clearance: f32,
    /// How far from the drone to look for such a column (m).
    pub search: f32,
}

/// Where to land from a given point.
#[derive(Clone, Debug, PartialEq)]
pub enum Landing {
    /// The column below is clear: land where it is.
    Here,
    /// Fly these waypoints (shared frame, at the drone's altitude), then land at the last.
    Route(Vec<Vec3>),
    /// No clear column within the search radius reachable at this altitude.
    Nowhere,
}

/// The room around `(x, y)` at altitude `-z`, from obstacles (searched out to `max`) and
/// the fence's edges.
fn room(world: &World, fence: &Fence, x: f32, y: f32, z: f32, max: f32) -> f32 {
    world
        .clearance_fast(Vec3::new(x, y, z), max)
        .min(fence.inset(Vec3::new(x, y, 0.0)))
}

/// The column from the ground up has room: obstacles stand on the ground, so the room at
/// ground level is the least along the column below any altitude.
fn pad(world: &World, fence: &Fence, x: f32, y: f32, rule: &LandingRule) -> bool {
    room(world, fence, x, y, -0.01, rule.clearance + 0.1) >= rule.clearance
}

/// Whether the straight segment `a`-`b` at altitude `-z` stays passable (sampled every
/// quarter cell).
fn line_clear(world: &World, fence: &Fence, a: (f32, f32), b: (f32, f32), z: f32) -> bool {
    let len = (b.0 - a.0).hypot(b.1 - a.1);
    let n = (len / (CELL / 2.0)).ceil().max(1.0) as usize;
    (0..=n).all(|k| {
        let t = k as f32 / n as f32;
        let (x, y) = (a.0 + (b.0 - a.0) * t, a.1 + (b.1 - a.1) * t);
        room(world, fence, x, y, z, PASS_CLEARANCE + 0.1) >= PASS_CLEARANCE
    })
}

#[derive(PartialEq)]
struct Open(f32, usize);
impl Eq for Open {}
impl Ord for Open {
    fn cmp(&self, o: &Self) -> Ordering {
        o.0.total_cmp(&self.0).then(o.1.cmp(&self.1))
    }
}
impl PartialOrd for Open {
    fn partial_cmp(&self, o: &Self) -> Option<Ordering> {
        Some(self.cmp(o))
    }
}

/// Plans the landing of a drone at `from`: the shortest route at its altitude (8-connected
/// raster, no corner cutting, then straightened where the straight line is passable) to
/// the nearest clear column.
pub fn plan(world: &World, fence: &Fence, from: Vec3, rule: &LandingRule) -> Landing {
    if pad(world, fence, from.x, from.y, rule) {
        return Landing::Here;
    }
    let r = (rule.search / CELL).ceil() as i32;
    let side = (2 * r + 1) as usize;
    let at = |c: usize| {
        let (i, j) = ((c / side) as i32 - r, (c % side) as i32 - r);
        (from.x + i as f32 * CELL, from.y + j as f32 * CELL)
    };
    // Passability is judged lazily: most cells are never reached.
    let mut passable: Vec<Option<bool>> = vec![None; side * side];
    let mut pass = |c: usize| {
        *passable[c].get_or_insert_with(|| {
            let (x, y) = at(c);
            room(world, fence, x, y, from.z, PASS_CLEARANCE + 0.1) >= PASS_CLEARANCE
        })
    };
    let start = (r as usize) * side + r as usize;
    let mut dist = vec![f32::INFINITY; side * side];
    let mut prev = vec![usize::MAX; side * side];
    let mut heap = BinaryHeap::from([Open(0.0, start)]);
    dist[start] = 0.0;
    let mut goal = None;
    while let Some(Open(d, c)) = heap.pop() {
        if d > dist[c] {
            continue;
        }
        let (x, y) = at(c);
        if c != start && pad(world, fence, x, y, rule) {
            goal = Some(c);
            break;
        }
        let (i, j) = ((c / side) as i32, (c % side) as i32);
        for (di, dj) in [
            (-1, 0),
            (1, 0),
            (0, -1),
            (0, 1),
            (-1, -1),
            (-1, 1),
            (1, -1),
            (1, 1),
        ] {
            let (ni, nj) = (i + di, j + dj);
            if ni < 0 || nj < 0 || ni >= side as i32 || nj >= side as i32 {
                continue;
            }
            let n = ni as usize * side + nj as usize;
            let diagonal = di != 0 && dj != 0;
            if !pass(n)
                || (diagonal
                    && !(pass(ni as usize * side + j as usize)
                        && pass(i as usize * side + nj as usize)))
            {
                continue;
            }
            let nd = d + if diagonal {
                std::f32::consts::SQRT_2
            } else {
                1.0
            } * CELL;
            if nd < dist[n] {
                dist[n] = nd;
                prev[n] = c;
                heap.push(Open(nd, n));
            }
        }
    }
    let Some(goal) = goal else {
        return Landing::Nowhere;
    };
    let mut cells = vec![goal];
    let mut c = goal;
    while c != start {
        c = prev[c];
        cells.push(c);
    }
    cells.reverse();
    let pts: Vec<(f32, f32)> = std::iter::once((from.x, from.y))
        .chain(cells[1..].iter().map(|&c| at(c)))
        .collect();
    // Straighten: from each kept point, jump to the farthest one in plain sight.
    let mut route = Vec::new();
    let mut k = 0;
    while k + 1 < pts.len() {
        let next = (k + 1..pts.len())
            .rev()
            .find(|&m| m == k + 1 || line_clear(world, fence, pts[k], pts[m], from.z))
            .unwrap_or(k + 1);
        route.push(Vec3::new(pts[next].0, pts[next].1, from.z));
        k = next;
    }
    Landing::Route(route)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::daemon::config::SafetyConfig;
    use swarmpilot_sitl::geometry::{Arena, Obstacle};

    const RULE: LandingRule = LandingRule {
        clearance: 1.5,
        search: 20.0,
    };

    fn block(x: f32, y: f32, half_x: f32, half_y: f32) -> Obstacle {
        Obstacle::Box {
            x,
            y,
            half_x,
            half_y,
            yaw: 0.0,
            height: 25.0,
        }
    }

    /// Two 10 m long buildings along north with a 1.2 m gap between them at east 50.
    fn gap_world() -> (World, Fence) {
        let arena = Arena::square(100.0);
        let world = World::new(
            arena,
            vec![
                block(50.0, 50.0 - 0.6 - 3.0, 5.0, 3.0),
                block(50.0, 50.0 + 0.6 + 3.0, 5.0, 3.0),
            ],
        );
        (world, Fence::new(&SafetyConfig::default(), &arena))
    }

    fn column_room(world: &World, p: Vec3) -> f32 {
        world.clearance_fast(Vec3::new(p.x, p.y, -0.01), 10.0)
    }

    #[test]
    fn a_drone_in_open_air_lands_where_it_is() {
        let (world, fence) = gap_world();
        assert_eq!(
            plan(&world, &fence, Vec3::new(20.0, 20.0, -8.0), &RULE),
            Landing::Here
        );
    }

    #[test]
    fn a_drone_in_a_narrow_gap_flies_out_along_it_to_a_clear_column() {
        let (world, fence) = gap_world();
        let from = Vec3::new(51.0, 50.0, -8.0);
        assert!(
            column_room(&world, from) < 0.7,
            "the test starts in the gap"
        );
        let Landing::Route(route) = plan(&world, &fence, from, &RULE) else {
            panic!("no route")
        };
        let end = *route.last().unwrap();
        assert!(column_room(&world, end) >= 1.5, "lands at {end:?}");
        // Out of the north end (4 m along the gap), not the south (6 m): the nearest way out.
        assert!(end.x > 55.0 && end.x < 58.0, "{route:?}");
        assert!((end.y - 50.0).abs() < 1.0, "{route:?}");
        // Straightened: the gap is straight, so one or two legs, at the drone's altitude.
        assert!(route.len() <= 2, "{route:?}");
        assert!(route.iter().all(|p| p.z == from.z));
        // Every leg stays clear of the walls.
        let mut a = from;
        for &b in &route {
            for k in 0..=40 {
                let p = a + (b - a) * (k as f32 / 40.0);
                assert!(
                    world.clearance_fast(p, 5.0) >= PASS_CLEARANCE - 1e-3,
                    "{p:?}"
                );
            }
            a = b;
        }
    }

    #[test]
    fn no_clear_column_within_reach_says_so() {
        // A 1 m wide, 10 m long corridor closed at both ends: nowhere to land.
        let arena = Arena::square(100.0);
        let world = World::new(
            arena,
            vec![
                block(50.0, 48.0, 6.0, 1.5),
                block(50.0, 52.0, 6.0, 1.5),
                block(44.0 - 1.0, 50.0, 1.0, 3.5),
                block(56.0 + 1.0, 50.0, 1.0, 3.5),
            ],
        );
        let fence = Fence::new(&SafetyConfig::default(), &arena);
        assert_eq!(
            plan(&world, &fence, Vec3::new(50.0, 50.0, -8.0), &RULE),
            Landing::Nowhere
        );
    }

    #[test]
    fn the_fence_counts_as_a_wall() {
        let (world, fence) = gap_world();
        let Landing::Route(route) = plan(&world, &fence, Vec3::new(0.5, 30.0, -8.0), &RULE) else {
            panic!("a drone 0.5 m inside the fence must move in before landing")
        };
        assert!(route.last().unwrap().x >= 1.5, "{route:?}");
    }
}
