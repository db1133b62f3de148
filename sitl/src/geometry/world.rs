//! The world: arena + obstacles, with a grid fast path and a parry3d BVH for general queries.

use parry3d::bounding_volume::Aabb;
use parry3d::math::Pose;
use parry3d::partitioning::{Bvh, BvhBuildStrategy};
use parry3d::query::Ray;
use parry3d::shape::{Ball, SharedShape};

use super::{Arena, Grid, Obstacle, Proximity, RangeSensor};
use crate::Vec3;

/// Broad-phase cell size: the scene grid's 5 m, which keeps a bucket to about one obstacle.
const GRID_CELL: f32 = 5.0;

/// Immutable geometry of one scene. Built once per scene; every query takes `&self`.
#[derive(Clone)]
pub struct World {
    arena: Arena,
    obstacles: Vec<Obstacle>,
    grid: Grid,
    bvh: Bvh,
    shapes: Vec<(SharedShape, Pose)>,
    /// `(cos, sin)` of each obstacle's yaw (boxes; `(1, 0)` for cylinders), precomputed for
    /// the scan's hot loop.
    yaw: Vec<(f32, f32)>,
    max_height: f32,
}

impl std::fmt::Debug for World {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("World")
            .field("arena", &self.arena)
            .field("obstacles", &self.obstacles.len())
            .finish()
    }
}

impl World {
    /// The first obstacle with which `obstacles` would fill the world's grid past
    /// [`super::MAX_GRID_ENTRIES`], and the cells it covers: a world to refuse.
    pub fn overfull(arena: &Arena, obstacles: &[Obstacle]) -> Option<(usize, usize)> {
        Grid::first_past_bound(obstacles, arena.size_x, arena.size_y, GRID_CELL)
    }

    /// Builds the grid and the BVH over `obstacles` (within [`World::overfull`]'s bound).
    pub fn new(arena: Arena, obstacles: Vec<Obstacle>) -> Self {
        let grid = Grid::build(&obstacles, arena.size_x, arena.size_y, GRID_CELL);
        let shapes: Vec<(SharedShape, Pose)> =
            obstacles.iter().map(Obstacle::parry_shape).collect();
        let aabbs: Vec<Aabb> = shapes.iter().map(|(s, p)| s.compute_aabb(p)).collect();
        let bvh = Bvh::from_leaves(BvhBuildStrategy::Binned, &aabbs);
        let max_height = obstacles.iter().map(Obstacle::height).fold(0.0, f32::max);
        let yaw = obstacles
            .iter()
            .map(|o| match o {
                Obstacle::Box { yaw, .. } => {
                    let (s, c) = yaw.sin_cos();
                    (c, s)
                }
                Obstacle::Cylinder { .. } => (1.0, 0.0),
            })
            .collect();
        Self {
            arena,
            obstacles,
            grid,
            bvh,
            shapes,
            yaw,
            max_height,
        }
    }

    /// The box the world is bounded by.
    pub fn arena(&self) -> &Arena {
        &self.arena
    }

    /// The obstacles, in the order indices refer to.
    pub fn obstacles(&self) -> &[Obstacle] {
        &self.obstacles
    }

