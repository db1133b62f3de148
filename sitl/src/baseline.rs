//! A classical reference policy: an artificial potential field over the task observation.
//!
//! It reads exactly what a learned policy reads (one step of tokens), so it runs anywhere a
//! policy runs: the simulator, the evaluation bench and, later, the daemon. Goal attraction,
//! repulsion from short range readings and close neighbours, a tangential term that slides
//! along obstacles instead of stalling in front of them, and a braking cap on the speed
//! towards each echo so the drone can stop before it touches.

use crate::Vec3;
use crate::geometry::RangeSensor;
use crate::task::{TaskConfig, TokenLayout};

/// Gains of the potential field.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct PotentialField {
    /// Range (m) under which an echo repels.
    pub obstacle_influence: f32,
    /// Obstacle repulsion gain.
    pub obstacle_gain: f32,
    /// Distance (m) under which a neighbour repels.
    pub neighbour_influence: f32,
    /// Neighbour repulsion gain.
    pub neighbour_gain: f32,
    /// Share of the obstacle repulsion turned sideways (towards the goal side).
    pub tangential: f32,
    /// Distance (m) from the goal at which to start slowing down.
    pub slow_radius: f32,
    /// Braking look-ahead (s): the commanded speed towards each echo is capped at
    /// `(range - brake_margin) / brake_horizon`, so the drone can stop short of an obstacle
    /// despite its autopilot's response lag. 0 turns braking off.
    pub brake_horizon: f32,
    /// Range (m) at which the braking cap reaches zero speed towards an echo.
    pub brake_margin: f32,
}

/// Gains tuned with `swarmpilot eval` under the contract's randomised dynamics (response
/// lag up to 0.45 s plus 80 ms latency, gusts): without braking the field reacts too late and
/// brushed a lone 2 m pillar in over half of its flights; with it, none of 64, and the
/// obstacle-contact rate over the six paper cells fell from about 72% to 13% at the same
/// success rate (docs/eval.md).
impl Default for PotentialField {
    fn default() -> Self {
        Self {
            obstacle_influence: 4.0,
            obstacle_gain: 2.0,
            neighbour_influence: 3.0,
            neighbour_gain: 4.0,
            tangential: 1.5,
            slow_radius: 4.0,
            brake_horizon: 1.0,
            brake_margin: 0.6,
        }
    }
}

impl PotentialField {
    /// The action (in [-1, 1]^3) for one agent's current step observation (`[1 + n][D]`).
    pub fn act(&self, task: &TaskConfig, sensor: &RangeSensor, obs: &[f32]) -> [f32; 3] {
        let d = task.layout().width();
        let ego = &obs[..d];
        let rel = Vec3::from_slice(&ego[TokenLayout::REL_POS..TokenLayout::REL_POS + 3]);
        let dist = ego[TokenLayout::DIST].max(1e-6);
        let speed = task.max_speed_h * (dist / self.slow_radius).min(1.0);
        let goal_dir = rel / dist;
        let mut v = goal_dir * speed;
        let mut push = Vec3::ZERO;
        for k in 0..sensor.rays() {
            let r = ego[TokenLayout::RANGES + k];
            if r < self.obstacle_influence {
                let (dx, dy) = sensor.dir(k);
                let mag = self.obstacle_gain * (1.0 / r.max(0.05) - 1.0 / self.obstacle_influence);
                push -= Vec3::new(dx, dy, 0.0) * mag;
            }
        }
        if push.length_squared() > 0.0 {
            // Turn part of the push sideways, to whichever side the goal lies.
            let side = Vec3::new(-push.y, push.x, 0.0);
            let side = if side.dot(goal_dir) >= 0.0 {
                side
            } else {
                -side
            };
            v += push + side * self.tangential;
        }
        for slot in 1..task.tokens() {
            let tok = &obs[slot * d..(slot + 1) * d];
            if tok[TokenLayout::VALID] == 0.0 {
                continue;
            }
            let nd = tok[TokenLayout::DIST].max(0.05);
            if nd < self.neighbour_influence {
                let away =
                    -Vec3::from_slice(&tok[TokenLayout::REL_POS..TokenLayout::REL_POS + 3]) / nd;
                v += away * self.neighbour_gain * (1.0 / nd - 1.0 / self.neighbour_influence);
            }
        }
        if self.brake_horizon > 0.0 {
            for k in 0..sensor.rays() {
                let (dx, dy) = sensor.dir(k);
                let toward = v.x * dx + v.y * dy;
                let allowed = ((ego[TokenLayout::RANGES + k] - self.brake_margin)
                    / self.brake_horizon)
                    .max(0.0);
                if toward > allowed {
                    v -= Vec3::new(dx, dy, 0.0) * (toward - allowed);
                }
            }
        }
        let a = [
            v.x / task.max_speed_h,
            v.y / task.max_speed_h,
            v.z / task.max_speed_v,
        ];
        a.map(|x| {
            if x.is_finite() {
                x.clamp(-1.0, 1.0)
            } else {
                0.0
            }
        })
    }
}
