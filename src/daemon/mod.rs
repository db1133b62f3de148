//! The companion daemon: links to every vehicle, the per-vehicle state machines, the policy
//! thread, the safety layer, visualisation and records, and the loop that ties them.
//!
//! `swarmpilot run --config swarm.toml` drives real or simulated autopilots;
//! `swarmpilot demo` does the same against the built-in MAVLink SITL.

pub mod config;
pub mod demo;
pub mod endpoint;
pub mod frame;
pub mod link;
pub mod safety;
pub mod summary;
pub mod swarm;
pub mod vehicle;
pub mod viz;
pub mod worker;

pub use config::{Config, ConfigError, FileConfig};
pub use summary::RunSummary;
pub use swarm::{Bound, Control, DaemonError};

/// Runs the daemon on a single-threaded tokio runtime (the loop is one task; links are
/// async; tract has its own thread), until the mission ends or a stop.
pub fn run_blocking(
    cfg: Config,
    control: std::sync::Arc<Control>,
    bound: std::sync::Arc<Bound>,
) -> anyhow::Result<RunSummary> {
    let rt = tokio::runtime::Builder::new_current_thread()
        .enable_all()
        .build()?;
    Ok(rt.block_on(swarm::run(cfg, control, bound))?)
}
