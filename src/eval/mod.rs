//! `swarmpilot eval`: a policy flown on the simulator core exactly as the daemon flies it.
//!
//! A model folder runs through tract at a fixed batch (the swarm), each drone's window of the
//! last L steps assembled by the task contract's [`History`](swarmpilot_sitl::task::History),
//! its deterministic action mapped by the contract's `ActionMap`; the built-in references
//! (potential field, zero, random) run through the same loop. Every scene x density cell
//! gets the same seeded episodes whatever policy flies them, and the episodes run in parallel
//! on a rayon pool whose workers each own a policy instance and an environment, so the
//! results depend on the seed alone, not on the thread count. Metrics and their intervals are
//! defined in `docs/eval.md`.
//!
//! - [`cell`]: what a table row is (scene x density) and the seeds of its episodes;
//! - [`controller`]: what flies the drones, and its per-worker instance;
//! - [`settings`]: what an evaluation runs;
//! - [`runner`]: the parallel episode runner;
//! - [`report`]: the per-cell summaries and their JSON, CSV and markdown forms;
//! - [`mavlink`]: the first episodes of a cell flown through the whole stack.
//!
//! The command line is `crate::cmd`'s.

pub mod cell;
pub mod controller;
pub mod mavlink;
pub mod report;
pub mod runner;
pub mod settings;

pub use cell::{Cell, CellScene};
pub use controller::Controller;
pub use report::{CellReport, EvalReport, Throughput};
pub use runner::run;
pub use settings::EvalSettings;

use swarmpilot_sitl::env::EnvError;
use swarmpilot_sitl::scene::GenerateError;

use crate::policy::PolicyError;

/// Why an evaluation could not run or be written.
#[derive(Debug, thiserror::Error)]
pub enum EvalError {
    /// The settings are unusable.
    #[error("{0}")]
    Settings(String),
    /// The model folder cannot be used.
    #[error(transparent)]
    Policy(#[from] PolicyError),
    /// The model answered with another shape than the contract's.
    #[error("{model}: expected {expected} action floats for the batch, got {got}")]
    ActionShape {
        /// The model label.
        model: String,
        /// Floats expected (`drones * 3`).
        expected: usize,
        /// Floats returned.
        got: usize,
    },
    /// An environment could not be built or stepped.
    #[error(transparent)]
    Env(#[from] EnvError),
    /// A scene could not be generated.
    #[error(transparent)]
    Scene(#[from] GenerateError),
    /// The worker pool could not be started.
    #[error("cannot start {threads} worker threads: {problem}")]
    Threads {
        /// Threads asked for.
        threads: usize,
        /// What went wrong.
        problem: String,
    },
    /// An output file could not be written.
    #[error(transparent)]
    Write(#[from] crate::outfile::OutputError),
}
