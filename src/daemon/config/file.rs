//! The file's schema: each `swarm.toml` section as it is written, with its defaults, and
//! parsing that names the key of a type error.

use std::path::{Path, PathBuf};

use serde::{Deserialize, Serialize};

use super::ConfigError;
pub use crate::daemon::safety::{Geofence, SafetyConfig};

/// Who commands which vehicle.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum ControlMode {
    /// One process flies every vehicle.
    #[default]
    Centralised,
    /// This process commands only `daemon.own` and observes the others' telemetry.
    Decentralised,
}

/// What a vehicle does once at its goal.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum OnArrival {
    /// Hold at the goal for `arrival_hold_s`, then land there.
    #[default]
    Land,
    /// Hold at the goal until the daemon stops.
    Hold,
}

/// Where Rerun data goes.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum RerunMode {
    /// No visualisation.
    #[default]
    Off,
    /// Start a viewer (`rerun` on the PATH) and stream to it.
    Spawn,
    /// Stream to a running viewer at `rerun.url`.
    Connect,
    /// Write a `.rrd` file at `rerun.path`.
    Save,
}

/// `[daemon]`.
#[derive(Clone, Debug, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct DaemonSection {
    /// Centralised or decentralised control.
    pub control: ControlMode,
    /// Decentralised: the sysid this process commands.
    pub own: Option<u8>,
    /// Our MAVLink system id (component is always 191, onboard computer).
    pub sysid: u8,
    /// Model folder.
    pub policy: PathBuf,
    /// Scene file (the `sitl` format): obstacles, arena, geodetic origin.
    pub map: Option<PathBuf>,
    /// Origin of the shared frame `[lat, lon, alt]`; defaults to the map's.
    pub origin: Option<[f64; 3]>,
    /// Without a map or a geofence polygon: the flight area's `[north, east]` extent (m),
    /// centred on the origin (default 200 x 200).
    pub area: Option<[f32; 2]>,
    /// Take-off altitude above each vehicle's home (m).
    pub takeoff_alt: f32,
    /// How far (m) above the higher of its take-off altitude and its goal the policy may
    /// climb a drone: its braking layer stops it there, as at the fence's ceiling. `inf`
    /// leaves it the whole band, where a policy trained to overfly the obstacles lower
    /// than the band's top cruises near that top.
    pub cruise_headroom: f32,
    /// Control (policy) rate (Hz); must match the model's policy step.
    pub rate_hz: f32,
    /// Rate asked of each vehicle's position streams (Hz).
    pub position_hz: f32,
    /// What a vehicle does at its goal.
    pub on_arrival: OnArrival,
    /// Seconds held at the goal before landing.
    pub arrival_hold_s: f32,
    /// Vehicles not ready after this many seconds are left out (s).
    pub start_timeout_s: f32,
    /// The run ends (holding, then landing everything) after this long in flight (s).
    pub mission_timeout_s: f32,
    /// Record every MAVLink frame in and out here.
    pub tlog: Option<PathBuf>,
    /// Write the run summary as JSON here.
    pub summary: Option<PathBuf>,
    /// Write every tick's observations here, as the policy read them (JSON lines: per
    /// vehicle its phase, the autopilot clock of its position, the action the policy gave
    /// it, and its `[1 + n][D]` tokens), to compare flight with training.
    pub obs_log: Option<PathBuf>,
}

impl Default for DaemonSection {
    fn default() -> Self {
        Self {
            control: ControlMode::Centralised,
            own: None,
            sysid: 245,
            policy: "models/dtppo".into(),
            map: None,
            origin: None,
            area: None,
            takeoff_alt: 5.0,
            cruise_headroom: 1.0,
            rate_hz: 10.0,
            position_hz: 20.0,
            on_arrival: OnArrival::Land,
            arrival_hold_s: 2.0,
            start_timeout_s: 30.0,
            mission_timeout_s: 300.0,
            tlog: None,
            summary: None,
            obs_log: None,
        }
    }
}

/// What a vehicle does when the daemon stops commanding it (it died, or the link did).
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum CompanionLoss {
    /// Hold position (PX4 AUTO.LOITER); ArduPilot has none and is refused.
    Hold,
    /// Land where it is.
    #[default]
    Land,
    /// Return home and land.
    Rtl,
}

/// `[failsafe]`: the companion-loss behaviour the daemon sets on every vehicle at start.
#[derive(Clone, Debug, Serialize, Deserialize, PartialEq)]
#[serde(deny_unknown_fields, default)]
pub struct FailsafeSection {
    /// What a vehicle does when the daemon goes silent.
    pub on_companion_loss: CompanionLoss,
    /// Fly a vehicle whose failsafe cannot be set as asked (left as it is, which may hover
    /// forever or drift); refused otherwise, naming the parameter.
    pub accept_unsafe_failsafe: bool,
    /// The longest a vehicle may wait after the daemon goes silent before it acts (s): a
    /// vehicle whose loss timeout (PX4 COM_OF_LOSS_T, ArduPilot FS_GCS_TIMEOUT) is longer
    /// is refused.
    pub max_reaction_s: f32,
}

impl Default for FailsafeSection {
    fn default() -> Self {
        Self {
            on_companion_loss: CompanionLoss::default(),
            accept_unsafe_failsafe: false,
            max_reaction_s: 10.0,
        }
    }
}

