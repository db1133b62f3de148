//! `swarmpilot run`: flags over the config file, then the daemon.

use std::path::{Path, PathBuf};
use std::sync::Arc;

use clap::Args;

use crate::daemon::config::{ConfigError, ControlMode, RerunMode};
use crate::daemon::{Bound, Config, Control, FileConfig};

/// `swarmpilot run` flags; each overrides its key in the file.
#[derive(Debug, Args)]
pub struct RunArgs {
    /// The swarm configuration (TOML; see examples/).
    #[arg(long, short)]
    pub config: PathBuf,
    /// `daemon.policy`: the model folder.
    #[arg(long)]
    pub policy: Option<PathBuf>,
    /// `daemon.map`: the scene file.
    #[arg(long)]
    pub map: Option<PathBuf>,
    /// `daemon.control`: centralised or decentralised.
    #[arg(long, value_parser = parse_control)]
    pub control: Option<ControlMode>,
    /// `daemon.own`: the sysid this process commands (decentralised).
    #[arg(long)]
    pub own: Option<u8>,
    /// `daemon.takeoff_alt` (m).
    #[arg(long)]
    pub takeoff_alt: Option<f32>,
    /// `daemon.cruise_headroom` (m; `inf` for the whole band).
    #[arg(long)]
    pub cruise_headroom: Option<f32>,
    /// `daemon.tlog`: record all MAVLink traffic here.
    #[arg(long)]
    pub tlog: Option<PathBuf>,
    /// `daemon.summary`: write the run summary as JSON here.
    #[arg(long)]
    pub summary: Option<PathBuf>,
    /// `rerun.mode`: off, spawn (start a viewer), connect, save.
    #[arg(long, value_parser = parse_rerun)]
    pub rerun: Option<RerunMode>,
    /// `rerun.url` for connect.
    #[arg(long)]
    pub rerun_url: Option<String>,
    /// `rerun.path`: the .rrd file for save.
    #[arg(long)]
    pub rrd: Option<PathBuf>,
}

fn parse_control(s: &str) -> Result<ControlMode, String> {
    match s {
        "centralised" | "centralized" => Ok(ControlMode::Centralised),
        "decentralised" | "decentralized" => Ok(ControlMode::Decentralised),
        o => Err(format!("`{o}`: centralised or decentralised")),
    }
}

pub(super) fn parse_rerun(s: &str) -> Result<RerunMode, String> {
    match s {
        "off" => Ok(RerunMode::Off),
        "spawn" => Ok(RerunMode::Spawn),
        "connect" => Ok(RerunMode::Connect),
        "save" => Ok(RerunMode::Save),
        o => Err(format!("`{o}`: off, spawn, connect or save")),
    }
}

/// The file with the flags applied, validated, and the summary's folder made; a problem
/// names its line in the file unless a flag set the value.
pub fn config(a: &RunArgs) -> anyhow::Result<Config> {
    let text =
        swarmpilot_sitl::text_file::read(&a.config, FileConfig::MAX_BYTES).map_err(|error| {
            ConfigError::Io {
                path: a.config.clone(),
                error,
            }
        })?;
    let mut f = FileConfig::parse(&text, &a.config)?;
    let mut set = Vec::new();
    let d = &mut f.daemon;
    if let Some(p) = &a.policy {
        d.policy = p.clone();
        set.push("daemon.policy");
    }
    if let Some(m) = &a.map {
        d.map = Some(m.clone());
        set.push("daemon.map");
    }
    if let Some(c) = a.control {
        d.control = c;
        set.push("daemon.control");
    }
    if a.own.is_some() {
        d.own = a.own;
        set.push("daemon.own");
    }
    if let Some(t) = a.takeoff_alt {
        d.takeoff_alt = t;
        set.push("daemon.takeoff_alt");
    }
    if let Some(h) = a.cruise_headroom {
        d.cruise_headroom = h;
        set.push("daemon.cruise_headroom");
    }
    if a.tlog.is_some() {
        d.tlog = a.tlog.clone();
        set.push("daemon.tlog");
    }
    if a.summary.is_some() {
        d.summary = a.summary.clone();
        set.push("daemon.summary");
    }
    if let Some(m) = a.rerun {
        f.rerun.mode = m;
        set.push("rerun.mode");
    }
    if a.rerun_url.is_some() {
        f.rerun.url = a.rerun_url.clone();
        set.push("rerun.url");
    }
    if a.rrd.is_some() {
        f.rerun.path = a.rrd.clone();
        set.push("rerun.path");
        if a.rerun.is_none() {
            f.rerun.mode = RerunMode::Save;
        }
    }
    let cfg = Config::resolve(f, &a.config).map_err(|e| e.with_lines(&text, &set))?;
    if let Some(p) = &cfg.daemon.summary
        && let Err(e) = crate::outfile::check(p)
    {
        let problem = e.problem;
        let e = ConfigError::Invalid {
            path: a.config.clone(),
            problems: vec![("daemon.summary".into(), problem)],
            lines: vec![None],
        };
        return Err(e.with_lines(&text, &set).into());
    }
    Ok(cfg)
}

/// Runs the daemon and prints the summary.
pub fn run(a: &RunArgs) -> anyhow::Result<()> {
    let cfg = config(a)?;
    let summary_path = cfg.daemon.summary.clone();
    let s = crate::daemon::run_blocking(
        cfg,
        Arc::new(Control::default()),
        Arc::new(Bound::default()),
    )?;
    println!("{}", s.render());
    if let Some(p) = summary_path {
        write_json(&p, &s)?;
    }
    Ok(())
}

fn write_json(p: &Path, s: &crate::daemon::RunSummary) -> anyhow::Result<()> {
    Ok(crate::outfile::write(p, serde_json::to_string_pretty(s)?)?)
}
