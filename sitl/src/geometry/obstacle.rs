//! Obstacles: vertical cylinders and yawed boxes standing on the ground, with exact queries.

use parry3d::math::{Pose, Rot3};
use parry3d::shape::SharedShape;
use serde::{Deserialize, Serialize};

use crate::Vec3;

/// One obstacle, from the ground (altitude 0) up to `height` metres.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
#[serde(tag = "shape", rename_all = "lowercase", deny_unknown_fields)]
pub enum Obstacle {
    /// A vertical cylinder (tree, pole).
    Cylinder {
        /// Centre north (m).
        x: f32,
        /// Centre east (m).
        y: f32,
        /// Radius (m).
        radius: f32,
        /// Height above ground (m).
        height: f32,
    },
    /// A box (building, wall) rotated by `yaw` about the vertical.
    Box {
        /// Centre north (m).
        x: f32,
        /// Centre east (m).
        y: f32,
        /// Half extent along its own x axis (m).
        half_x: f32,
        /// Half extent along its own y axis (m).
        half_y: f32,
        /// Rotation from north towards east (radians).
        #[serde(default)]
        yaw: f32,
        /// Height above ground (m).
        height: f32,
    },
}

/// Signed distance from a point to an obstacle's surface and the outward normal there.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Proximity {
    /// Negative inside the obstacle.
    pub distance: f32,
    /// Unit vector pointing away from the obstacle, in world NED.
    pub normal: Vec3,
}

impl Obstacle {
    /// Horizontal centre `(x, y)`.
    #[inline]
    pub fn centre(&self) -> (f32, f32) {
        match *self {
            Obstacle::Cylinder { x, y, .. } | Obstacle::Box { x, y, .. } => (x, y),
        }
    }

    /// Height above ground of the top face.
    #[inline]
    pub fn height(&self) -> f32 {
        match *self {
            Obstacle::Cylinder { height, .. } | Obstacle::Box { height, .. } => height,
        }
    }

    /// Radius of the smallest vertical cylinder about the centre that holds the footprint.
    #[inline]
    pub fn bounding_radius(&self) -> f32 {
        match *self {
            Obstacle::Cylinder { radius, .. } => radius,
            Obstacle::Box { half_x, half_y, .. } => (half_x * half_x + half_y * half_y).sqrt(),
        }
    }

    /// Half extents `(north, east)` of the footprint's axis-aligned bounding box.
    #[inline]
    pub fn half_extents(&self) -> (f32, f32) {
        match *self {
            Obstacle::Cylinder { radius, .. } => (radius, radius),
            Obstacle::Box {
                half_x,
                half_y,
                yaw,
                ..
            } => {
                let (s, c) = yaw.sin_cos();
                let (s, c) = (s.abs(), c.abs());
                (c * half_x + s * half_y, s * half_x + c * half_y)
            }
        }
    }

    /// Checks dimensions; the error names the field.
    pub fn validate(&self) -> Result<(), (&'static str, String)> {
        let (x, y) = self.centre();
        let mut checks: Vec<(&'static str, f32, bool)> = vec![
            ("x", x, false),
            ("y", y, false),
            ("height", self.height(), true),
        ];
        match *self {
            Obstacle::Cylinder { radius, .. } => checks.push(("radius", radius, true)),
            Obstacle::Box {
                half_x,
                half_y,
                yaw,
                ..
            } => {
                checks.push(("half_x", half_x, true));
                checks.push(("half_y", half_y, true));
                checks.push(("yaw", yaw, false));
            }
        }
        for (name, v, positive) in checks {
            if !v.is_finite() {
                return Err((name, format!("must be a finite number, got {v}")));
            }
            if positive && v <= 0.0 {
                return Err((name, format!("must be > 0, got {v}")));
            }
        }
        Ok(())
    }

    /// Signed distance in the horizontal plane from `(px, py)` to the footprint, with the
    /// outward horizontal normal.
    #[inline]
    pub fn footprint_distance(&self, px: f32, py: f32) -> (f32, f32, f32) {
        let (s, c) = match *self {
            Obstacle::Box { yaw, .. } => yaw.sin_cos(),
            Obstacle::Cylinder { .. } => (0.0, 1.0),
        };
        self.footprint_distance_cs(px, py, c, s)
    }

