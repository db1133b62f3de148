//! One drone's episode as the task contract counts it.

use crate::task::{EpisodeAccumulator, RewardTerms, RewardWeights};

/// One drone's running episode: what its neighbours read of it (last action and reward),
/// its contacts (a contact lasting several steps counts once) and its reward terms. The
/// simulator keeps one per drone per episode; the daemon one per vehicle per run, restarted
/// at every take-off, from telemetry.
#[derive(Clone, Copy, Debug)]
pub struct Ledger {
    /// The action the drone took at the last step (in [-1, 1]).
    pub last_action: [f32; 3],
    /// The reward it was paid for the last step.
    pub last_reward: f32,
    /// Distance to the goal after the last step; `None` until the first is known (flight
    /// learns it from the first fix).
    prev_dist: Option<f32>,
    touching_obstacle: bool,
    touching_drone: bool,
    /// Sums over the episode (over the run, in flight).
    pub acc: EpisodeAccumulator,
}

impl Ledger {
    /// A drone starting `start_dist` from its goal, when that is known.
    pub fn new(start_dist: Option<f32>) -> Self {
        Self {
            last_action: [0.0; 3],
            last_reward: 0.0,
            prev_dist: start_dist,
            touching_obstacle: false,
            touching_drone: false,
            acc: EpisodeAccumulator::new(),
        }
    }

    /// A new episode for the policy: nothing acted or paid yet, the distance unknown; the
    /// sums run on.
    pub fn restart(&mut self) {
        self.last_action = [0.0; 3];
        self.last_reward = 0.0;
        self.prev_dist = None;
    }

    /// A drone done flying earns nothing and acts no more, and its neighbours read that.
    pub fn idle(&mut self) {
        self.last_action = [0.0; 3];
        self.last_reward = 0.0;
    }

    /// Whether the drone touches an obstacle (or the arena's bounds) and another drone now;
    /// returns the contacts that are new, as (obstacle, drone).
    pub fn touch(&mut self, obstacle: bool, drone: bool) -> (bool, bool) {
        let new = (
            obstacle && !self.touching_obstacle,
            drone && !self.touching_drone,
        );
        (self.touching_obstacle, self.touching_drone) = (obstacle, drone);
        new
    }

    /// Counts the step that just ended, `dist` from the goal with `new` contacts (from
    /// [`Self::touch`]) and `min_range_share` the nearest range over the sensor's maximum;
    /// pays it when the distance before it is known, and returns its terms then.
    pub fn pay(
        &mut self,
        w: &RewardWeights,
        dist: f32,
        reached: bool,
        new: (bool, bool),
        min_range_share: f32,
    ) -> Option<RewardTerms> {
        self.acc.collisions_obstacle += u32::from(new.0);
        self.acc.collisions_drone += u32::from(new.1);
        let terms = self.prev_dist.map(|prev| {
            RewardTerms::compute(
                w,
                prev - dist,
                reached,
                u32::from(new.0) + u32::from(new.1),
                min_range_share,
            )
        });
        self.prev_dist = Some(dist);
        if let Some(t) = &terms {
            self.acc.add(t);
            self.last_reward = t.total();
        }
        terms
    }
}

impl Default for Ledger {
    fn default() -> Self {
        Self::new(None)
    }
}

/// The nearest of `ranges` over the sensor's `max_range`: the free-space term's input.
pub fn nearest_share(ranges: &[f32], max_range: f32) -> f32 {
    ranges.iter().copied().fold(max_range, f32::min) / max_range
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_contact_counts_once_and_the_first_fix_is_not_paid() {
        let w = RewardWeights::default();
        let mut l = Ledger::new(None);
        assert!(l.pay(&w, 10.0, false, (false, false), 1.0).is_none());
        let new = l.touch(true, false);
        let t = l.pay(&w, 9.0, false, new, 1.0).unwrap();
        assert_eq!(t.collision, -w.collision);
        assert_eq!(l.last_reward, t.total());
        // Still touching: no new contact, no penalty.
        let new = l.touch(true, false);
        assert_eq!(new, (false, false));
        assert_eq!(l.pay(&w, 8.0, false, new, 1.0).unwrap().collision, 0.0);
        assert_eq!((l.acc.collisions_obstacle, l.acc.steps), (1, 2));
        l.restart();
        assert!(l.pay(&w, 5.0, false, (false, false), 1.0).is_none());
        assert_eq!(l.acc.steps, 2);
    }
}
