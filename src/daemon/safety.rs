//! The safety layer between the policy and the wire: speed clamps, a geofence, a separation
//! shield between drones and against obstacles. Every intervention is counted.

use serde::Serialize;
use swarmpilot_sitl::Vec3;
use swarmpilot_sitl::dynamics::clamp_hv;
use swarmpilot_sitl::geometry::{Arena, World};

use super::config::SafetyConfig;

/// Airframe radius assumed for the drones (m), as in the simulator.
pub const DRONE_RADIUS: f32 = 0.3;
/// How long a new setpoint takes to bite (s): the control tick, telemetry age, the
/// autopilot's velocity response (about 0.3 s) and its latency. The shields judge from
/// where the drone will be by then, at its current velocity, so momentum is accounted for.
pub const LAG_S: f32 = 0.5;

/// Counts of what the safety layer changed or withheld.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize)]
pub struct Interventions {
    /// The policy's output was NaN or infinite and was repaired to zero.
    pub non_finite: u32,
    /// A speed limit cut the setpoint.
    pub speed_clamp: u32,
    /// The geofence bent the setpoint.
    pub geofence: u32,
    /// Another drone (or a stale one's inflated ball) bent the setpoint.
    pub separation: u32,
    /// An obstacle bent the setpoint.
    pub obstacle: u32,
    /// No setpoint: the policy output was late or missing.
    pub policy_stale: u32,
    /// No setpoint: the vehicle's telemetry was stale.
    pub telemetry_stale: u32,
}

impl Interventions {
    /// Sum of every count.
    pub fn total(&self) -> u32 {
        self.non_finite
            + self.speed_clamp
            + self.geofence
            + self.separation
            + self.obstacle
            + self.policy_stale
            + self.telemetry_stale
    }

    /// Adds `o`.
    pub fn add(&mut self, o: &Interventions) {
        self.non_finite += o.non_finite;
        self.speed_clamp += o.speed_clamp;
        self.geofence += o.geofence;
        self.separation += o.separation;
        self.obstacle += o.obstacle;
        self.policy_stale += o.policy_stale;
        self.telemetry_stale += o.telemetry_stale;
    }
}

/// Another drone as the shield sees it.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Neighbour {
    /// Position (shared frame).
    pub pos: Vec3,
    /// Velocity (zero for static ones).
    pub vel: Vec3,
    /// Keep this far from its centre (m).
    pub keep_out: f32,
    /// Whether it is also shielded (then each takes half of a correction).
    pub cooperative: bool,
}

/// The horizontal fence: a convex polygon with inward edge normals, and an altitude band.
#[derive(Clone, Debug, PartialEq)]
pub struct Fence {
    /// `(point on edge, inward unit normal)` per edge.
    edges: Vec<(Vec3, Vec3)>,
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
        let edges = (0..poly.len())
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

    /// Limits `v` so that `p + v * h` stays `margin` inside; true when it changed.
    fn limit(&self, p: Vec3, v: &mut Vec3, h: f32) -> bool {
        let mut changed = false;
        let flat = Vec3::new(p.x, p.y, 0.0);
        for (a, n) in &self.edges {
            let d = (flat - *a).dot(*n) - self.margin;
            // Allowed speed toward the edge; negative = must move back in.
            let allowed = d / h;
            let toward = -v.dot(*n);
            if toward > allowed {
                *v += *n * (toward - allowed);
                changed = true;
            }
        }
        let alt = -p.z;
        let up = -v.z;
        let (lo, hi) = (self.alt_min + self.margin, self.alt_max - self.margin);
        if alt + up * h < lo {
            v.z = -((lo - alt) / h);
            changed = true;
        } else if alt + up * h > hi {
            v.z = -((hi - alt) / h);
            changed = true;
        }
        changed
    }
}

/// The shield for one swarm.
#[derive(Clone, Debug)]
pub struct Shield {
    cfg: SafetyConfig,
    /// The geofence.
    pub fence: Fence,
}