    /// [`Self::footprint_distance`] with the yaw's cosine and sine precomputed.
    #[inline]
    pub fn footprint_distance_cs(&self, px: f32, py: f32, c: f32, s: f32) -> (f32, f32, f32) {
        match *self {
            Obstacle::Cylinder { x, y, radius, .. } => {
                let (dx, dy) = (px - x, py - y);
                let r = (dx * dx + dy * dy).sqrt();
                if r > 1e-9 {
                    (r - radius, dx / r, dy / r)
                } else {
                    (-radius, 1.0, 0.0)
                }
            }
            Obstacle::Box {
                x,
                y,
                half_x,
                half_y,
                ..
            } => {
                let (wx, wy) = (px - x, py - y);
                // World to box frame: rotate by -yaw.
                let (lx, ly) = (c * wx + s * wy, -s * wx + c * wy);
                let (qx, qy) = (lx.abs() - half_x, ly.abs() - half_y);
                let (nlx, nly, d) = if qx > 0.0 || qy > 0.0 {
                    let (ox, oy) = (qx.max(0.0), qy.max(0.0));
                    let d = (ox * ox + oy * oy).sqrt();
                    (ox * lx.signum() / d, oy * ly.signum() / d, d)
                } else if qx > qy {
                    (lx.signum(), 0.0, qx)
                } else {
                    (0.0, ly.signum(), qy)
                };
                // Box frame back to world: rotate by +yaw.
                (d, c * nlx - s * nly, s * nlx + c * nly)
            }
        }
    }

    /// Exact signed distance from a world point to the prism, with its outward normal.
    #[inline]
    pub fn proximity(&self, p: Vec3) -> Proximity {
        let (s, c) = match *self {
            Obstacle::Box { yaw, .. } => yaw.sin_cos(),
            Obstacle::Cylinder { .. } => (0.0, 1.0),
        };
        self.proximity_cs(p, c, s)
    }

    /// [`Self::proximity`] with the yaw's cosine and sine precomputed.
    #[inline]
    pub fn proximity_cs(&self, p: Vec3, c: f32, s: f32) -> Proximity {
        let (d2, nx, ny) = self.footprint_distance_cs(p.x, p.y, c, s);
        let above = -p.z - self.height();
        if above > 0.0 {
            if d2 > 0.0 {
                let d = (d2 * d2 + above * above).sqrt();
                Proximity {
                    distance: d,
                    normal: Vec3::new(nx * d2 / d, ny * d2 / d, -above / d),
                }
            } else {
                Proximity {
                    distance: above,
                    normal: -Vec3::Z,
                }
            }
        } else if d2 <= 0.0 && -above < -d2 {
            // Inside, and nearer the top face than any side.
            Proximity {
                distance: above,
                normal: -Vec3::Z,
            }
        } else {
            Proximity {
                distance: d2,
                normal: Vec3::new(nx, ny, 0.0),
            }
        }
    }

    /// Distance along the horizontal unit direction `(dx, dy)` from `(ox, oy)` at altitude `alt`
    /// to the obstacle, if it is hit within `max` metres. A ray starting inside hits at 0.
    #[inline]
    pub fn horizontal_hit(
        &self,
        ox: f32,
        oy: f32,
        alt: f32,
        dx: f32,
        dy: f32,
        max: f32,
    ) -> Option<f32> {
        if alt > self.height() || alt < 0.0 {
            return None;
        }
        match *self {
            Obstacle::Cylinder { x, y, radius, .. } => {
                let (cx, cy) = (x - ox, y - oy);
                let c = cx * cx + cy * cy - radius * radius;
                if c <= 0.0 {
                    return Some(0.0);
                }
                let b = cx * dx + cy * dy;
                if b <= 0.0 {
                    return None;
                }
                let disc = b * b - c;
                if disc < 0.0 {
                    return None;
                }
                let t = b - disc.sqrt();
                (t <= max).then_some(t)
            }
            Obstacle::Box {
                x,
                y,
                half_x,
                half_y,
                yaw,
                ..
            } => {
                let (s, c) = yaw.sin_cos();
                let (wx, wy) = (ox - x, oy - y);
                let (lx, ly) = (c * wx + s * wy, -s * wx + c * wy);
                let (ldx, ldy) = (c * dx + s * dy, -s * dx + c * dy);
                let mut t0 = 0.0f32;
                let mut t1 = max;
                for (o, d, h) in [(lx, ldx, half_x), (ly, ldy, half_y)] {
                    if d.abs() < 1e-9 {
                        if o.abs() > h {
                            return None;
                        }
                    } else {
                        let inv = 1.0 / d;
                        let (mut ta, mut tb) = ((-h - o) * inv, (h - o) * inv);
                        if ta > tb {
                            std::mem::swap(&mut ta, &mut tb);
                        }
                        t0 = t0.max(ta);
                        t1 = t1.min(tb);
                        if t0 > t1 {
                            return None;
                        }
                    }
                }
                Some(t0)
            }
        }
    }

