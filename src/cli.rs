//! The command line: flags as the user wrote them, validated into each command's settings.

use std::path::PathBuf;

use anyhow::{Context, bail};
use clap::{Args, Parser, Subcommand, ValueEnum};
use swarmpilot_sitl::scene::SceneKind;

use crate::{eval, policy_bench, run_cmd, scenes, sim, sitl_cmd};

/// Fly drone swarms with a learned navigation policy.
#[derive(Debug, Parser)]
#[command(name = "swarmpilot", version, about)]
pub struct Cli {
    /// More log output (-v info, -vv debug); RUST_LOG overrides.
    #[arg(short, long, action = clap::ArgAction::Count, global = true)]
    pub verbose: u8,
    /// The command.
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
    Demo(run_cmd::DemoArgs),
    /// Fly a MAVLink swarm (PX4, ArduPilot, or the built-in SITL) with a policy.
    Run(run_cmd::RunArgs),
    /// Run swarm episodes headless on the built-in simulator and print their metrics.
    Sim(SimArgs),
    /// Run the MAVLink SITL: every drone a PX4- or ArduPilot-like autopilot on its own port.
    Sitl(sitl_cmd::SitlArgs),
    /// Time one control tick of a policy with tract (the swarm's batch at once).
    BenchPolicy(policy_bench::BenchArgs),
    /// Evaluate a policy (model folder or built-in) over scenes and densities: metrics with 95% CIs.
    Eval(eval::EvalArgs),
    /// Generate, save and check scene files.
    #[command(subcommand)]
    Scene(SceneCommand),
    /// Print the task contract: its version and the observation layout.
    Task {
        /// Print JSON instead of a table.
        #[arg(long)]
        json: bool,
    },
}

/// Where the scene comes from: a generator spec or a file.
#[derive(Debug, Args, Clone)]
pub struct SceneArgs {
    /// Scene family: forest (scene-i), urban (scene-ii), cluttered (scene-iii), empty.
    #[arg(long, default_value = "urban", value_parser = parse_kind)]
    pub scene: SceneKind,
    /// Obstacle density: share of 5 m cells holding an obstacle ("50", "50%" or "0.5").
    #[arg(long, default_value = "50", value_parser = parse_density)]
    pub density: f32,
    /// Arena side length (m).
    #[arg(long, default_value_t = 100.0)]
    pub arena: f32,
    /// Drones.
    #[arg(long, default_value_t = 8)]
    pub drones: usize,
    /// Seed.
    #[arg(long, default_value_t = 1)]
    pub seed: u64,
    /// Load the scene from this file instead (its drones' starts and goals are used).
    #[arg(long, conflicts_with_all = ["scene", "density", "arena"])]
    pub scene_file: Option<PathBuf>,
}

/// Which built-in controller flies the drones in `sim`.
#[derive(Debug, Clone, Copy, PartialEq, Eq, ValueEnum)]
pub enum PolicyKind {
    /// The classical potential-field reference.
    PotentialField,
    /// Straight at the goal, no avoidance.
    Straight,
    /// Zero action: hover in place.
    Zero,
}

/// `swarmpilot sim` flags.
#[derive(Debug, Args)]
pub struct SimArgs {
    /// The scene.
    #[command(flatten)]
    pub scene: SceneArgs,
    /// Episodes to run.
    #[arg(long, default_value_t = 8)]
    pub episodes: usize,
    /// Environments stepped in parallel.
    #[arg(long, default_value_t = 4)]
    pub envs: usize,
    /// The controller.
    #[arg(long, value_enum, default_value_t = PolicyKind::PotentialField)]
    pub policy: PolicyKind,
    /// Drones are lost on contact instead of bouncing off.
    #[arg(long)]
    pub crash: bool,
    /// Write every drone episode and the summary as JSON here.
    #[arg(long)]
    pub json: Option<PathBuf>,
}

/// `swarmpilot scene` subcommands.
#[derive(Debug, Subcommand)]
pub enum SceneCommand {
    /// Generate a scene and write it as a scene file.
    Generate {
        /// The scene.
        #[command(flatten)]
        scene: SceneArgs,
        /// Output file (TOML).
        #[arg(short, long)]
        output: PathBuf,
    },
    /// Load a scene file, validate it and check every start-goal pair is connected.
    Check {
        /// The file.
        file: PathBuf,
    },
}

/// Parses a scene family name (ours or the paper's).
pub fn parse_kind(s: &str) -> Result<SceneKind, String> {
    s.parse()
}

/// Parses a density given as a percentage ("50", "50%") or a share ("0.5").
pub fn parse_density(s: &str) -> Result<f32, String> {
    let t = s.trim().trim_end_matches('%');
    let v: f32 = t
        .parse()
        .map_err(|_| format!("`{s}` is not a density: use 25, 50%, or 0.25"))?;
    let share = if v > 1.0 || s.contains('%') {
        v / 100.0
    } else {
        v
    };
    if !(0.0..=1.0).contains(&share) {
        return Err(format!("density {s} is outside 0-100%"));
    }
    Ok(share)
}

/// Runs a parsed command line.
pub fn run(cli: Cli) -> anyhow::Result<()> {
    match cli.command {
        Command::Sim(args) => {
            if args.episodes == 0 || args.envs == 0 {
                bail!("--episodes and --envs must be at least 1");
            }
            let report =
                sim::run(&sim::SimSettings::from_args(&args)?).context("simulation failed")?;
            print!("{}", report.render());
            if let Some(path) = &args.json {
                std::fs::write(path, report.to_json())
                    .with_context(|| format!("cannot write {}", path.display()))?;
            }
            Ok(())
        }
        Command::Sitl(args) => sitl_cmd::run(&args),
        Command::Run(args) => run_cmd::run(&args),
        Command::Demo(args) => run_cmd::demo(&args),
        Command::BenchPolicy(args) => policy_bench::run(&args),
        Command::Eval(args) => eval::cmd::command(&args),
        Command::Scene(SceneCommand::Generate { scene, output }) => {
            scenes::generate_to_file(&scene, &output)
        }
        Command::Scene(SceneCommand::Check { file }) => scenes::check_file(&file),
        Command::Task { json } => {
            print!("{}", scenes::task_layout(json));
            Ok(())
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn densities_parse_as_percent_or_share() {
        assert_eq!(parse_density("50"), Ok(0.5));
        assert_eq!(parse_density("25%"), Ok(0.25));
        assert_eq!(parse_density("0.25"), Ok(0.25));
        assert_eq!(parse_density("1%"), Ok(0.01));
        assert!(parse_density("150").is_err());
        assert!(parse_density("lots").is_err());
    }

    #[test]
    fn cli_is_well_formed() {
        use clap::CommandFactory;
        Cli::command().debug_assert();
    }
}