impl Shield {
    /// Bends `v` so it does not close on the nearest obstacle surface (now, and at the
    /// predicted point) faster than the horizon allows; true when it changed.
    fn obstacles(&self, p: Vec3, v: &mut Vec3, world: &World) -> bool {
        let h = self.cfg.horizon_s;
        let keep = DRONE_RADIUS + self.cfg.obstacle_margin;
        let reach = keep + v.length() * h;
        let mut changed = false;
        if let Some((_, prox)) = world.obstacle_contact(p, reach) {
            let approach = -v.dot(prox.normal);
            let allowed = (prox.distance - keep) / h;
            if approach > allowed {
                *v += prox.normal * (approach - allowed);
                changed = true;
            }
        }
        // A second surface may lie ahead that is not the nearest now (a corner, a gap).
        let ahead = p + *v * h;
        if let Some((_, prox)) = world.obstacle_contact(ahead, keep)
            && prox.distance < keep
        {
            *v += prox.normal * ((keep - prox.distance) / h);
            changed = true;
        }
        changed
    }

    /// A shield with `cfg` in `arena`.
    pub fn new(cfg: SafetyConfig, arena: &Arena) -> Self {
        Self {
            fence: Fence::new(&cfg, arena),
            cfg,
        }
    }

    /// Makes the velocity setpoint `v` safe for a drone at `p` flying at `v_now`: bounded,
    /// inside the fence, not closing on `others` or obstacles faster than the horizon allows,
    /// judged from where the drone will be when the setpoint bites. Never returns a
    /// non-finite vector.
    pub fn filter(
        &self,
        p: Vec3,
        v_now: Vec3,
        v: Vec3,
        others: &[Neighbour],
        world: &World,
        count: &mut Interventions,
    ) -> Vec3 {
        let c = &self.cfg;
        let h = c.horizon_s;
        let mut v = if v.is_finite() {
            v
        } else {
            count.non_finite += 1;
            Vec3::ZERO
        };
        let clamped = clamp_hv(v, c.max_speed_h, c.max_speed_v);
        if (clamped - v).length() > 1e-4 {
            count.speed_clamp += 1;
        }
        v = clamped;
        let v_now = if v_now.is_finite() { v_now } else { Vec3::ZERO };
        let p = p + v_now * LAG_S;
        // Drones: never close faster than the remaining gap over the horizon allows.
        let mut sep = false;
        for o in others {
            let rel = (o.pos + o.vel * LAG_S) - p;
            let dist = rel.length();
            if dist < 1e-3 || dist > o.keep_out + (c.max_speed_h * 2.0) * h {
                continue;
            }
            let n = rel / dist;
            let allowed = (dist - o.keep_out) / h;
            // A shielded neighbour limits its own approach the same way, so each takes half
            // the allowance and neither relies on the other's (one tick old) velocity.
            // Anyone else is assumed to keep its velocity.
            let (closing, allowed) = if o.cooperative {
                (v.dot(n), allowed * 0.5)
            } else {
                (v.dot(n) - o.vel.dot(n), allowed)
            };
            if closing > allowed {
                v -= n * (closing - allowed);
                sep = true;
            }
        }
        count.separation += u32::from(sep);
        // The fence, then obstacles, alternated until neither bends the setpoint: a drone
        // pinned between a wall and the fence gets a setpoint that respects both where
        // possible, and the physical obstacles have the last word where not.
        let (mut fenced, mut obst) = (false, false);
        for _ in 0..3 {
            let f = self.fence.limit(p, &mut v, h);
            let o = self.obstacles(p, &mut v, world);
            fenced |= f;
            obst |= o;
            if !o {
                break;
            }
        }
        count.geofence += u32::from(fenced);
        count.obstacle += u32::from(obst);
        // Corrections may add speed; the limits still hold.
        v = clamp_hv(v, c.max_speed_h, c.max_speed_v);
        if v.is_finite() { v } else { Vec3::ZERO }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use swarmpilot_sitl::geometry::Obstacle;

    fn shield() -> Shield {
        Shield::new(SafetyConfig::default(), &Arena::square(100.0))
    }

    fn empty() -> World {
        World::new(Arena::square(100.0), Vec::new())
    }

    /// A multirotor as the SITL flies one: the setpoint bites after one 0.1 s tick and
    /// the velocity follows it with a 0.3 s time constant.
    struct Lagged {
        p: Vec3,
        v: Vec3,
        pending: Vec3,
    }

    impl Lagged {
        fn new(p: Vec3) -> Self {
            Self {
                p,
                v: Vec3::ZERO,
                pending: Vec3::ZERO,
            }
        }

        fn step(&mut self, cmd: Vec3) {
            let target = std::mem::replace(&mut self.pending, cmd);
            for _ in 0..10 {
                self.v += (target - self.v) * (0.01 / 0.3);
                self.p += self.v * 0.01;
            }
        }
    }

    #[test]
    fn clamps_speed_and_repairs_nan() {
        let s = shield();
        let mut c = Interventions::default();
        let p = Vec3::new(50.0, 50.0, -10.0);
        let v = s.filter(
            p,
            Vec3::ZERO,
            Vec3::new(30.0, 0.0, 9.0),
            &[],
            &empty(),
            &mut c,
        );
        assert!((v.x - 5.0).abs() < 1e-4 && (v.z - 2.0).abs() < 1e-4);
        let v = s.filter(
            p,
            Vec3::ZERO,
            Vec3::new(f32::NAN, 0.0, 0.0),
            &[],
            &empty(),
            &mut c,
        );
        assert_eq!(v, Vec3::ZERO);
        assert_eq!((c.speed_clamp, c.non_finite), (1, 1));
    }

    #[test]
    fn two_drones_head_on_never_lose_separation() {
        let s = shield();
        let w = empty();
        let mut c = Interventions::default();
        let mut a = Lagged::new(Vec3::new(40.0, 50.0, -10.0));
        let mut b = Lagged::new(Vec3::new(60.0, 50.0, -10.0));
        let mut min = f32::MAX;
        for _ in 0..200 {
            let na = [Neighbour {
                pos: b.p,
                vel: b.v,
                keep_out: 1.5,
                cooperative: true,
            }];
            let nb = [Neighbour {
                pos: a.p,
                vel: a.v,
                keep_out: 1.5,
                cooperative: true,
            }];
            let va = s.filter(a.p, a.v, Vec3::new(5.0, 0.0, 0.0), &na, &w, &mut c);
            let vb = s.filter(b.p, b.v, Vec3::new(-5.0, 0.0, 0.0), &nb, &w, &mut c);
            a.step(va);
            b.step(vb);
            min = min.min(a.p.distance(b.p));
        }
        assert!(min >= 1.5 - 0.1, "separation fell to {min}");
        assert!(c.separation > 0);
    }

    #[test]
    fn stops_short_of_obstacles_and_the_fence_despite_momentum() {
        let s = shield();
        let w = World::new(
            Arena::square(100.0),
            vec![
                Obstacle::Cylinder {
                    x: 60.0,
                    y: 50.0,
                    radius: 2.0,
                    height: 30.0,
                },
                Obstacle::Box {
                    x: 50.0,
                    y: 80.0,
                    half_x: 10.0,
                    half_y: 3.0,
                    yaw: 0.4,
                    height: 30.0,
                },
            ],
        );
        let mut c = Interventions::default();
        // At full speed straight at a cylinder, and diagonally at a rotated box.
        for (start, dir) in [
            (Vec3::new(40.0, 50.0, -10.0), Vec3::new(5.0, 0.0, 0.0)),
            (Vec3::new(35.0, 60.0, -10.0), Vec3::new(2.0, 4.5, 0.0)),
        ] {
            let mut d = Lagged::new(start);
            let mut min_clear = f32::MAX;
            for _ in 0..300 {
                let v = s.filter(d.p, d.v, dir, &[], &w, &mut c);
                d.step(v);
                min_clear = min_clear.min(w.clearance_fast(d.p, 50.0));
            }
            assert!(
                min_clear >= DRONE_RADIUS + 0.3,
                "came within {min_clear} m of a surface"
            );
        }
        assert!(c.obstacle > 0);
        let mut q = Lagged::new(Vec3::new(90.0, 50.0, -10.0));
        for _ in 0..300 {
            let v = s.filter(q.p, q.v, Vec3::new(5.0, 0.0, 2.0), &[], &w, &mut c);
            q.step(v);
        }
        assert!(
            q.p.x <= 100.0 - 0.9 && -q.p.z >= s.fence.alt_min + 0.9,
            "{}",
            q.p
        );
        assert!(s.fence.contains(q.p));
        assert!(c.geofence > 0);
    }
}