    /// Fills `out[k]` with the range along ray `k` of `sensor` from `p` (hot path, exact for
    /// prisms). Readings are capped at the sensor's maximum range.
    pub fn scan(&self, sensor: &RangeSensor, p: Vec3, out: &mut [f32]) {
        let k_rays = sensor.rays();
        let out = &mut out[..k_rays];
        let r = sensor.max_range();
        let (x, y, alt) = (p.x, p.y, -p.z);
        if sensor.sees_walls() {
            for (k, o) in out.iter_mut().enumerate() {
                let (dx, dy) = sensor.dir(k);
                *o = self.arena.wall_distance(x, y, dx, dy).min(r);
            }
        } else {
            out.fill(r);
        }
        // The lowest top that still echoes: anything rising above it is in the airframe's way.
        let alt = alt - sensor.band();
        if alt > self.max_height {
            return;
        }
        let (dxs, dys) = sensor.dirs_soa();
        let (dxs, dys) = (&dxs[..k_rays], &dys[..k_rays]);
        self.grid.for_each_near(x - r, y - r, x + r, y + r, |i| {
            let o = &self.obstacles[i];
            if alt > o.height() {
                return;
            }
            let (cx, cy) = o.centre();
            let (rx, ry) = (cx - x, cy - y);
            let br = o.bounding_radius();
            let d2 = rx * rx + ry * ry;
            if d2 > (r + br) * (r + br) {
                return;
            }
            // Ray k meets the bounding circle iff b > 0 and b^2 >= |c|^2 - br^2, where b is
            // the projection of the centre on the ray. For a cylinder that circle is the
            // obstacle, so the hit distance follows directly; the loop is branch-free so it
            // vectorises over rays.
            let c0 = d2 - br * br;
            match o {
                Obstacle::Cylinder { .. } if c0 > 0.0 => {
                    for ((o, &dx), &dy) in out.iter_mut().zip(dxs).zip(dys) {
                        let b = rx * dx + ry * dy;
                        let disc = b * b - c0;
                        let t = b - disc.max(0.0).sqrt();
                        let t = if b > 0.0 && disc >= 0.0 {
                            t
                        } else {
                            f32::INFINITY
                        };
                        *o = o.min(t);
                    }
                }
                Obstacle::Cylinder { .. } => out.fill(0.0),
                &Obstacle::Box { half_x, half_y, .. } => {
                    // Slab test in the box frame for every ray, branch-free.
                    let (c, s) = self.yaw[i];
                    let (lx, ly) = (-(c * rx + s * ry), -(-s * rx + c * ry));
                    for ((o, &dx), &dy) in out.iter_mut().zip(dxs).zip(dys) {
                        let (ix, iy) = (1.0 / (c * dx + s * dy), 1.0 / (-s * dx + c * dy));
                        let (ax, bx) = ((-half_x - lx) * ix, (half_x - lx) * ix);
                        let (ay, by) = ((-half_y - ly) * iy, (half_y - ly) * iy);
                        let near = ax.min(bx).max(ay.min(by));
                        let far = ax.max(bx).min(ay.max(by));
                        let t = if near <= far && far >= 0.0 {
                            near.max(0.0)
                        } else {
                            f32::INFINITY
                        };
                        *o = o.min(t);
                    }
                }
            }
        });
    }

    /// The deepest contact of a sphere of `radius` at `p` with any obstacle, if it touches
    /// one (`distance < radius`); `distance` is that of the centre to the surface.
    pub fn obstacle_contact(&self, p: Vec3, radius: f32) -> Option<(usize, Proximity)> {
        let mut best: Option<(usize, Proximity)> = None;
        self.for_each_within(p, radius, |i, prox| {
            if best.is_none_or(|(_, b)| prox.distance < b.distance) {
                best = Some((i, prox));
            }
        });
        best
    }

    /// Calls `f(index, proximity)` for every obstacle whose surface lies within `radius` of
    /// `p` (`distance < radius`, negative inside), in no particular order.
    pub fn for_each_within(&self, p: Vec3, radius: f32, mut f: impl FnMut(usize, Proximity)) {
        if -p.z - radius > self.max_height {
            return;
        }
        self.grid.for_each_near(
            p.x - radius,
            p.y - radius,
            p.x + radius,
            p.y + radius,
            |i| {
                let o = &self.obstacles[i];
                let (cx, cy) = o.centre();
                let reach = o.bounding_radius() + radius;
                if (cx - p.x).powi(2) + (cy - p.y).powi(2) >= reach * reach {
                    return;
                }
                let (c, s) = self.yaw[i];
                let prox = o.proximity_cs(p, c, s);
                if prox.distance < radius {
                    f(i, prox);
                }
            },
        );
    }

    /// Exact distance from `p` to the nearest obstacle surface (0 inside), searching the grid
    /// out to `max` metres; returns `max` when nothing is nearer.
    pub fn clearance_fast(&self, p: Vec3, max: f32) -> f32 {
        let mut best = max;
        self.grid
            .for_each_near(p.x - max, p.y - max, p.x + max, p.y + max, |i| {
                let (c, s) = self.yaw[i];
                best = best.min(self.obstacles[i].proximity_cs(p, c, s).distance.max(0.0));
            });
        best
    }

