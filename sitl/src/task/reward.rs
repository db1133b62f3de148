//! The reward: five terms accounted separately so the paper's metrics fall out of the sums.

use serde::{Deserialize, Serialize};

/// Weights of the reward terms. Scaled so an episode reads like the paper's tables: a clean
/// 80 m crossing returns about 250, a collision costs one unit, free space sums to a few.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct RewardWeights {
    /// Per metre of progress towards the goal (negative when moving away).
    pub progress: f32,
    /// Once, on reaching the goal.
    pub goal: f32,
    /// Per new contact with an obstacle, the arena boundary or another drone.
    pub collision: f32,
    /// Per step, times the smallest range reading over the sensor's maximum (0..1).
    pub free_space: f32,
    /// Per step while flying.
    pub time: f32,
}

impl Default for RewardWeights {
    fn default() -> Self {
        Self {
            progress: 2.0,
            goal: 100.0,
            collision: 1.0,
            free_space: 0.02,
            time: 0.05,
        }
    }
}

/// One step's reward, term by term. Signs are applied: `collision` and `time` are <= 0.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct RewardTerms {
    /// Progress towards the goal.
    pub progress: f32,
    /// Goal bonus.
    pub goal: f32,
    /// Collision penalty (<= 0).
    pub collision: f32,
    /// Free-space reward (>= 0).
    pub free_space: f32,
    /// Time cost (<= 0).
    pub time: f32,
}

impl RewardTerms {
    /// Number of terms, the width of the per-term reward buffer.
    pub const COUNT: usize = 5;
    /// Term names in buffer order.
    pub const NAMES: [&'static str; Self::COUNT] =
        ["progress", "goal", "collision", "free_space", "time"];

    /// Computes the terms of one step.
    ///
    /// `progress_m`: metres gained towards the goal; `reached`: the goal was reached this
    /// step; `contacts`: new contacts this step; `min_range_share`: smallest range reading
    /// over the sensor's maximum.
    #[inline]
    pub fn compute(
        w: &RewardWeights,
        progress_m: f32,
        reached: bool,
        contacts: u32,
        min_range_share: f32,
    ) -> Self {
        Self {
            progress: w.progress * progress_m,
            goal: if reached { w.goal } else { 0.0 },
            collision: -w.collision * contacts as f32,
            free_space: w.free_space * min_range_share.clamp(0.0, 1.0),
            time: -w.time,
        }
    }

    /// The total reward.
    #[inline]
    pub fn total(&self) -> f32 {
        self.progress + self.goal + self.collision + self.free_space + self.time
    }

    /// The terms in buffer order.
    #[inline]
    pub fn to_array(&self) -> [f32; Self::COUNT] {
        [
            self.progress,
            self.goal,
            self.collision,
            self.free_space,
            self.time,
        ]
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn terms_sum_to_total_and_have_signs() {
        let w = RewardWeights::default();
        let t = RewardTerms::compute(&w, 0.4, true, 2, 0.5);
        let sum: f32 = t.to_array().iter().sum();
        assert_eq!(sum, t.total());
        assert!((t.total() - (0.8 + 100.0 - 2.0 + 0.01 - 0.05)).abs() < 1e-4);
        assert!(t.collision < 0.0 && t.time < 0.0 && t.free_space > 0.0);
        let t = RewardTerms::compute(&w, -1.0, false, 0, 7.0);
        assert_eq!(
            t.free_space, w.free_space,
            "free space share is capped at 1"
        );
        assert_eq!(t.goal, 0.0);
        assert!(t.progress < 0.0);
    }
}
