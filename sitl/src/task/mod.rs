//! The task contract: one source of truth for what a policy sees, does and is paid.
//!
//! Everything that trains, evaluates or deploys a policy encodes observations, maps actions
//! and accounts rewards through this module, and checks [`TASK_VERSION`] (the trainer through
//! the Python bindings, the daemon against a model card). Change anything here that alters
//! the numbers a policy sees and the version must go up. The layout is documented in
//! `docs/task.md` and printable with `swarmpilot task`.

mod action;
mod history;
mod layout;
mod metrics;
mod observe;
mod reward;
mod summary;

pub use action::{ActionMap, SanitisedAction};
pub use history::History;
pub use layout::{Field, TokenLayout};
pub use metrics::{DroneEpisode, EpisodeAccumulator, Outcome};
pub use observe::{DroneView, Encoder};
pub use reward::{RewardTerms, RewardWeights};
pub use summary::{Estimate, Summary, t_975};

use serde::{Deserialize, Serialize};

use crate::dynamics::ParamRanges;
use crate::geometry::RangeSensor;

/// Version of the task contract. Bump on any change to the observation layout or what it
/// reads, the action mapping, the reward or the step timing.
///
/// v2: the range rays echo obstacle tops down to the sensor's band below the drone.
pub const TASK_VERSION: u32 = 2;

/// Contract versions whose models this build runs. v2 changed what the rays see, not the
/// layout: a v1 model reads v2 observations (it is shown tops it was blind to, as it is
/// shown trunks), so its card is accepted, with a warning that it was not trained on them.
pub const RUNS_VERSIONS: [u32; 2] = [1, 2];
// The newest version it runs is the one it speaks: bumping one without the other fails here.
const _: () = assert!(RUNS_VERSIONS[RUNS_VERSIONS.len() - 1] == TASK_VERSION);

/// The most floats one agent's observation step holds (256 KB): 400 times the default's,
/// and a bound on the buffers a batch and a trainer's rollouts size by it.
pub const MAX_STEP_FLOATS: usize = 1 << 16;

/// What happens when a drone touches an obstacle, the arena boundary or another drone.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum CollisionMode {
    /// The drone is pushed back out and flies on; each new contact costs the penalty.
    Bounce,
    /// The drone is lost: it stops, its episode ends, the others no longer see it.
    Crash,
}

/// The task's parameters. Defaults are the contract the shipped policies are trained on.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct TaskConfig {
    /// Neighbour tokens per observation (n).
    pub neighbours: usize,
    /// Steps of observation history the policy consumes (L).
    pub history: usize,
    /// Neighbours farther than this (m) are not observed.
    pub neighbour_radius: f32,
    /// The range sensor.
    pub sensor: RangeSensor,
    /// Policy step (s).
    pub policy_dt: f32,
    /// Physics substeps per policy step.
    pub substeps: usize,
    /// Horizontal speed bound of the action (m/s).
    pub max_speed_h: f32,
    /// Vertical speed bound of the action (m/s).
    pub max_speed_v: f32,
    /// Distance at which a goal counts as reached (m).
    pub goal_radius: f32,
    /// Policy steps before an episode is truncated.
    pub max_steps: u32,
    /// Reward weights.
    pub reward: RewardWeights,
    /// Collision handling.
    pub collision: CollisionMode,
    /// Per-drone dynamics randomisation.
    pub dynamics: ParamRanges,
}

impl Default for TaskConfig {
    fn default() -> Self {
        Self {
            neighbours: 4,
            history: 20,
            neighbour_radius: 30.0,
            sensor: RangeSensor::default(),
            policy_dt: 0.1,
            substeps: 5,
            max_speed_h: 5.0,
            max_speed_v: 2.0,
            goal_radius: 1.0,
            max_steps: 600,
            reward: RewardWeights::default(),
            collision: CollisionMode::Bounce,
            dynamics: ParamRanges::default(),
        }
    }
}

impl TaskConfig {
    /// The token layout this configuration produces.
    pub fn layout(&self) -> TokenLayout {
        TokenLayout::new(self.sensor.rays())
    }

    /// Tokens per observation step (1 ego + n neighbours).
    pub fn tokens(&self) -> usize {
        self.neighbours.saturating_add(1)
    }

    /// Floats in one agent's observation of one step.
    pub fn step_obs_len(&self) -> usize {
        self.tokens() * self.layout().width()
    }

    /// Physics step (s).
    pub fn physics_dt(&self) -> f32 {
        self.policy_dt / self.substeps as f32
    }

    /// The action mapping.
    pub fn action_map(&self) -> ActionMap {
        ActionMap {
            max_speed_h: self.max_speed_h,
            max_speed_v: self.max_speed_v,
        }
    }

    /// Checks the numbers; the error names the field.
    pub fn validate(&self) -> Result<(), (&'static str, String)> {
        let positive = [
            ("neighbour_radius", self.neighbour_radius),
            ("policy_dt", self.policy_dt),
            ("max_speed_h", self.max_speed_h),
            ("max_speed_v", self.max_speed_v),
            ("goal_radius", self.goal_radius),
            ("sensor.max_range", self.sensor.max_range()),
        ];
        for (name, v) in positive {
            if !(v.is_finite() && v > 0.0) {
                return Err((name, format!("must be a positive number, got {v}")));
            }
        }
        let band = self.sensor.band();
        if !(band.is_finite() && band >= 0.0) {
            return Err(("sensor.band", format!("must be a number >= 0, got {band}")));
        }
        // Upper bounds far above any task trained here: each sizes what every drone
        // allocates, or how long a step takes.
        for (name, v, max) in [
            ("neighbours", self.neighbours, crate::env::MAX_DRONES - 1),
            ("history", self.history, 1000),
            ("substeps", self.substeps, 1000),
        ] {
            if v > max {
                return Err((name, format!("must be at most {max}, got {v}")));
            }
        }
        if self.history == 0 {
            return Err(("history", "must be at least 1".into()));
        }
        if self.substeps == 0 || self.physics_dt() > 0.02 + 1e-6 {
            return Err((
                "substeps",
                format!(
                    "the physics step policy_dt / substeps must be 20 ms or finer, got {} ms",
                    self.physics_dt() * 1000.0
                ),
            ));
        }
        if self.max_steps == 0 {
            return Err(("max_steps", "must be at least 1".into()));
        }
        // One agent's step sizes every observation buffer, the trainer's rollouts too.
        let step = self.step_obs_len();
        if step > MAX_STEP_FLOATS {
            return Err((
                "neighbours",
                format!(
                    "{} tokens of {} floats: a step holds at most {MAX_STEP_FLOATS}, got {step}",
                    self.tokens(),
                    self.layout().width()
                ),
            ));
        }
        self.dynamics.check()?;
        let r = &self.reward;
        for (name, w) in [
            ("reward.progress", r.progress),
            ("reward.goal", r.goal),
            ("reward.collision", r.collision),
            ("reward.free_space", r.free_space),
            ("reward.time", r.time),
        ] {
            if !(w.is_finite() && w.abs() <= 1e6) {
                return Err((name, format!("must be a number within +-1e6, got {w}")));
            }
        }
        Ok(())
    }
}