    /// parry3d: first obstacle hit by a ray in any direction (`dir` need not be unit; the
    /// result is in units of `dir`), within `max`.
    pub fn cast_ray(&self, origin: Vec3, dir: Vec3, max: f32) -> Option<(usize, f32)> {
        let ray = Ray::new(origin, dir);
        self.bvh
            .cast_ray(&ray, max, |i, best| {
                let (s, pose) = &self.shapes[i as usize];
                s.cast_ray(pose, &ray, best, true)
            })
            .map(|(i, t)| (i as usize, t))
    }

    /// parry3d: the nearest obstacle to `p` within `max` and the distance to it (0 inside).
    pub fn nearest_obstacle(&self, p: Vec3, max: f32) -> Option<(usize, f32)> {
        self.bvh
            .project_point(p, max, |i, _| {
                let (s, pose) = &self.shapes[i as usize];
                Some(s.project_point(pose, p, true))
            })
            .map(|(i, (d, _))| (i as usize, d))
    }

    /// parry3d: whether a sphere of `radius` at `p` intersects any obstacle.
    pub fn sphere_intersects(&self, p: Vec3, radius: f32) -> bool {
        let ball = Ball::new(radius);
        let pose = Pose::from_translation(p);
        let aabb = Aabb::new(p - Vec3::splat(radius), p + Vec3::splat(radius));
        self.bvh.intersect_aabb(&aabb).any(|i| {
            let (s, sp) = &self.shapes[i as usize];
            parry3d::query::intersection_test(&pose, &ball, sp, s.as_ref())
                .is_ok_and(|r| r.intersecting)
        })
    }

