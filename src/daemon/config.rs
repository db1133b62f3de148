//! The daemon's configuration (`swarm.toml`): read, overridden by flags, validated whole
//! before anything connects, every problem reported with its key.

use std::path::{Path, PathBuf};

use serde::{Deserialize, Serialize};
use swarmpilot_sitl::Vec3;
use swarmpilot_sitl::scene::{GeoOrigin, Scene};

use super::endpoint::Endpoint;
use super::frame::GeoFrame;

/// Why a configuration cannot be used.
#[derive(Debug, thiserror::Error)]
pub enum ConfigError {
    /// The file cannot be read.
    #[error("{path}: {source}")]
    Io {
        /// The file.
        path: PathBuf,
        /// The cause.
        source: std::io::Error,
    },
    /// The file is not valid TOML or a value has the wrong type.
    #[error("{path}: `{key}`: {message}")]
    Parse {
        /// The file.
        path: PathBuf,
        /// Dotted key of the offending value.
        key: String,
        /// What is wrong.
        message: String,
    },
    /// Values are individually well formed but do not make a usable swarm.
    #[error("{path}: {} problem(s):\n{}", .problems.len(), .problems.iter().map(|(k, m)| format!("  `{k}`: {m}")).collect::<Vec<_>>().join("\n"))]
    Invalid {
        /// The file (or `<flags>`).
        path: PathBuf,
        /// `(key, problem)` pairs, in file order.
        problems: Vec<(String, String)>,
    },
}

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
    /// Take-off altitude above each vehicle's home (m).
    pub takeoff_alt: f32,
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
            takeoff_alt: 5.0,
            rate_hz: 10.0,
            position_hz: 20.0,
            on_arrival: OnArrival::Land,
            arrival_hold_s: 2.0,
            start_timeout_s: 30.0,
            mission_timeout_s: 300.0,
            tlog: None,
            summary: None,
        }
    }
}

/// `[safety]`: the layer between the policy and the wire.
#[derive(Clone, Debug, Serialize, Deserialize, PartialEq)]
#[serde(deny_unknown_fields, default)]
pub struct SafetyConfig {
    /// Horizontal speed limit (m/s).
    pub max_speed_h: f32,
    /// Vertical speed limit (m/s).
    pub max_speed_v: f32,
    /// Minimum separation between drones, centre to centre (m).
    pub min_separation: f32,
    /// Minimum distance from obstacle surfaces (m).
    pub obstacle_margin: f32,
    /// How far ahead the drone-drone shield predicts (s); inside a margin, how fast the
    /// shields push back out (margin depth / horizon).
    pub horizon_s: f32,
    /// Deceleration the obstacle and fence shields count on (m/s^2); below the slowest
    /// airframe's limit, so a drone can always brake as assumed.
    pub brake_accel: f32,
    /// Time from a setpoint being computed to the airframe braking (s): control tick,
    /// telemetry age, link and autopilot latency, with room to spare.
    pub reaction_s: f32,
    /// The autopilot's velocity time constant (s): how long its velocity takes to follow
    /// a setpoint (63%); the shields lead their setpoints by it.
    pub response_s: f32,
    /// Position telemetry older than this makes a vehicle stale: it is not commanded (s).
    pub telemetry_timeout_s: f32,
    /// No frame for this long: the link is lost (s).
    pub link_timeout_s: f32,
    /// A policy output older than this is not sent (s).
    pub policy_timeout_s: f32,
    /// Stale or quarantined vehicles count as static obstacles of this radius (m).
    pub stale_radius: f32,
    /// The separation, obstacle and fence shields (speed clamps, NaN repair and staleness
    /// rules always apply). Off only to measure what the policy alone flies, in
    /// simulation (`eval --via-mavlink N --unshielded`); never on real vehicles.
    pub shields: bool,
    /// The geofence.
    pub geofence: Geofence,
}

