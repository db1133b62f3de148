//! What an evaluation runs: the controller, the cells, the episodes and the task.

use swarmpilot_sitl::task::TaskConfig;

use super::cell::Cell;
use super::controller::Controller;

/// Validated settings of an evaluation.
#[derive(Clone, Debug)]
pub struct EvalSettings {
    /// What flies.
    pub controller: Controller,
    /// The rows.
    pub cells: Vec<Cell>,
    /// Episodes per cell.
    pub episodes: usize,
    /// Drones per episode (the policy's batch).
    pub drones: usize,
    /// Run seed.
    pub seed: u64,
    /// Worker threads (each loads its own policy instance).
    pub threads: usize,
    /// Episodes each worker flies in lockstep, their drones in one policy batch.
    pub batch_episodes: usize,
    /// The task contract's parameters (a model checks its shapes against them).
    pub task: TaskConfig,
}
