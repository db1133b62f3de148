//! `swarmpilot sitl`: the built-in MAVLink SITL, one PX4- or ArduPilot-like autopilot per drone.

use std::net::IpAddr;
use std::path::PathBuf;
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};

use anyhow::{Context, bail};
use clap::Args;
use swarmpilot_sitl::autopilot::{AutopilotConfig, FailsafeAction, Flavour, Sitl, SitlConfig};
use swarmpilot_sitl::dynamics::ParamRanges;
use swarmpilot_sitl::geometry::Arena;
use swarmpilot_sitl::scene::{GeoOrigin, SceneSpec, file, generate};

use super::args::SceneArgs;
use crate::signing::{parse_key_hex, passphrase_key};

/// `swarmpilot sitl` flags.
#[derive(Debug, Args)]
pub struct SitlArgs {
    /// The scene (drones start on the ground below its start positions).
    #[command(flatten)]
    pub scene: SceneArgs,
    /// Autopilot flavour: px4 (UDP) or ardupilot (TCP).
    #[arg(long, default_value = "px4", value_parser = |s: &str| s.parse::<Flavour>())]
    pub flavour: Flavour,
    /// Simulation speed-up over real time.
    #[arg(long, default_value_t = 1.0)]
    pub speed: f64,
    /// Address to bind and to send to.
    #[arg(long, default_value = "127.0.0.1")]
    pub host: IpAddr,
    /// PX4: drone i sends to this port + i. ArduPilot: drone i serves TCP on this + 10 i.
    /// Default 14540 (PX4) or 5760 (ArduPilot).
    #[arg(long)]
    pub base_port: Option<u16>,
    /// PX4: drone i listens on this port + i (default 14580; 0 lets the OS choose).
    #[arg(long, default_value_t = 14580)]
    pub listen_port: u16,
    /// MAV_SYS_ID of drone 0.
    #[arg(long, default_value_t = 1)]
    pub sysid: u8,
    /// Geodetic origin of the scene as LAT,LON,ALT (overrides the scene's).
    #[arg(long, value_parser = parse_origin)]
    pub origin: Option<GeoOrigin>,
    /// Record all MAVLink traffic to this tlog.
    #[arg(long)]
    pub tlog: Option<PathBuf>,
    /// Require MAVLink 2 signing with this 32-byte key (64 hex digits).
    #[arg(long, conflicts_with = "signing_passphrase")]
    pub signing_key: Option<String>,
    /// Require signing with the key SHA-256(passphrase), as MAVProxy's `signing setup` does.
    #[arg(long)]
    pub signing_passphrase: Option<String>,
    /// Collisions are only counted; drones do not crash.
    #[arg(long)]
    pub no_crash: bool,
    /// PX4 offboard-loss action: hold, land, return, or position (COM_OBL_RC_ACT 0, PX4's
    /// own default, which without RC sinks without holding position).
    #[arg(long, default_value = "hold", value_parser = parse_action)]
    pub offboard_loss_action: FailsafeAction,
    /// PX4 offboard-loss timeout, s (COM_OF_LOSS_T).
    #[arg(long, default_value_t = 1.0)]
    pub offboard_loss_timeout: f32,
    /// Stop after this many simulated seconds (default: run until Ctrl-C).
    #[arg(long)]
    pub duration: Option<f64>,
}

fn parse_origin(s: &str) -> Result<GeoOrigin, String> {
    let v: Vec<f64> = s
        .split(',')
        .map(|x| x.trim().parse::<f64>())
        .collect::<Result<_, _>>()
        .map_err(|e| format!("origin `{s}`: {e}"))?;
    match v[..] {
        [lat, lon, alt] if lat.abs() <= 90.0 && lon.abs() <= 180.0 && alt.is_finite() => {
            Ok(GeoOrigin { lat, lon, alt })
        }
        _ => Err(format!(
            "origin `{s}`: expected LAT,LON,ALT with |lat| <= 90 and |lon| <= 180"
        )),
    }
}

fn parse_action(s: &str) -> Result<FailsafeAction, String> {
    match s {
        "hold" => Ok(FailsafeAction::Hold),
        "land" => Ok(FailsafeAction::Land),
        "return" | "rtl" => Ok(FailsafeAction::Return),
        "position" => Ok(FailsafeAction::Degrade),
        o => Err(format!(
            "unknown failsafe action `{o}`: hold, land, return or position"
        )),
    }
}

/// Slowest and fastest simulation speed-ups.
const MIN_SPEED: f64 = 0.01;
const MAX_SPEED: f64 = 1000.0;
/// The longest `--duration` in wall-clock seconds (a year).
const MAX_WALL_S: f64 = 3.2e7;

/// Refuses port numbers that would run past 65535 for the last drone.
fn check_ports(flavour: Flavour, n: usize, base: u16, listen: u16) -> anyhow::Result<()> {
    let last = |first: u16, step: usize| usize::from(first) + step * (n - 1);
    let step = match flavour {
        Flavour::Px4 => 1,
        Flavour::ArduPilot => 10,
    };
    if last(base, step) > usize::from(u16::MAX) {
        bail!(
            "--base-port {base}: drone {} would need port {}, past 65535",
            n - 1,
            last(base, step)
        );
    }
    if flavour == Flavour::Px4 && listen != 0 && last(listen, 1) > usize::from(u16::MAX) {
        bail!(
            "--listen-port {listen}: drone {} would need port {}, past 65535",
            n - 1,
            last(listen, 1)
        );
    }
    Ok(())
}