impl Default for SafetyConfig {
    fn default() -> Self {
        Self {
            max_speed_h: 5.0,
            max_speed_v: 2.0,
            min_separation: 1.5,
            obstacle_margin: 0.6,
            horizon_s: 1.0,
            brake_accel: 3.0,
            reaction_s: 0.4,
            response_s: 0.45,
            telemetry_timeout_s: 0.5,
            link_timeout_s: 1.0,
            policy_timeout_s: 0.25,
            stale_radius: 3.0,
            shields: true,
            geofence: Geofence::default(),
        }
    }
}

/// `[safety.geofence]`: a horizontal region and an altitude band (shared frame).
#[derive(Clone, Debug, Serialize, Deserialize, PartialEq)]
#[serde(deny_unknown_fields, default)]
pub struct Geofence {
    /// Horizontal polygon `[[north, east], ...]` (m); empty = the map's arena box.
    pub polygon: Vec<[f32; 2]>,
    /// Lowest altitude above the frame origin (m); `None` = the arena floor.
    pub alt_min: Option<f32>,
    /// Highest altitude (m); `None` = the arena ceiling.
    pub alt_max: Option<f32>,
    /// Keep this far inside the fence (m).
    pub margin: f32,
}

impl Default for Geofence {
    fn default() -> Self {
        Self {
            polygon: Vec::new(),
            alt_min: None,
            alt_max: None,
            margin: 1.0,
        }
    }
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
#[serde(untagged)]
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
}

/// The file as written.
#[derive(Clone, Debug, Default, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct FileConfig {
    /// `[daemon]`.
    #[serde(default)]
    pub daemon: DaemonSection,
    /// `[safety]`.
    #[serde(default)]
    pub safety: SafetyConfig,
    /// `[rerun]`.
    #[serde(default)]
    pub rerun: RerunSection,
    /// `[[vehicle]]`.
    #[serde(default, rename = "vehicle")]
    pub vehicles: Vec<VehicleSection>,
}

impl FileConfig {
    /// Reads and parses `path`; type errors name the key.
    pub fn read(path: &Path) -> Result<Self, ConfigError> {
        let text = std::fs::read_to_string(path).map_err(|source| ConfigError::Io {
            path: path.into(),
            source,
        })?;
        Self::parse(&text, path)
    }

    /// Parses `text` (read from `path`).
    pub fn parse(text: &str, path: &Path) -> Result<Self, ConfigError> {
        let de = toml::Deserializer::parse(text).map_err(|e| ConfigError::Parse {
            path: path.into(),
            key: String::new(),
            message: e.message().to_string(),
        })?;
        serde_path_to_error::deserialize(de).map_err(|e| ConfigError::Parse {
            path: path.into(),
            key: e.path().to_string(),
            message: e.inner().message().to_string(),
        })
    }
}

/// One vehicle, resolved.
#[derive(Clone, Debug)]
pub struct VehicleConfig {
    /// Display name.
    pub name: String,
    /// Endpoint.
    pub endpoint: Endpoint,
    /// Expected sysid.
    pub sysid: u8,
    /// Goal in the shared frame (NED, m).
    pub goal: Vec3,
    /// This process commands it (false: observed only, decentralised).
    pub commanded: bool,
    /// Take-off altitude above home (m).
    pub takeoff_alt: f32,
}

/// A validated configuration, ready to run.
#[derive(Clone, Debug)]
pub struct Config {
    /// `[daemon]` as given.
    pub daemon: DaemonSection,
    /// `[safety]`.
    pub safety: SafetyConfig,
    /// `[rerun]`.
    pub rerun: RerunSection,
    /// The vehicles, in file order.
    pub vehicles: Vec<VehicleConfig>,
    /// The map (an empty arena when none is given).
    pub map: Scene,
    /// The shared frame.
    pub frame: GeoFrame,
}