/// `[signing]`, or a vehicle's `signing`: MAVLink 2 signing of everything sent on the
/// link, and only correctly signed, fresh frames accepted from it. Exactly one of the
/// three keys.
#[derive(Clone, Debug, Default, Serialize, Deserialize, PartialEq)]
#[serde(deny_unknown_fields)]
pub struct SigningSection {
    /// The 32-byte secret key as 64 hex digits.
    pub key: Option<String>,
    /// A passphrase; the key is SHA-256 of it, as MAVProxy's `signing setup` makes it.
    pub passphrase: Option<String>,
    /// A file holding the 64 hex digits (keeps the secret out of swarm.toml).
    pub key_file: Option<PathBuf>,
}

/// `[rerun]`.
#[derive(Clone, Debug, Default, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct RerunSection {
    /// Where data goes.
    pub mode: RerunMode,
    /// `connect`: the viewer's gRPC url (default `rerun+http://127.0.0.1:9876/proxy`).
    pub url: Option<String>,
    /// `save`: the `.rrd` file.
    pub path: Option<PathBuf>,
}

/// A goal: shared-frame metres or geodetic.
#[derive(Clone, Debug, Serialize, Deserialize, PartialEq)]
#[serde(
    untagged,
    expecting = "a goal: { ned = [north, east, down] } (3 numbers, m) or { lat = .., lon = .., alt = .. } (deg, deg, m AMSL)"
)]
pub enum GoalSpec {
    /// `{ ned = [north, east, down] }` in the shared frame (m).
    Ned {
        /// North, east, down (m).
        ned: [f32; 3],
    },
    /// `{ lat = .., lon = .., alt = .. }` (deg, deg, m AMSL).
    Geo {
        /// Latitude (deg).
        lat: f64,
        /// Longitude (deg).
        lon: f64,
        /// Altitude AMSL (m).
        alt: f64,
    },
}

/// `[[vehicle]]`.
#[derive(Clone, Debug, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct VehicleSection {
    /// Display name (default `uav<sysid>`).
    pub name: Option<String>,
    /// Endpoint string.
    pub endpoint: String,
    /// The vehicle's MAVLink system id.
    pub sysid: u8,
    /// Where it flies.
    pub goal: GoalSpec,
    /// Its own take-off altitude (m above home), instead of `daemon.takeoff_alt`.
    pub takeoff_alt: Option<f32>,
    /// Its own signing key, instead of `[signing]`'s.
    pub signing: Option<SigningSection>,
}

/// The file as written.
#[derive(Clone, Debug, Default, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct FileConfig {
    /// `[daemon]`: the policy, rates, control mode, outputs.
    #[serde(default)]
    pub daemon: DaemonSection,
    /// `[safety]`: the shields, limits and geofence.
    #[serde(default)]
    pub safety: SafetyConfig,
    /// `[rerun]`: where the run is shown or saved.
    #[serde(default)]
    pub rerun: RerunSection,
    /// `[failsafe]`: what each vehicle does when the daemon stops.
    #[serde(default)]
    pub failsafe: FailsafeSection,
    /// `[signing]`: every vehicle's link signed with this key (a vehicle may have its own).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub signing: Option<SigningSection>,
    /// `[[vehicle]]`.
    #[serde(default, rename = "vehicle")]
    pub vehicles: Vec<VehicleSection>,
}

impl FileConfig {
    /// The largest daemon file read (bytes): thousands of vehicles' sections.
    pub const MAX_BYTES: u64 = 16 << 20;

    /// Reads and parses `path`; type errors name the key.
    pub fn read(path: &Path) -> Result<Self, ConfigError> {
        let text = swarmpilot_sitl::text_file::read(path, Self::MAX_BYTES).map_err(|error| {
            ConfigError::Io {
                path: path.into(),
                error,
            }
        })?;
        Self::parse(&text, path)
    }

    /// The most `[[vehicle]]` sections a file may hold: each needs a sysid of its own in
    /// 1-255 that is not `daemon.sysid`'s.
    pub const MAX_VEHICLES: usize = 254;

    /// Parses `text` (read from `path`); more than [`Self::MAX_VEHICLES`] vehicles are
    /// refused here, before anything is checked per vehicle.
    pub fn parse(text: &str, path: &Path) -> Result<Self, ConfigError> {
        let de = toml::Deserializer::parse(text).map_err(|e| ConfigError::Parse {
            path: path.into(),
            at: at(text, e.span()),
            key: String::new(),
            message: e.message().to_string(),
        })?;
        let f: Self = serde_path_to_error::deserialize(de).map_err(|e| ConfigError::Parse {
            path: path.into(),
            at: at(text, e.inner().span()),
            key: e.path().to_string(),
            message: e.inner().message().to_string(),
        })?;
        if f.vehicles.len() > Self::MAX_VEHICLES {
            let key = format!("vehicle[{}]", Self::MAX_VEHICLES);
            let line = swarmpilot_sitl::toml_line::line_of(text, &key);
            return Err(ConfigError::Invalid {
                path: path.into(),
                problems: vec![(
                    key,
                    format!(
                        "{} [[vehicle]] sections: a swarm has at most {} (each needs its own \
                         sysid in 1-255, not daemon.sysid); this is the first one too many",
                        f.vehicles.len(),
                        Self::MAX_VEHICLES
                    ),
                )],
                lines: vec![line],
            });
        }
        Ok(f)
    }
}

/// `:LINE:COLUMN` (1-based) of a byte span's start in `text`, or nothing.
fn at(text: &str, span: Option<std::ops::Range<usize>>) -> String {
    let Some(start) = span.map(|s| s.start.min(text.len())) else {
        return String::new();
    };
    let before = text.get(..start).unwrap_or(text);
    let line = before.matches('\n').count() + 1;
    let col = before.rsplit('\n').next().map_or(0, |l| l.chars().count()) + 1;
    format!(":{line}:{col}")
}