/// Validates the flags into a SITL configuration.
pub fn config(a: &SitlArgs) -> anyhow::Result<SitlConfig> {
    if !(MIN_SPEED..=MAX_SPEED).contains(&a.speed) {
        bail!("--speed: must be {MIN_SPEED}-{MAX_SPEED}, got {}", a.speed);
    }
    if let Some(d) = a.duration
        && !(d > 0.0 && d / a.speed <= MAX_WALL_S)
    {
        bail!(
            "--duration: must be positive and at most {MAX_WALL_S} s of wall time at this --speed, got {d}"
        );
    }
    if !(a.offboard_loss_timeout > 0.0 && a.offboard_loss_timeout <= 60.0) {
        bail!(
            "--offboard-loss-timeout: must be above 0 and at most 60 s (PX4's COM_OF_LOSS_T range), got {}",
            a.offboard_loss_timeout
        );
    }
    let mut scene = match &a.scene.scene_file {
        Some(p) => a.scene.file_drones(file::load(p)?, p)?,
        None => generate(&SceneSpec {
            arena: Arena::square(a.scene.arena),
            ..SceneSpec::new(
                a.scene.scene,
                a.scene.density,
                a.scene.drones(),
                a.scene.seed,
            )
        })?,
    };
    if let Some(o) = a.origin {
        scene.origin = o;
    }
    let n = scene.drones();
    let base = a.base_port.unwrap_or(match a.flavour {
        Flavour::Px4 => 14540,
        Flavour::ArduPilot => 5760,
    });
    check_ports(a.flavour, n, base, a.listen_port)?;
    let endpoints = SitlConfig::conventional_endpoints(a.flavour, n, a.host, base, a.listen_port);
    let signing_key = match (&a.signing_key, &a.signing_passphrase) {
        (Some(k), _) => Some(parse_key_hex(k).map_err(|e| anyhow::anyhow!("--signing-key: {e}"))?),
        (None, Some(p)) => Some(passphrase_key(p)),
        (None, None) => None,
    };
    Ok(SitlConfig {
        flavour: a.flavour,
        scene,
        endpoints,
        speed: a.speed,
        sysid_base: a.sysid,
        signing_key,
        tlog: a.tlog.clone(),
        autopilot: AutopilotConfig {
            crash_on_collision: !a.no_crash,
            offboard_loss_action: a.offboard_loss_action,
            offboard_loss_timeout: a.offboard_loss_timeout,
            ..AutopilotConfig::default()
        },
        dynamics: ParamRanges::default(),
        seed: a.scene.seed,
    })
}

/// Runs the SITL until Ctrl-C (or `--duration`).
pub fn run(a: &SitlArgs) -> anyhow::Result<()> {
    let cfg = config(a)?;
    let flavour = cfg.flavour;
    let scene_name = cfg.scene.name.clone();
    let sitl = Sitl::bind(cfg)?;
    println!(
        "swarmpilot sitl: scene `{scene_name}`, {flavour:?} flavour, speed x{}",
        a.speed
    );
    println!("{:>5} {:>5}  endpoint", "drone", "sysid");
    for (i, ep) in sitl.endpoints().iter().enumerate() {
        println!("{i:>5} {:>5}  {ep}", usize::from(a.sysid) + i);
    }
    let stop = Arc::new(AtomicBool::new(false));
    let flag = stop.clone();
    ctrlc::set_handler(move || flag.store(true, Ordering::SeqCst))
        .context("cannot install the Ctrl-C handler")?;
    if let Some(d) = a.duration {
        let flag = stop.clone();
        let wall = d / a.speed;
        std::thread::spawn(move || {
            std::thread::sleep(std::time::Duration::from_secs_f64(wall));
            flag.store(true, Ordering::SeqCst);
        });
    }
    let handle = sitl.spawn();
    while !stop.load(Ordering::SeqCst) {
        std::thread::sleep(std::time::Duration::from_millis(50));
    }
    let report = handle.stop();
    println!("stopped; per drone: mode, armed, frames in/out, refused input");
    for r in report {
        let l = r.link;
        let dropped = l.truncated
            + l.bad_crc
            + l.unknown_id
            + l.undecodable
            + l.bad_flags
            + l.unsigned_rejected
            + l.bad_signature
            + l.replayed;
        println!(
            "  sysid {:>3}: {:<12} armed={} crashed={} in={} out={} dropped_frames={} garbage_bytes={} collisions={}",
            r.sysid,
            r.mode,
            r.armed,
            r.crashed(),
            l.frames,
            l.sent,
            dropped,
            l.garbage_bytes,
            r.counters.obstacle_collisions + r.counters.drone_collisions
        );
    }
    Ok(())
}
