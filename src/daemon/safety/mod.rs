//! The safety layer between the policy and the wire: speed clamps, a geofence, a separation
//! shield between drones and against obstacles. Every intervention is counted.

use serde::Serialize;
use swarmpilot_sitl::Vec3;
use swarmpilot_sitl::dynamics::clamp_hv;
use swarmpilot_sitl::geometry::{Arena, RangeSensor, World};
use swarmpilot_sitl::rules::{Brake, DRONE_RADIUS, ROUNDING, Separation};

mod fence;
pub mod landing;
mod settings;
pub use fence::Fence;
pub use settings::{Geofence, SafetyConfig};

/// How long a new setpoint takes to bite (s): the control tick, telemetry age, the
/// autopilot's velocity response (about 0.3 s) and its latency. The drone-drone shield
/// judges from where both drones will be by then, at their current velocities.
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

    /// Each kind's name and count, in a fixed order.
    pub fn by_kind(&self) -> [(&'static str, u32); 7] {
        [
            ("separation", self.separation),
            ("obstacle", self.obstacle),
            ("geofence", self.geofence),
            ("speed_clamp", self.speed_clamp),
            ("non_finite", self.non_finite),
            ("policy_stale", self.policy_stale),
            ("telemetry_stale", self.telemetry_stale),
        ]
    }

    /// The kinds that counted, comma-separated ("separation, obstacle"; empty for none).
    pub fn names(&self) -> String {
        let kinds: Vec<&str> = self
            .by_kind()
            .iter()
            .filter(|(_, n)| *n > 0)
            .map(|(k, _)| *k)
            .collect();
        kinds.join(", ")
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

/// Passes of the separation corrections over all neighbours, at most.
const SEPARATION_PASSES: usize = 8;

/// The shield for one swarm.
#[derive(Clone, Debug)]
pub struct Shield {
    cfg: SafetyConfig,
    /// The geofence.
    pub fence: Fence,
}

impl Shield {
    /// The braking rule from the configuration.
    fn brake(&self) -> Brake {
        Brake {
            accel: self.cfg.brake_accel,
            reaction: self.cfg.reaction_s,
            response: self.cfg.response_s,
            horizon: self.cfg.horizon_s,
        }
    }

    /// Bends `v` so that it respects the braking rule toward every obstacle surface within
    /// stopping range of `p` (not only the nearest: corners and gaps have several); true
    /// when it changed.
    fn obstacles(&self, p: Vec3, v_now: Vec3, v: &mut Vec3, world: &World, brake: &Brake) -> bool {
        let keep = DRONE_RADIUS + self.cfg.obstacle_margin;
        // Beyond this gap even full speed head-on needs no braking yet.
        let u = self.cfg.max_speed_h.hypot(self.cfg.max_speed_v);
        let reach = keep + u * brake.reaction + u * u / (2.0 * brake.accel) + 0.5;
        let mut changed = false;
        world.for_each_within(p, reach, |_, prox| {
            changed |= brake.limit(v, v_now, prox.normal, prox.distance - keep);
        });
        changed
    }

    /// A shield with `cfg` in `arena`.
    pub fn new(cfg: SafetyConfig, arena: &Arena) -> Self {
        Self {
            fence: Fence::new(&cfg, arena),
            cfg,
        }
    }

    /// Folds the fence into `ranges` (`sensor`'s rays from `p`) as walls: each edge read
    /// where this shield stops a drone from it (`margin` inside, less what it keeps from a
    /// wall), so a braking layer along the rays stops where the fence rule would, and a
    /// policy routes along a fence as along a wall instead of pressing on one it cannot
    /// see. Left as they are: a sensor blind to walls, and a flight with the shields off
    /// (nothing stops a drone there).
    pub fn scan_fence(&self, sensor: &RangeSensor, p: Vec3, ranges: &mut [f32]) {
        if !(sensor.sees_walls() && self.cfg.shields) {
            return;
        }
        let inward = self.fence.margin - (DRONE_RADIUS + self.cfg.obstacle_margin);
        for (k, r) in ranges.iter_mut().take(sensor.rays()).enumerate() {
            *r = r.min(self.fence.ray_distance(p, sensor.dir(k), inward));
        }
    }

    /// The altitudes (m) the shield keeps a drone within: the fence's band less its margin.
    pub fn band(&self) -> (f32, f32) {
        let f = &self.fence;
        (f.alt_min + f.margin, f.alt_max - f.margin)
    }

    /// Limits `v`'s approach to neighbour `o` (judged from `lead`, where the drone will be
    /// when the setpoint bites) to its share of the gap over `horizon`; true when that
    /// took more than [`ROUNDING`].
    fn keep_apart(v: &mut Vec3, lead: Vec3, o: &Neighbour, horizon: f32, max_speed: f32) -> bool {
        let rel = (o.pos + o.vel * LAG_S) - lead;
        let dist = rel.length();
        let rule = Separation {
            keep_out: o.keep_out,
            horizon,
        };
        if !rule.applies(dist, max_speed) {
            return false;
        }
        let n = rel / dist;
        // A shielded neighbour limits its own approach the same way, so each takes half
        // the allowance and neither relies on the other's (one tick old) velocity.
        // Anyone else is assumed to keep its velocity.
        let (closing, allowed) = if o.cooperative {
            (v.dot(n), rule.allowed(dist, 0.5))
        } else {
            (v.dot(n) - o.vel.dot(n), rule.allowed(dist, 1.0))
        };
        if closing > allowed {
            *v -= n * (closing - allowed);
        }
        closing - allowed > ROUNDING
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
        if !c.shields {
            return v;
        }
        let v_now = if v_now.is_finite() { v_now } else { Vec3::ZERO };
        let lead = p + v_now * LAG_S;
        // Drones: never close faster than the remaining gap over the horizon allows. One
        // neighbour's correction can push the setpoint toward another, so the corrections
        // are applied in passes until none bends it (projections onto each limit in turn
        // converge to a setpoint that keeps them all, where one exists).
        let mut sep = false;
        for _ in 0..SEPARATION_PASSES {
            let mut bent = false;
            for o in others {
                bent |= Self::keep_apart(&mut v, lead, o, h, c.max_speed_h);
            }
            sep |= bent;
            if !bent {
                break;
            }
        }
        count.separation += u32::from(sep);
        // The fence, then obstacles, alternated until neither bends the setpoint: a drone
        // pinned between a wall and the fence gets a setpoint that respects both where
        // possible, and the physical obstacles have the last word where not.
        let brake = self.brake();
        let (mut fenced, mut obst) = (false, false);
        for _ in 0..4 {
            let f = self.fence.limit(p, v_now, &mut v, &brake);
            let o = self.obstacles(p, v_now, &mut v, world, &brake);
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
mod swarm_tests;
#[cfg(test)]
mod tests;