impl Config {
    /// Validates `file` (read from `path`) and resolves goals, the map and the frame.
    /// Every problem found is reported, with its key.
    pub fn resolve(file: FileConfig, path: &Path) -> Result<Self, ConfigError> {
        let mut p: Vec<(String, String)> = Vec::new();
        let d = &file.daemon;
        let map = match &d.map {
            Some(m) => match swarmpilot_sitl::scene::file::load(m) {
                Ok(s) => Some(s),
                Err(e) => {
                    p.push(("daemon.map".into(), e.to_string()));
                    None
                }
            },
            None => None,
        };
        let origin = match (d.origin, &map) {
            (Some([lat, lon, alt]), _) => {
                if !(lat.abs() <= 90.0 && lon.abs() <= 180.0 && alt.is_finite()) {
                    p.push((
                        "daemon.origin".into(),
                        "expected [lat, lon, alt] in degrees and metres".into(),
                    ));
                }
                GeoOrigin { lat, lon, alt }
            }
            (None, Some(m)) => m.origin,
            (None, None) => GeoOrigin::default(),
        };
        if !d.policy.join("model.toml").is_file() {
            p.push((
                "daemon.policy".into(),
                format!("{} has no model.toml", d.policy.display()),
            ));
        }
        let pos = |k: &str, v: f32, p: &mut Vec<(String, String)>| {
            if !(v.is_finite() && v > 0.0) {
                p.push((k.into(), format!("must be a positive number, got {v}")));
            }
        };
        pos("daemon.takeoff_alt", d.takeoff_alt, &mut p);
        if !(1.0..=200.0).contains(&d.position_hz) {
            p.push((
                "daemon.position_hz".into(),
                format!("{} Hz: must be in 1-200 Hz", d.position_hz),
            ));
        }
        pos("daemon.arrival_hold_s", d.arrival_hold_s + 1e-6, &mut p);
        pos("daemon.start_timeout_s", d.start_timeout_s, &mut p);
        pos("daemon.mission_timeout_s", d.mission_timeout_s, &mut p);
        if !(2.5..=50.0).contains(&d.rate_hz) {
            p.push((
                "daemon.rate_hz".into(),
                format!(
                    "{} Hz: must be in 2.5-50 Hz (PX4 needs setpoints above 2 Hz)",
                    d.rate_hz
                ),
            ));
        }
        let s = &file.safety;
        for (k, v) in [
            ("safety.max_speed_h", s.max_speed_h),
            ("safety.max_speed_v", s.max_speed_v),
            ("safety.min_separation", s.min_separation),
            ("safety.obstacle_margin", s.obstacle_margin),
            ("safety.horizon_s", s.horizon_s),
            ("safety.brake_accel", s.brake_accel),
            ("safety.reaction_s", s.reaction_s),
            ("safety.response_s", s.response_s),
            ("safety.telemetry_timeout_s", s.telemetry_timeout_s),
            ("safety.link_timeout_s", s.link_timeout_s),
            ("safety.policy_timeout_s", s.policy_timeout_s),
            ("safety.stale_radius", s.stale_radius),
        ] {
            pos(k, v, &mut p);
        }
        let g = &s.geofence;
        if !g.polygon.is_empty() && g.polygon.len() < 3 {
            p.push((
                "safety.geofence.polygon".into(),
                "needs at least 3 vertices".into(),
            ));
        }
        if g.polygon.iter().flatten().any(|v| !v.is_finite()) {
            p.push((
                "safety.geofence.polygon".into(),
                "vertices must be finite".into(),
            ));
        }
        if let (Some(lo), Some(hi)) = (g.alt_min, g.alt_max)
            && lo >= hi
        {
            p.push((
                "safety.geofence.alt_min".into(),
                format!("{lo} m is not below alt_max {hi} m"),
            ));
        }
        match file.rerun.mode {
            RerunMode::Save if file.rerun.path.is_none() => {
                p.push(("rerun.path".into(), "mode = \"save\" needs a path".into()))
            }
            _ => {}
        }
        if file.vehicles.is_empty() {
            p.push(("vehicle".into(), "no [[vehicle]] given".into()));
        }
        let frame = GeoFrame::new(origin);
        let mut vehicles = Vec::new();
        for (i, v) in file.vehicles.iter().enumerate() {
            let key = |f: &str| format!("vehicle[{i}].{f}");
            let endpoint = match v.endpoint.parse::<Endpoint>() {
                Ok(e) => Some(e),
                Err(e) => {
                    p.push((key("endpoint"), e));
                    None
                }
            };
            if v.sysid == 0 {
                p.push((key("sysid"), "0 is the broadcast id".into()));
            }
            if let Some(j) = file.vehicles[..i].iter().position(|o| o.sysid == v.sysid) {
                p.push((key("sysid"), format!("{} is also vehicle[{j}]'s", v.sysid)));
            }
            // Port 0 lets the OS choose, so two of them never clash.
            if !v.endpoint.ends_with(":0")
                && let Some(j) = file.vehicles[..i]
                    .iter()
                    .position(|o| o.endpoint == v.endpoint)
            {
                p.push((key("endpoint"), format!("also vehicle[{j}]'s endpoint")));
            }
            let goal = match v.goal {
                GoalSpec::Ned { ned } => Vec3::from_array(ned),
                GoalSpec::Geo { lat, lon, alt } => frame.to_ned(lat, lon, alt),
            };
            if !goal.is_finite() || goal.length() > 10_000.0 {
                p.push((
                    key("goal"),
                    "must be finite and within 10 km of the origin".into(),
                ));
            }
            if let Some(m) = &map {
                let a = m.arena;
                let inside = goal.x >= 0.0
                    && goal.y >= 0.0
                    && goal.x <= a.size_x
                    && goal.y <= a.size_y
                    && -goal.z >= a.floor
                    && -goal.z <= a.ceiling;
                if !inside {
                    p.push((
                        key("goal"),
                        format!(
                            "({:.1}, {:.1}, {:.1}) lies outside the map's arena (0-{} m N, 0-{} m E, {}-{} m up)",
                            goal.x, goal.y, goal.z, a.size_x, a.size_y, a.floor, a.ceiling
                        ),
                    ));
                }
            }
            let takeoff_alt = v.takeoff_alt.unwrap_or(d.takeoff_alt);
            if !(takeoff_alt.is_finite() && takeoff_alt > 0.5) {
                p.push((
                    key("takeoff_alt"),
                    format!("{takeoff_alt} m: must be above 0.5 m"),
                ));
            }
            let commanded = match d.control {
                ControlMode::Centralised => true,
                ControlMode::Decentralised => d.own == Some(v.sysid),
            };
            if let Some(endpoint) = endpoint {
                vehicles.push(VehicleConfig {
                    name: v.name.clone().unwrap_or_else(|| format!("uav{}", v.sysid)),
                    endpoint,
                    sysid: v.sysid,
                    goal,
                    commanded,
                    takeoff_alt,
                });
            }
        }
        if d.control == ControlMode::Decentralised {
            match d.own {
                None => p.push((
                    "daemon.own".into(),
                    "decentralised control needs the sysid this process commands".into(),
                )),
                Some(o) if !file.vehicles.iter().any(|v| v.sysid == o) => {
                    p.push(("daemon.own".into(), format!("no [[vehicle]] has sysid {o}")))
                }
                _ => {}
            }
        }
        if !p.is_empty() {
            return Err(ConfigError::Invalid {
                path: path.into(),
                problems: p,
            });
        }
        let map = map.unwrap_or_else(|| Scene {
            name: "no map".into(),
            kind: None,
            density: None,
            seed: None,
            arena: swarmpilot_sitl::geometry::Arena::square(100.0),
            origin,
            obstacles: Vec::new(),
            starts: Vec::new(),
            goals: Vec::new(),
        });
        Ok(Self {
            daemon: file.daemon,
            safety: file.safety,
            rerun: file.rerun,
            vehicles,
            map,
            frame,
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn policy_dir() -> String {
        format!(
            "{}/tests/fixtures/models/tiny-dtppo",
            env!("CARGO_MANIFEST_DIR")
        )
    }

    #[test]
    fn a_good_file_resolves() {
        let text = format!(
            r#"
            [daemon]
            policy = "{}"
            [[vehicle]]
            endpoint = "udpin:127.0.0.1:14540"
            sysid = 1
            goal = {{ ned = [10.0, 20.0, -5.0] }}
            [[vehicle]]
            endpoint = "tcpout:127.0.0.1:5760"
            sysid = 2
            goal = {{ lat = 47.3980, lon = 8.5456, alt = 494.0 }}
            "#,
            policy_dir()
        );
        let f = FileConfig::parse(&text, Path::new("swarm.toml")).unwrap();
        let c = Config::resolve(f, Path::new("swarm.toml")).unwrap();
        assert_eq!(c.vehicles.len(), 2);
        assert_eq!(c.vehicles[0].goal, Vec3::new(10.0, 20.0, -5.0));
        assert_eq!(c.vehicles[1].name, "uav2");
        // 0.000258 deg north of the default origin is 28.7 m; 6 m above it is z = -6.
        let g = c.vehicles[1].goal;
        assert!(
            (g.x - 28.7).abs() < 0.2 && g.y.abs() < 1.0 && (g.z + 6.0).abs() < 0.1,
            "{g}"
        );
        assert!(c.vehicles.iter().all(|v| v.commanded));
    }

    #[test]
    fn the_example_configurations_are_valid() {
        let root = Path::new(env!("CARGO_MANIFEST_DIR"));
        for name in ["sitl.toml", "px4-sitl.toml", "ardupilot-sitl.toml"] {
            let path = root.join("examples").join(name);
            let mut f = FileConfig::read(&path).unwrap();
            // Paths in the examples are relative to the checkout; the SITL example's map is
            // generated by the user first.
            f.daemon.policy = root.join(&f.daemon.policy);
            f.daemon.map = None;
            let c = Config::resolve(f, &path).unwrap_or_else(|e| panic!("{e}"));
            assert!(c.vehicles.len() >= 3, "{name}");
        }
    }

    #[test]
    fn type_errors_name_the_key() {
        let e =
            FileConfig::parse("[daemon]\nrate_hz = \"fast\"\n", Path::new("s.toml")).unwrap_err();
        assert!(e.to_string().contains("daemon.rate_hz"), "{e}");
        let e = FileConfig::parse("[safety]\nmax_sped_h = 3.0\n", Path::new("s.toml")).unwrap_err();
        assert!(e.to_string().contains("max_sped_h"), "{e}");
    }

    #[test]
    fn every_problem_is_reported_with_its_key() {
        let text = r#"
            [daemon]
            policy = "/nonexistent"
            rate_hz = 1.0
            control = "decentralised"
            [safety]
            max_speed_h = -1.0
            [rerun]
            mode = "save"
            [[vehicle]]
            endpoint = "udpin:nowhere"
            sysid = 1
            goal = { ned = [0.0, 0.0, -5.0] }
            [[vehicle]]
            endpoint = "udpin:127.0.0.1:1"
            sysid = 1
            goal = { ned = [1e9, 0.0, -5.0] }
        "#;
        let f = FileConfig::parse(text, Path::new("s.toml")).unwrap();
        let ConfigError::Invalid { problems, .. } =
            Config::resolve(f, Path::new("s.toml")).unwrap_err()
        else {
            panic!("expected Invalid");
        };
        let keys: Vec<&str> = problems.iter().map(|(k, _)| k.as_str()).collect();
        for k in [
            "daemon.policy",
            "daemon.rate_hz",
            "safety.max_speed_h",
            "rerun.path",
            "vehicle[0].endpoint",
            "vehicle[1].sysid",
            "vehicle[1].goal",
            "daemon.own",
        ] {
            assert!(keys.contains(&k), "{k} missing from {keys:?}");
        }
    }
}
