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
use swarmpilot_sitl::rules::DRONE_RADIUS;

use super::Fence;

/// A waypoint of a clearing route is reached within this (m).
pub const WAYPOINT_TOLERANCE: f32 = 0.4;
/// Raster of the search (m).
const CELL: f32 = 0.5;
/// A cell is passable at flight altitude when its centre clears every obstacle by this
/// much (m): the drone's radius and a little, not the shield's full standoff, which the
/// drone may already be inside (that is why it is here). Where the drone itself has less
/// room, cells with as much room as it has are passable too.
const PASS_CLEARANCE: f32 = DRONE_RADIUS + 0.15;
/// Never pass closer than this, whatever the start (m).
const MIN_PASS: f32 = DRONE_RADIUS + 0.02;
/// Extra cost of a step through a cell with no room beyond the drone's radius, relative
/// to one with the shield's standoff: routes keep off walls where they can, so that the
/// shield does not hold the drone off a waypoint that hugs a corner.
const TIGHT_COST: f32 = 3.0;

/// What the rule needs from the configuration.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct LandingRule {
    /// Horizontal room a landing column needs from every obstacle, the fence and the
    /// other drones' landing spots (m).
    pub clearance: f32,
    /// How far from the drone to look for such a column (m, north and east: a square).
    pub search: f32,
    /// The obstacle shield's standoff (drone radius + margin, m): cells with less room
    /// cost more to pass.
    pub standoff: f32,
}

/// Where to land from a given point.
#[derive(Clone, Debug, PartialEq)]
pub enum Landing {
    /// The column below is clear: land where it is.
    Here,
    /// Fly these waypoints (shared frame, at the drone's altitude), then land at the last.
    Route(Vec<Vec3>),
    /// No clear column within the search square reachable at this altitude.
    Nowhere,
}

/// The room around `(x, y)` at altitude `-z`, from obstacles (searched out to `max`) and
/// the fence's edges.
fn room(world: &World, fence: &Fence, x: f32, y: f32, z: f32, max: f32) -> f32 {
    world
        .clearance_fast(Vec3::new(x, y, z), max)
        .min(fence.inset(Vec3::new(x, y, 0.0)))
}

/// The column from the ground up has room, and no other drone comes down within
/// `clearance` of it: obstacles stand on the ground, so the room at ground level is the
/// least along the column below any altitude.
fn pad(world: &World, fence: &Fence, x: f32, y: f32, rule: &LandingRule, taken: &[Vec3]) -> bool {
    room(world, fence, x, y, -0.01, rule.clearance + 0.1) >= rule.clearance
        && taken
            .iter()
            .all(|t| (t.x - x).hypot(t.y - y) >= rule.clearance)
}

/// The room a cell needs to be passable for a drone that starts with `start_room`.
fn pass_room(start_room: f32) -> f32 {
    PASS_CLEARANCE.min(start_room - 0.05).max(MIN_PASS)
}

/// Whether the straight segment `a`-`b` at altitude `-z` keeps `need` metres of room
/// (sampled every quarter cell).
fn segment_clear(
    world: &World,
    fence: &Fence,
    a: (f32, f32),
    b: (f32, f32),
    z: f32,
    need: f32,
) -> bool {
    let len = (b.0 - a.0).hypot(b.1 - a.1);
    let n = (len / (CELL / 2.0)).ceil().max(1.0) as usize;
    (0..=n).all(|k| {
        let t = k as f32 / n as f32;
        let (x, y) = (a.0 + (b.0 - a.0) * t, a.1 + (b.1 - a.1) * t);
        room(world, fence, x, y, z, need + 0.1) >= need
    })
}

