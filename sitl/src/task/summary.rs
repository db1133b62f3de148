//! Aggregates of drone episodes: means with 95% confidence intervals.

use serde::Serialize;

use super::{DroneEpisode, Outcome};

/// A mean with the half-width of its 95% confidence interval (normal approximation;
/// `ci95` is NaN with fewer than two samples).
#[derive(Clone, Copy, Debug, PartialEq, Serialize)]
pub struct Estimate {
    /// Sample mean.
    pub mean: f64,
    /// Half-width of the 95% interval.
    pub ci95: f64,
    /// Samples.
    pub n: usize,
}

impl Estimate {
    /// The estimate of `values` (NaN values are left out, e.g. time to goal of a failure).
    pub fn of(values: impl IntoIterator<Item = f64>) -> Self {
        let v: Vec<f64> = values.into_iter().filter(|x| x.is_finite()).collect();
        let n = v.len();
        if n == 0 {
            return Self {
                mean: f64::NAN,
                ci95: f64::NAN,
                n,
            };
        }
        let mean = v.iter().sum::<f64>() / n as f64;
        let ci95 = if n > 1 {
            let var = v.iter().map(|x| (x - mean).powi(2)).sum::<f64>() / (n - 1) as f64;
            1.96 * (var / n as f64).sqrt()
        } else {
            f64::NAN
        };
        Self { mean, ci95, n }
    }
}

impl std::fmt::Display for Estimate {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        let p = f.precision().unwrap_or(2);
        if self.ci95.is_finite() {
            write!(f, "{:.p$} ± {:.p$}", self.mean, self.ci95)
        } else {
            write!(f, "{:.p$}", self.mean)
        }
    }
}

/// The paper's metrics and ours over a set of drone episodes.
#[derive(Clone, Copy, Debug, PartialEq, Serialize)]
pub struct Summary {
    /// Drone episodes summarised.
    pub drone_episodes: usize,
    /// Average transfer reward: mean episode return per drone.
    pub episode_return: Estimate,
    /// Average collision penalty (positive).
    pub collision_penalty: Estimate,
    /// Average free-space reward.
    pub free_space: Estimate,
    /// Share of drones that reached their goal.
    pub success_rate: Estimate,
    /// Share of drones that touched an obstacle or the boundary.
    pub obstacle_collision_rate: Estimate,
    /// Share of drones that touched another drone.
    pub drone_collision_rate: Estimate,
    /// Seconds to goal, over drones that reached it.
    pub time_to_goal: Estimate,
    /// Path length over straight line, over drones that reached their goal.
    pub path_ratio: Estimate,
    /// Smallest separation to another drone per drone episode (m).
    pub min_separation: Estimate,
}

impl Summary {
    /// Summarises `eps`.
    pub fn of(eps: &[DroneEpisode]) -> Self {
        let flag = |b: bool| if b { 1.0 } else { 0.0 };
        let reached = |e: &DroneEpisode| e.outcome == Outcome::Reached;
        Self {
            drone_episodes: eps.len(),
            episode_return: Estimate::of(eps.iter().map(|e| f64::from(e.episode_return))),
            collision_penalty: Estimate::of(eps.iter().map(|e| f64::from(e.collision_penalty))),
            free_space: Estimate::of(eps.iter().map(|e| f64::from(e.free_space))),
            success_rate: Estimate::of(eps.iter().map(|e| flag(reached(e)))),
            obstacle_collision_rate: Estimate::of(
                eps.iter().map(|e| flag(e.collisions_obstacle > 0)),
            ),
            drone_collision_rate: Estimate::of(eps.iter().map(|e| flag(e.collisions_drone > 0))),
            time_to_goal: Estimate::of(
                eps.iter()
                    .filter(|e| reached(e))
                    .filter_map(|e| e.time_to_goal.map(f64::from)),
            ),
            path_ratio: Estimate::of(
                eps.iter()
                    .filter(|e| reached(e))
                    .map(|e| f64::from(e.path_ratio())),
            ),
            min_separation: Estimate::of(eps.iter().map(|e| f64::from(e.min_separation))),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn estimate_mean_and_interval() {
        let e = Estimate::of([1.0, 2.0, 3.0, 4.0]);
        assert_eq!(e.mean, 2.5);
        // sd = 1.29099, se = 0.645497, 1.96 se = 1.265174
        assert!((e.ci95 - 1.265_174).abs() < 1e-5, "{}", e.ci95);
        assert!(Estimate::of([5.0]).ci95.is_nan());
        assert_eq!(Estimate::of([f64::NAN, 1.0, 3.0]).n, 2);
        assert!(Estimate::of(std::iter::empty()).mean.is_nan());
        assert_eq!(format!("{:.1}", Estimate::of([1.0, 3.0])), "2.0 ± 2.0");
        assert_eq!(format!("{}", Estimate::of([1.0, 3.0])), "2.00 ± 1.96");
    }
}
