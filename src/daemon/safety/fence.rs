//! The geofence: a convex horizontal polygon and an altitude band, kept with the same
//! braking rule as obstacles.

use swarmpilot_sitl::Vec3;
use swarmpilot_sitl::geometry::Arena;

use super::Brake;
use super::SafetyConfig;

/// The horizontal fence: a convex polygon with inward edge normals, and an altitude band.
#[derive(Clone, Debug, PartialEq)]
pub struct Fence {
    /// `(point on edge, inward unit normal)` per edge.
    pub(super) edges: Vec<(Vec3, Vec3)>,
    /// Lowest altitude (m, positive up).
    pub alt_min: f32,
    /// Highest altitude (m).
    pub alt_max: f32,
    /// Keep this far inside (m).
    pub margin: f32,
}

impl Fence {
    /// The fence from the configuration, or the arena box when no polygon is given.
    pub fn new(cfg: &SafetyConfig, arena: &Arena) -> Self {
        let g = &cfg.geofence;
        let poly: Vec<[f32; 2]> = if g.polygon.is_empty() {
            vec![
                [0.0, 0.0],
                [arena.size_x, 0.0],
                [arena.size_x, arena.size_y],
                [0.0, arena.size_y],
            ]
        } else {
            g.polygon.clone()
        };
        // Orientation: positive signed area = counter-clockwise in (north, east).
        let area: f32 = (0..poly.len())
            .map(|i| {
                let (a, b) = (poly[i], poly[(i + 1) % poly.len()]);
                a[0] * b[1] - b[0] * a[1]
            })
            .sum();
        // A repeated vertex (a polygon closed by repeating its first) is no edge.
        let edges = (0..poly.len())
            .filter(|&i| poly[i] != poly[(i + 1) % poly.len()])
            .map(|i| {
                let (a, b) = (poly[i], poly[(i + 1) % poly.len()]);
                let d = Vec3::new(b[0] - a[0], b[1] - a[1], 0.0).normalize_or_zero();
                // Left normal for counter-clockwise polygons points inside.
                let n = if area > 0.0 {
                    Vec3::new(-d.y, d.x, 0.0)
                } else {
                    Vec3::new(d.y, -d.x, 0.0)
                };
                (Vec3::new(a[0], a[1], 0.0), n)
            })
            .collect();
        Self {
            edges,
            alt_min: g.alt_min.unwrap_or(arena.floor),
            alt_max: g.alt_max.unwrap_or(arena.ceiling),
            margin: g.margin,
        }
    }

    /// Whether `p` lies inside the fence (margins not applied).
    pub fn contains(&self, p: Vec3) -> bool {
        let alt = -p.z;
        alt >= self.alt_min
            && alt <= self.alt_max
            && self
                .edges
                .iter()
                .all(|(a, n)| (Vec3::new(p.x, p.y, 0.0) - *a).dot(*n) >= 0.0)
    }

    /// Horizontal distance from `p` to the nearest edge, inside positive (margins not
    /// applied).
    pub fn inset(&self, p: Vec3) -> f32 {
        let flat = Vec3::new(p.x, p.y, 0.0);
        self.edges
            .iter()
            .map(|(a, n)| (flat - *a).dot(*n))
            .fold(f32::INFINITY, f32::min)
    }

    /// Distance (m) along the horizontal unit direction `dir` (north, east) from `p` to the
    /// first edge of this fence moved `inward` metres in, as a range ray reads a wall
    /// standing there: 0 toward an edge `p` is already past, infinite where none lies ahead.
    pub fn ray_distance(&self, p: Vec3, dir: (f32, f32), inward: f32) -> f32 {
        let flat = Vec3::new(p.x, p.y, 0.0);
        // Convex: the ray leaves through the nearest of the edges it heads out across.
        self.edges
            .iter()
            .filter_map(|(a, n)| {
                let outward = -(dir.0 * n.x + dir.1 * n.y);
                (outward > 1e-6).then(|| (((flat - *a).dot(*n) - inward) / outward).max(0.0))
            })
            .fold(f32::INFINITY, f32::min)
    }

    /// Limits `v` so that a drone at `p` can always stop `margin` inside (see [`Brake`]);
    /// true when it changed.
    pub(super) fn limit(&self, p: Vec3, v_now: Vec3, v: &mut Vec3, brake: &Brake) -> bool {
        let mut changed = false;
        let flat = Vec3::new(p.x, p.y, 0.0);
        for (a, n) in &self.edges {
            let gap = (flat - *a).dot(*n) - self.margin;
            changed |= brake.limit(v, v_now, *n, gap);
        }
        let alt = -p.z;
        changed |= brake.limit(v, v_now, Vec3::NEG_Z, alt - (self.alt_min + self.margin));
        changed |= brake.limit(v, v_now, Vec3::Z, (self.alt_max - self.margin) - alt);
        changed
    }
}