    /// Whether a sphere at `p` lies fully inside the arena's flight volume.
    pub fn in_bounds(&self, p: Vec3, radius: f32) -> bool {
        self.arena.inner_distance(p).0 >= radius
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::rng;
    use rand::Rng;

    fn random_world(seed: u64) -> World {
        let mut r = rng::stream(seed, 0);
        let obs = (0..60)
            .map(|i| {
                let (x, y) = (r.random_range(5.0..95.0), r.random_range(5.0..95.0));
                let height = r.random_range(3.0..25.0);
                if i % 2 == 0 {
                    Obstacle::Cylinder {
                        x,
                        y,
                        radius: r.random_range(0.3..2.0),
                        height,
                    }
                } else {
                    Obstacle::Box {
                        x,
                        y,
                        half_x: r.random_range(0.2..4.0),
                        half_y: r.random_range(0.2..4.0),
                        yaw: r.random_range(-3.2..3.2),
                        height,
                    }
                }
            })
            .collect();
        World::new(Arena::default(), obs)
    }

    /// The fast exact scan agrees with parry3d's ray casts on random worlds and points.
    #[test]
    fn scan_matches_parry_ray_casts() {
        let sensor = RangeSensor::new(32, 12.0, false);
        let mut out = vec![0.0; 32];
        let mut checked = 0;
        let mut worst = 0.0f32;
        let mut loose = 0;
        for seed in 0..10 {
            let w = random_world(seed);
            let mut r = rng::stream(seed, 1);
            for _ in 0..200 {
                let p = Vec3::new(
                    r.random_range(0.0..100.0),
                    r.random_range(0.0..100.0),
                    -r.random_range(2.0..20.0),
                );
                // The rays see what a ray `band` lower would: the obstacles are prisms.
                let low = p + Vec3::new(0.0, 0.0, sensor.band());
                if w.sphere_intersects(p, 0.01) || w.sphere_intersects(low, 0.01) {
                    continue;
                }
                w.scan(&sensor, p, &mut out);
                for (k, &got) in out.iter().enumerate() {
                    let (dx, dy) = sensor.dir(k);
                    // Brute force over every obstacle: checks the grid and the angular culling.
                    let brute = w
                        .obstacles()
                        .iter()
                        .filter_map(|o| o.horizontal_hit(low.x, low.y, -low.z, dx, dy, 12.0))
                        .fold(12.0f32, f32::min);
                    assert!(
                        (got - brute).abs() < 1e-5,
                        "seed {seed} p {p:?} ray {k}: fast {got} brute {brute}"
                    );
                    let want = w
                        .cast_ray(low, Vec3::new(dx, dy, 0.0), 12.0)
                        .map_or(12.0, |h| h.1);
                    // parry casts rays on cylinders by GJK, which stops a fraction of a
                    // millimetre off the surface: at grazing incidence that is millimetres
                    // along the ray. The closed form is exact, so allow that and count it.
                    let err = (got - want).abs();
                    assert!(
                        err < 5e-2,
                        "seed {seed} p {p:?} ray {k}: fast {got} parry {want}"
                    );
                    if err > 1e-3 {
                        loose += 1;
                    }
                    worst = worst.max(err);
                    checked += 1;
                }
            }
        }
        assert!(checked > 50_000);
        assert!(
            loose * 200 < checked,
            "{loose} of {checked} rays differ by over 1 mm"
        );
        eprintln!(
            "largest fast-vs-parry range difference: {worst} m over {checked} rays, {loose} over 1 mm"
        );
    }

    /// Fast contact and clearance agree with parry3d's intersection and projection.
    #[test]
    fn contacts_and_clearance_match_parry() {
        for seed in 0..10 {
            let w = random_world(seed);
            let mut r = rng::stream(seed, 2);
            for _ in 0..500 {
                let p = Vec3::new(
                    r.random_range(0.0..100.0),
                    r.random_range(0.0..100.0),
                    -r.random_range(0.5..28.0),
                );
                let rad = r.random_range(0.1..1.5);
                let fast = w.obstacle_contact(p, rad).is_some();
                let parry = w.sphere_intersects(p, rad);
                let clear = w.clearance_fast(p, 30.0);
                // Within a hair of touching, the two may round differently.
                if (clear - rad).abs() > 1e-3 {
                    assert_eq!(fast, parry, "seed {seed} p {p:?} r {rad} clearance {clear}");
                }
                let want = w.nearest_obstacle(p, 30.0).map_or(30.0, |h| h.1);
                assert!(
                    (clear - want).abs() < 2e-3,
                    "clearance fast {clear} parry {want}"
                );
            }
        }
    }

    /// A top within the band below the drone echoes like a trunk; one deeper does not, and
    /// neither does anything with a band of zero (contract v1's rays).
    #[test]
    fn tops_within_the_band_below_echo() {
        let tree = |height| Obstacle::Cylinder {
            x: 55.0,
            y: 50.0,
            radius: 1.0,
            height,
        };
        let s = RangeSensor::new(4, 10.0, false);
        assert_eq!(s.band(), crate::geometry::DEFAULT_BAND);
        let at = Vec3::new(50.0, 50.0, -10.0);
        let mut out = [0.0; 4];
        for (height, band, echo) in [
            (10.5, 0.9, true),
            (9.5, 0.9, true),
            (9.0, 0.9, false),
            (9.5, 0.0, false),
            (10.1, 0.0, true),
        ] {
            let w = World::new(Arena::default(), vec![tree(height)]);
            w.scan(&s.clone().with_band(band), at, &mut out);
            // Ray 0 points north, 4 m to the trunk's face.
            let want = if echo { 4.0 } else { 10.0 };
            assert!(
                (out[0] - want).abs() < 1e-4,
                "top {height} m, band {band}: {out:?}"
            );
        }
    }

    #[test]
    fn walls_are_seen_when_enabled() {
        let w = World::new(Arena::default(), vec![]);
        let s = RangeSensor::new(4, 10.0, true);
        let mut out = [0.0; 4];
        w.scan(&s, Vec3::new(3.0, 50.0, -5.0), &mut out);
        // Ray 2 points south, 3 m from the wall at x = 0.
        assert!((out[2] - 3.0).abs() < 1e-4, "{out:?}");
        assert_eq!(out[0], 10.0);
    }
}
