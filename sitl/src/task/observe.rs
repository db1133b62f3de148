//! The observation encoder: one drone's tokens for one step, from the swarm's state.

use super::{TaskConfig, TokenLayout};
use crate::Vec3;

/// What the encoder needs to know of one drone at one step (training and the daemon fill
/// it from different sources: the simulator's state, or telemetry).
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct DroneView {
    /// Position (world NED, m).
    pub pos: Vec3,
    /// Velocity (world NED, m/s).
    pub vel: Vec3,
    /// Goal (world NED, m).
    pub goal: Vec3,
    /// Previous action, in action units.
    pub last_action: [f32; 3],
    /// Previous total reward.
    pub last_reward: f32,
    /// It reached its goal.
    pub arrived: bool,
    /// Others may observe it (false for crashed drones).
    pub visible: bool,
}

/// Encodes observations `[1 + n][D]` per drone. Holds only scratch space, so one encoder
/// serves any number of calls without allocating.
#[derive(Clone, Debug)]
pub struct Encoder {
    width: usize,
    tokens: usize,
    rays: usize,
    neighbours: usize,
    radius2: f32,
    nearest: Vec<(f32, u32)>,
}

impl Encoder {
    /// An encoder for `task`.
    pub fn new(task: &TaskConfig) -> Self {
        Self {
            width: task.layout().width(),
            tokens: task.tokens(),
            rays: task.sensor.rays(),
            neighbours: task.neighbours,
            radius2: task.neighbour_radius * task.neighbour_radius,
            nearest: Vec::with_capacity(task.neighbours + 1),
        }
    }

    /// Floats in one drone's step observation.
    pub fn step_len(&self) -> usize {
        self.tokens * self.width
    }

    /// Writes drone `i`'s observation into `out` (`[1 + n][D]`): its own token with its
    /// `ranges` (K floats), then its n nearest visible neighbours within the radius,
    /// nearest first (ties by index), padding zeros after them.
    pub fn encode(&mut self, drones: &[DroneView], i: usize, ranges: &[f32], out: &mut [f32]) {
        let d = self.width;
        assert_eq!(out.len(), self.tokens * d, "observation buffer size");
        assert_eq!(ranges.len(), self.rays, "range readings");
        out.fill(0.0);
        let me = &drones[i];
        let (p, v) = (me.pos, me.vel);
        write_token(&mut out[..d], me, me.goal - p, v, 1.0);
        out[TokenLayout::RANGES..TokenLayout::RANGES + self.rays].copy_from_slice(ranges);
        self.nearest.clear();
        for (j, other) in drones.iter().enumerate() {
            if j == i || !other.visible {
                continue;
            }
            let dist2 = other.pos.distance_squared(p);
            if dist2 > self.radius2 {
                continue;
            }
            let at = self
                .nearest
                .iter()
                .position(|&(e, _)| dist2 < e)
                .unwrap_or(self.nearest.len());
            if at < self.neighbours {
                if self.nearest.len() == self.neighbours {
                    self.nearest.pop();
                }
                self.nearest.insert(at, (dist2, j as u32));
            }
        }
        for (slot, &(_, j)) in self.nearest.iter().enumerate() {
            let o = &drones[j as usize];
            let tok = &mut out[(slot + 1) * d..(slot + 2) * d];
            write_token(tok, o, o.pos - p, o.vel - v, 0.0);
        }
    }

    /// Writes every drone's observation (`[N][1 + n][D]`); `ranges` is `[N][K]`.
    pub fn encode_all(&mut self, drones: &[DroneView], ranges: &[f32], out: &mut [f32]) {
        let (s, k) = (self.step_len(), self.rays);
        assert_eq!(out.len(), drones.len() * s, "observation buffer size");
        for i in 0..drones.len() {
            self.encode(
                drones,
                i,
                &ranges[i * k..(i + 1) * k],
                &mut out[i * s..(i + 1) * s],
            );
        }
    }
}

#[inline]
fn write_token(tok: &mut [f32], d: &DroneView, rel: Vec3, vel: Vec3, is_ego: f32) {
    tok[TokenLayout::VALID] = 1.0;
    tok[TokenLayout::IS_EGO] = is_ego;
    tok[TokenLayout::REL_POS..TokenLayout::REL_POS + 3].copy_from_slice(&rel.to_array());
    tok[TokenLayout::VEL..TokenLayout::VEL + 3].copy_from_slice(&vel.to_array());
    tok[TokenLayout::DIST] = rel.length();
    tok[TokenLayout::LAST_ACTION..TokenLayout::LAST_ACTION + 3].copy_from_slice(&d.last_action);
    tok[TokenLayout::LAST_REWARD] = d.last_reward;
    tok[TokenLayout::ARRIVED] = f32::from(u8::from(d.arrived));
    tok[TokenLayout::ALTITUDE] = -d.pos.z;
}

#[cfg(test)]
mod tests {
    use super::*;

    fn view(x: f32) -> DroneView {
        DroneView {
            pos: Vec3::new(x, 0.0, -5.0),
            goal: Vec3::new(50.0, 0.0, -5.0),
            visible: true,
            ..Default::default()
        }
    }

    #[test]
    fn neighbours_are_nearest_first_within_radius_and_visible() {
        let task = TaskConfig::default();
        let mut enc = Encoder::new(&task);
        let d = task.layout().width();
        let mut drones: Vec<DroneView> = [0.0, 9.0, 3.0, 100.0, 6.0, 1.0, 2.0]
            .into_iter()
            .map(view)
            .collect();
        drones[5].visible = false;
        let ranges = vec![7.0; task.sensor.rays()];
        let mut out = vec![f32::NAN; enc.step_len()];
        enc.encode(&drones, 0, &ranges, &mut out);
        assert_eq!(out[TokenLayout::REL_POS], 50.0);
        assert_eq!(out[TokenLayout::ALTITUDE], 5.0);
        assert_eq!(out[TokenLayout::RANGES], 7.0);
        // Visible within 30 m, nearest first: x = 2, 3, 6, 9 (x = 1 is hidden, 100 too far).
        let xs: Vec<f32> = (1..5).map(|s| out[s * d + TokenLayout::REL_POS]).collect();
        assert_eq!(xs, [2.0, 3.0, 6.0, 9.0]);
        assert!(out[d..].iter().all(|x| x.is_finite()));
        assert_eq!(
            out[d + TokenLayout::RANGES],
            0.0,
            "neighbours carry no ranges"
        );
    }
}