    /// The parry3d shape and pose of this obstacle in world NED.
    pub fn parry_shape(&self) -> (SharedShape, Pose) {
        let h = self.height();
        match *self {
            Obstacle::Cylinder { x, y, radius, .. } => {
                // parry's cylinders stand along +Y; turn them to stand along Z.
                let rot = Rot3::from_rotation_x(std::f32::consts::FRAC_PI_2);
                (
                    SharedShape::cylinder(h / 2.0, radius),
                    Pose::from_parts(Vec3::new(x, y, -h / 2.0), rot),
                )
            }
            Obstacle::Box {
                x,
                y,
                half_x,
                half_y,
                yaw,
                ..
            } => {
                let rot = Rot3::from_rotation_z(yaw);
                (
                    SharedShape::cuboid(half_x, half_y, h / 2.0),
                    Pose::from_parts(Vec3::new(x, y, -h / 2.0), rot),
                )
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn cyl() -> Obstacle {
        Obstacle::Cylinder {
            x: 10.0,
            y: 10.0,
            radius: 1.0,
            height: 15.0,
        }
    }

    #[test]
    fn cylinder_distance_and_normal() {
        let p = cyl().proximity(Vec3::new(13.0, 10.0, -5.0));
        assert!((p.distance - 2.0).abs() < 1e-6);
        assert!((p.normal - Vec3::X).length() < 1e-6);
        // Above the top, directly over the centre.
        let p = cyl().proximity(Vec3::new(10.0, 10.0, -18.0));
        assert!((p.distance - 3.0).abs() < 1e-6);
        assert_eq!(p.normal, -Vec3::Z);
        // Inside.
        assert!(cyl().proximity(Vec3::new(10.5, 10.0, -5.0)).distance < 0.0);
    }

    #[test]
    fn yawed_box_distance() {
        let b = Obstacle::Box {
            x: 0.0,
            y: 0.0,
            half_x: 2.0,
            half_y: 1.0,
            yaw: std::f32::consts::FRAC_PI_2,
            height: 10.0,
        };
        // Rotated 90 degrees: its long side now runs east-west.
        let p = b.proximity(Vec3::new(3.0, 0.0, -5.0));
        assert!((p.distance - 2.0).abs() < 1e-5, "{p:?}");
        let p = b.proximity(Vec3::new(0.0, 3.0, -5.0));
        assert!((p.distance - 1.0).abs() < 1e-5, "{p:?}");
        assert!((p.normal - Vec3::Y).length() < 1e-5);
    }

    #[test]
    fn horizontal_rays() {
        let c = cyl();
        assert!((c.horizontal_hit(0.0, 10.0, 5.0, 1.0, 0.0, 20.0).unwrap() - 9.0).abs() < 1e-5);
        assert_eq!(
            c.horizontal_hit(0.0, 10.0, 5.0, -1.0, 0.0, 20.0),
            None,
            "behind"
        );
        assert_eq!(
            c.horizontal_hit(0.0, 10.0, 5.0, 1.0, 0.0, 8.0),
            None,
            "out of range"
        );
        assert_eq!(
            c.horizontal_hit(0.0, 10.0, 16.0, 1.0, 0.0, 20.0),
            None,
            "over the top"
        );
        let b = Obstacle::Box {
            x: 10.0,
            y: 0.0,
            half_x: 1.0,
            half_y: 1.0,
            yaw: 0.0,
            height: 10.0,
        };
        assert!((b.horizontal_hit(0.0, 0.0, 5.0, 1.0, 0.0, 20.0).unwrap() - 9.0).abs() < 1e-5);
        assert_eq!(b.horizontal_hit(0.0, 2.0, 5.0, 1.0, 0.0, 20.0), None);
    }

    #[test]
    fn validate_rejects_bad_numbers() {
        let bad = Obstacle::Cylinder {
            x: 0.0,
            y: 0.0,
            radius: -1.0,
            height: 3.0,
        };
        assert_eq!(bad.validate().unwrap_err().0, "radius");
        let bad = Obstacle::Box {
            x: f32::NAN,
            y: 0.0,
            half_x: 1.0,
            half_y: 1.0,
            yaw: 0.0,
            height: 3.0,
        };
        assert_eq!(bad.validate().unwrap_err().0, "x");
    }
}