/// Whether a drone at `a` can fly straight to `b` (at `a`'s altitude) with the room a
/// route from `a` would keep: the swarm uses it to cut a corner the shield will not let
/// the drone reach.
pub fn in_sight(world: &World, fence: &Fence, a: Vec3, b: Vec3) -> bool {
    let need = pass_room(room(world, fence, a.x, a.y, a.z, PASS_CLEARANCE + 0.1));
    segment_clear(world, fence, (a.x, a.y), (b.x, b.y), a.z, need)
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
/// raster, no corner cutting, dearer near walls, then straightened where the straight
/// line is passable) to the nearest clear column at least `rule.clearance` from every
/// spot in `taken` (where the other drones come down).
pub fn plan(
    world: &World,
    fence: &Fence,
    from: Vec3,
    rule: &LandingRule,
    taken: &[Vec3],
) -> Landing {
    if pad(world, fence, from.x, from.y, rule, taken) {
        return Landing::Here;
    }
    let need = pass_room(room(
        world,
        fence,
        from.x,
        from.y,
        from.z,
        PASS_CLEARANCE + 0.1,
    ));
    let r = (rule.search / CELL).ceil() as i32;
    let side = (2 * r + 1) as usize;
    let at = |c: usize| {
        let (i, j) = ((c / side) as i32 - r, (c % side) as i32 - r);
        (from.x + i as f32 * CELL, from.y + j as f32 * CELL)
    };
    // Room is judged lazily (most cells are never reached); None: not passable.
    let mut rooms: Vec<Option<Option<f32>>> = vec![None; side * side];
    let reach = rule.standoff.max(need) + 0.1;
    let cell_room = |c: usize| {
        *rooms[c].get_or_insert_with(|| {
            let (x, y) = at(c);
            Some(room(world, fence, x, y, from.z, reach)).filter(|&r| r >= need)
        })
    };
    let start = (r as usize) * side + r as usize;
    let is_pad = |c: usize| {
        let (x, y) = at(c);
        pad(world, fence, x, y, rule, taken)
    };
    let Some((goal, prev)) = cheapest_path(side, start, rule.standoff, cell_room, is_pad) else {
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
    Landing::Route(straighten(world, fence, &pts, from.z, need))
}

/// Dijkstra over the `side` x `side` raster from cell `start` to the nearest cell other
/// than it where `is_pad`: through cells with room (`cell_room`), no corner cut, each
/// step dearer the tighter its room is below `standoff`. The pad and each cell's
/// predecessor, or None when no pad is reachable.
fn cheapest_path(
    side: usize,
    start: usize,
    standoff: f32,
    mut cell_room: impl FnMut(usize) -> Option<f32>,
    is_pad: impl Fn(usize) -> bool,
) -> Option<(usize, Vec<usize>)> {
    let mut dist = vec![f32::INFINITY; side * side];
    let mut prev = vec![usize::MAX; side * side];
    let mut heap = BinaryHeap::from([Open(0.0, start)]);
    dist[start] = 0.0;
    while let Some(Open(d, c)) = heap.pop() {
        if d > dist[c] {
            continue;
        }
        if c != start && is_pad(c) {
            return Some((c, prev));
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
            let Some(room_n) = cell_room(n) else {
                continue;
            };
            if diagonal
                && (cell_room(ni as usize * side + j as usize).is_none()
                    || cell_room(i as usize * side + nj as usize).is_none())
            {
                continue;
            }
            let tight = ((standoff - room_n) / (standoff - DRONE_RADIUS)).clamp(0.0, 1.0);
            let step = if diagonal {
                std::f32::consts::SQRT_2
            } else {
                1.0
            } * CELL;
            let nd = d + step * (1.0 + TIGHT_COST * tight);
            if nd < dist[n] {
                dist[n] = nd;
                prev[n] = c;
                heap.push(Open(nd, n));
            }
        }
    }
    None
}

/// Straightens the raster path `pts` at altitude `z`: from each kept point, a jump to the
/// farthest one in plain sight with room `need`.
fn straighten(world: &World, fence: &Fence, pts: &[(f32, f32)], z: f32, need: f32) -> Vec<Vec3> {
    let mut route = Vec::new();
    let mut k = 0;
    while k + 1 < pts.len() {
        let next = (k + 1..pts.len())
            .rev()
            .find(|&m| m == k + 1 || segment_clear(world, fence, pts[k], pts[m], z, need))
            .unwrap_or(k + 1);
        route.push(Vec3::new(pts[next].0, pts[next].1, z));
        k = next;
    }
    route
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::daemon::safety::SafetyConfig;
    use swarmpilot_sitl::geometry::{Arena, Obstacle};

    const RULE: LandingRule = LandingRule {
        clearance: 1.5,
        search: 20.0,
        standoff: 0.9,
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

    /// Every leg of `route` from `from` keeps `room` metres from the obstacles.
    fn assert_legs_keep(world: &World, from: Vec3, route: &[Vec3], room: f32) {
        let mut a = from;
        for &b in route {
            for k in 0..=40 {
                let p = a + (b - a) * (k as f32 / 40.0);
                assert!(world.clearance_fast(p, 5.0) >= room - 1e-3, "{p:?}");
            }
            a = b;
        }
    }

    fn column_room(world: &World, p: Vec3) -> f32 {
        world.clearance_fast(Vec3::new(p.x, p.y, -0.01), 10.0)
    }

    #[test]
    fn a_drone_in_open_air_lands_where_it_is() {
        let (world, fence) = gap_world();
        assert_eq!(
            plan(&world, &fence, Vec3::new(20.0, 20.0, -8.0), &RULE, &[]),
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
        let Landing::Route(route) = plan(&world, &fence, from, &RULE, &[]) else {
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
        assert_legs_keep(&world, from, &route, PASS_CLEARANCE);
    }

    #[test]
    fn off_centre_in_the_gap_it_still_finds_the_way_out() {
        // 0.4 m from one wall, 0.8 m from the other: the raster anchored at the drone has
        // no cell on the centreline, so the drone's own line must count as passable.
        let (world, fence) = gap_world();
        let from = Vec3::new(51.0, 50.2, -8.0);
        let Landing::Route(route) = plan(&world, &fence, from, &RULE, &[]) else {
            panic!("no route from off-centre")
        };
        let end = *route.last().unwrap();
        assert!(column_room(&world, end) >= 1.5 && end.x > 55.0, "{route:?}");
        assert_legs_keep(&world, from, &route, MIN_PASS);
    }

    #[test]
    fn drones_do_not_share_a_landing_spot() {
        let (world, fence) = gap_world();
        let from = Vec3::new(51.0, 50.0, -8.0);
        let Landing::Route(first) = plan(&world, &fence, from, &RULE, &[]) else {
            panic!("no route")
        };
        let pad = *first.last().unwrap();
        let Landing::Route(second) = plan(&world, &fence, from, &RULE, &[pad]) else {
            panic!("no second route")
        };
        let other = *second.last().unwrap();
        assert!((other - pad).length() >= 1.5, "{pad:?} and {other:?}");
        // In open air too: not on top of a drone that came down below it.
        let open = Vec3::new(20.0, 20.0, -8.0);
        let Landing::Route(moved) = plan(&world, &fence, open, &RULE, &[open]) else {
            panic!("it would land on the other drone")
        };
        assert!((*moved.last().unwrap() - open).length() >= 1.5, "{moved:?}");
    }

    /// A 1 m wide corridor along north at east 50, from north 44 to 56, with end caps
    /// at either end or only the south one.
    fn corridor(both_ends: bool) -> World {
        let mut walls = vec![
            block(50.0, 48.0, 6.0, 1.5),
            block(50.0, 52.0, 6.0, 1.5),
            block(43.0, 50.0, 1.0, 3.5),
        ];
        if both_ends {
            walls.push(block(57.0, 50.0, 1.0, 3.5));
        }
        World::new(Arena::square(100.0), walls)
    }

    #[test]
    fn no_clear_column_within_reach_says_so() {
        let fence = Fence::new(&SafetyConfig::default(), &Arena::square(100.0));
        let from = Vec3::new(50.0, 50.0, -8.0);
        assert_eq!(
            plan(&corridor(true), &fence, from, &RULE, &[]),
            Landing::Nowhere
        );
        // The same corridor open at its north end: the way out is found, 6 m and more.
        let Landing::Route(r) = plan(&corridor(false), &fence, from, &RULE, &[]) else {
            panic!("open at one end, it must find the way out")
        };
        assert!(r.last().unwrap().x > 56.0, "{r:?}");
    }

    #[test]
    fn the_fence_counts_as_a_wall() {
        let (world, fence) = gap_world();
        let Landing::Route(route) = plan(&world, &fence, Vec3::new(0.5, 30.0, -8.0), &RULE, &[])
        else {
            panic!("a drone 0.5 m inside the fence must move in before landing")
        };
        assert!(route.last().unwrap().x >= 1.5, "{route:?}");
    }
}
