//! `swarmpilot`: parse the command line, run the command, report errors.

use clap::Parser;

fn main() -> anyhow::Result<()> {
    let cli = swarmpilot::cmd::Cli::parse();
    tracing_subscriber::fmt()
        .with_env_filter(
            tracing_subscriber::EnvFilter::try_from_default_env()
                .unwrap_or_else(|_| cli.log_filter().into()),
        )
        .with_writer(std::io::stderr)
        .init();
    swarmpilot::cmd::run(cli)
}
