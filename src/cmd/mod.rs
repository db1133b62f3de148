//! The command line: one module per subcommand, its flags beside it, the flags several
//! share in [`args`]. Each validates what the user wrote into its library's settings; the
//! libraries import nothing from here.

use clap::{Parser, Subcommand};

pub mod args;
mod bench_policy;
mod demo;
mod eval;
mod run;
mod scene;
mod sim;
mod sitl;

/// Fly drone swarms with a learned navigation policy.
#[derive(Debug, Parser)]
#[command(name = "swarmpilot", version, about)]
pub struct Cli {
    /// More log output (-v info, -vv debug); RUST_LOG overrides.
    #[arg(short, long, action = clap::ArgAction::Count, global = true)]
    pub verbose: u8,
    /// What to run.
    #[command(subcommand)]
    pub command: Command,
}

impl Cli {
    /// The tracing filter for the verbosity flags.
    pub fn log_filter(&self) -> &'static str {
        match self.verbose {
            0 => "warn",
            1 => "info",
            _ => "debug",
        }
    }
}

/// The commands.
#[derive(Debug, Subcommand)]
pub enum Command {
    /// Fly the built-in SITL's swarm with the shipped policy and write runs/demo.rrd.
    Demo(demo::DemoArgs),
    /// Fly a MAVLink swarm (PX4, ArduPilot, or the built-in SITL) with a policy.
    Run(run::RunArgs),
    /// Run swarm episodes headless on the built-in simulator and print their metrics.
    Sim(sim::SimArgs),
    /// Run the MAVLink SITL: every drone a PX4- or ArduPilot-like autopilot on its own port.
    Sitl(sitl::SitlArgs),
    /// Time one control tick of a policy with tract (the swarm's batch at once).
    BenchPolicy(bench_policy::BenchArgs),
    /// Evaluate a policy (model folder or built-in) over scenes and densities: metrics with 95% CIs.
    Eval(eval::EvalArgs),
    /// Generate, save and check scene files.
    #[command(subcommand)]
    Scene(scene::SceneCommand),
    /// Print the task contract: its version and the observation layout.
    Task {
        /// Print JSON instead of a table.
        #[arg(long)]
        json: bool,
    },
}

/// Runs a parsed command line.
pub fn run(cli: Cli) -> anyhow::Result<()> {
    match cli.command {
        Command::Sim(args) => sim::run(&args),
        Command::Sitl(args) => sitl::run(&args),
        Command::Run(args) => run::run(&args),
        Command::Demo(args) => demo::run(&args),
        Command::BenchPolicy(args) => bench_policy::run(&args),
        Command::Eval(args) => eval::run(&args),
        Command::Scene(c) => scene::run(c),
        Command::Task { json } => {
            print!("{}", scene::task_layout(json));
            Ok(())
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn cli_is_well_formed() {
        use clap::CommandFactory;
        Cli::command().debug_assert();
    }
}
