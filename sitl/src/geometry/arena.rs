//! The arena: a box on the ground with a flight band, in world NED.

use serde::{Deserialize, Serialize};

use crate::Vec3;

/// The longest side an arena may have (m): the feasibility raster has 0.5 m cells, so a
/// side of 2 km is 16 million of them, and more would exhaust a laptop's memory.
pub const MAX_SIDE: f32 = 2_000.0;
/// The highest ceiling (m above ground).
pub const MAX_CEILING: f32 = 1_000.0;

/// The flyable volume: `x` in `[0, size_x]` (north), `y` in `[0, size_y]` (east), altitude in
/// `[floor, ceiling]` metres above the ground.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Arena {
    /// Extent north (m).
    pub size_x: f32,
    /// Extent east (m).
    pub size_y: f32,
    /// Lowest allowed altitude (m above ground).
    pub floor: f32,
    /// Highest allowed altitude (m above ground).
    pub ceiling: f32,
}

impl Default for Arena {
    fn default() -> Self {
        Self {
            size_x: 100.0,
            size_y: 100.0,
            floor: 2.0,
            ceiling: 20.0,
        }
    }
}

impl Arena {
    /// An arena of the given horizontal size with the default 2-20 m flight band.
    pub fn square(size: f32) -> Self {
        Self {
            size_x: size,
            size_y: size,
            ..Self::default()
        }
    }

    /// Checks the numbers make a usable arena; the message names the offending field.
    pub fn validate(&self) -> Result<(), (&'static str, String)> {
        let fields = [
            ("size_x", self.size_x),
            ("size_y", self.size_y),
            ("floor", self.floor),
            ("ceiling", self.ceiling),
        ];
        for (name, v) in fields {
            if !v.is_finite() {
                return Err((name, format!("must be a finite number, got {v}")));
            }
        }
        for (name, v) in [("size_x", self.size_x), ("size_y", self.size_y)] {
            if !(10.0..=MAX_SIDE).contains(&v) {
                return Err((
                    name,
                    format!("must be 10-{MAX_SIDE} m (the arena's side), got {v}"),
                ));
            }
        }
        if self.ceiling > MAX_CEILING {
            return Err((
                "ceiling",
                format!("must be at most {MAX_CEILING} m, got {}", self.ceiling),
            ));
        }
        if self.floor < 0.0 {
            return Err(("floor", format!("must be >= 0 m, got {}", self.floor)));
        }
        if self.ceiling < self.floor + 1.0 {
            return Err((
                "ceiling",
                format!(
                    "must be at least 1 m above floor ({}), got {}",
                    self.floor, self.ceiling
                ),
            ));
        }
        Ok(())
    }

    /// Signed distance from `p` to the arena's boundary (positive inside) and the inward
    /// normal of the nearest face.
    pub fn inner_distance(&self, p: Vec3) -> (f32, Vec3) {
        let alt = -p.z;
        let faces = [
            (p.x, Vec3::X),
            (self.size_x - p.x, -Vec3::X),
            (p.y, Vec3::Y),
            (self.size_y - p.y, -Vec3::Y),
            (alt - self.floor, -Vec3::Z),
            (self.ceiling - alt, Vec3::Z),
        ];
        let mut best = faces[0];
        for f in &faces[1..] {
            if f.0 < best.0 {
                best = *f;
            }
        }
        best
    }

    /// Distance along a horizontal unit direction `(dx, dy)` from `(x, y)` to the arena wall.
    #[inline]
    pub fn wall_distance(&self, x: f32, y: f32, dx: f32, dy: f32) -> f32 {
        let tx = if dx > 1e-9 {
            (self.size_x - x) / dx
        } else if dx < -1e-9 {
            -x / dx
        } else {
            f32::INFINITY
        };
        let ty = if dy > 1e-9 {
            (self.size_y - y) / dy
        } else if dy < -1e-9 {
            -y / dy
        } else {
            f32::INFINITY
        };
        tx.min(ty).max(0.0)
    }

    /// The centre of the flight volume.
    pub fn centre(&self) -> Vec3 {
        Vec3::new(
            self.size_x / 2.0,
            self.size_y / 2.0,
            -(self.floor + self.ceiling) / 2.0,
        )
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn inner_distance_picks_nearest_face() {
        let a = Arena::default();
        let (d, n) = a.inner_distance(Vec3::new(50.0, 1.0, -10.0));
        assert!((d - 1.0).abs() < 1e-6);
        assert_eq!(n, Vec3::Y);
        let (d, n) = a.inner_distance(Vec3::new(50.0, 50.0, -2.5));
        assert!((d - 0.5).abs() < 1e-6);
        assert_eq!(n, -Vec3::Z, "near the floor the way in is up (negative z)");
        let (d, _) = a.inner_distance(Vec3::new(-1.0, 50.0, -10.0));
        assert!(d < 0.0);
    }

    #[test]
    fn wall_distance_along_axes_and_diagonal() {
        let a = Arena::square(100.0);
        assert!((a.wall_distance(10.0, 20.0, 1.0, 0.0) - 90.0).abs() < 1e-4);
        assert!((a.wall_distance(10.0, 20.0, 0.0, -1.0) - 20.0).abs() < 1e-4);
        let s = std::f32::consts::FRAC_1_SQRT_2;
        assert!((a.wall_distance(90.0, 50.0, s, s) - 10.0 / s).abs() < 1e-3);
    }

    #[test]
    fn validate_names_field() {
        let mut a = Arena {
            ceiling: 1.0,
            ..Arena::default()
        };
        assert_eq!(a.validate().unwrap_err().0, "ceiling");
        a = Arena {
            size_x: f32::NAN,
            ..Arena::default()
        };
        assert_eq!(a.validate().unwrap_err().0, "size_x");
    }
}
