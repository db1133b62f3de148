//! The daemon's configuration (`swarm.toml`): read, overridden by flags, validated whole
//! before anything connects, every problem reported with its key. The sections as written
//! are in [`file`]; this module resolves them into a [`Config`].

use std::path::{Path, PathBuf};

use swarmpilot_sitl::Vec3;
use swarmpilot_sitl::geometry::Arena;
use swarmpilot_sitl::scene::{GeoOrigin, Scene};

mod area;
mod checks;
mod file;

pub use file::{
    CompanionLoss, ControlMode, DaemonSection, FailsafeSection, FileConfig, Geofence, GoalSpec,
    OnArrival, RerunMode, RerunSection, SafetyConfig, SigningSection, VehicleSection,
};

use super::endpoint::Endpoint;
use super::frame::GeoFrame;
use checks::Problems;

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
    #[error("{}{at}: {}{message}", path.display(), if key.is_empty() { String::new() } else { format!("`{key}`: ") })]
    Parse {
        /// The file.
        path: PathBuf,
        /// `:LINE:COLUMN` where the problem starts, when known.
        at: String,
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

/// One vehicle, resolved.
#[derive(Clone, Debug)]
pub struct VehicleConfig {
    /// Display name.
    pub name: String,
    /// Where its autopilot is reached.
    pub endpoint: Endpoint,
    /// Expected sysid.
    pub sysid: u8,
    /// Goal in the shared frame (NED, m).
    pub goal: Vec3,
    /// This process commands it (false: observed only, decentralised).
    pub commanded: bool,
    /// Take-off altitude above home (m).
    pub takeoff_alt: f32,
    /// MAVLink 2 signing key of its link (`[signing]` or the vehicle's own `signing`).
    pub signing_key: Option<[u8; 32]>,
    /// The companion-loss failsafe set on it at start (`None`: left as it is).
    pub failsafe: Option<FailsafePlan>,
}

/// A validated configuration, ready to run.
#[derive(Clone, Debug)]
pub struct Config {
    /// `[daemon]` as given.
    pub daemon: DaemonSection,
    /// `[safety]`, its polygon moved into the shared frame.
    pub safety: SafetyConfig,
    /// `[rerun]`: where the run is shown or saved.
    pub rerun: RerunSection,
    /// The vehicles, in file order.
    pub vehicles: Vec<VehicleConfig>,
    /// The map (an empty arena when none is given).
    pub map: Scene,
    /// The shared frame.
    pub frame: GeoFrame,
}

/// What the daemon is to set on a vehicle: the action and our sysid.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct FailsafePlan {
    /// What the vehicle does when the daemon stops.
    pub on_loss: CompanionLoss,
    /// Fly even when it cannot be set (or is unsafe as asked).
    pub accept_unsafe: bool,
    /// The daemon's sysid, whose heartbeat ArduPilot's GCS failsafe is to watch.
    pub our_sysid: u8,
    /// The longest a vehicle may wait after the daemon goes silent before it acts (s).
    pub max_reaction_s: f32,
}

impl Config {
    /// Validates `file` (read from `path`) and resolves goals, the map and the frame.
    /// Every problem found is reported, with its key.
    pub fn resolve(file: FileConfig, path: &Path) -> Result<Self, ConfigError> {
        let mut p: Vec<(String, String)> = Vec::new();
        let d = &file.daemon;
        let (map, origin) = map_and_origin(d, &mut p);
        checks::daemon(d, &mut p);
        let s = &file.safety;
        checks::durations(d, s, &file.failsafe, &mut p);
        checks::safety(s, &mut p);
        checks::ids(
            d,
            &file.vehicles.iter().map(|v| v.sysid).collect::<Vec<_>>(),
            &mut p,
        );
        let signing = file
            .signing
            .as_ref()
            .and_then(|sg| checks::signing_key(sg, "signing", &mut p));
        checks::geofence(s, &mut p);
        match file.rerun.mode {
            RerunMode::Save if file.rerun.path.is_none() => {
                p.push(("rerun.path".into(), "mode = \"save\" needs a path".into()))
            }
            _ => {}
        }
        if file.vehicles.is_empty() {
            p.push(("vehicle".into(), "no [[vehicle]] given".into()));
        }
        // Without a map the world is the flight area the fence bounds, and the shared
        // frame's origin its south-west corner, so its arena [0, size] holds the fence.
        if d.area.is_some() && (map.is_some() || !s.geofence.polygon.is_empty()) {
            p.push((
                "daemon.area".into(),
                "the flight area comes from daemon.map or safety.geofence.polygon here; give one of the three".into(),
            ));
        }
        let area = match map {
            Some(_) => None,
            None => {
                let key = match (&d.area, s.geofence.polygon.is_empty()) {
                    (Some(_), true) => "daemon.area",
                    _ => "safety.geofence.polygon",
                };
                area::flight_area(origin, &s.geofence, d.area)
                    .map_err(|e| p.push((key.into(), e)))
                    .ok()
            }
        };
        let corner = area.as_ref().map_or(Vec3::ZERO, |a| a.corner);
        let arena = match (&map, &area) {
            (Some(m), _) => m.arena,
            (None, Some(a)) => a.arena,
            (None, None) => swarmpilot_sitl::geometry::Arena::default(),
        };
        let mut safety = s.clone();
        for v in &mut safety.geofence.polygon {
            (v[0], v[1]) = (v[0] - corner.x, v[1] - corner.y);
        }
        let frame = GeoFrame::new(area.as_ref().map_or(origin, |a| a.origin));
        let mut vehicles = Vec::new();
        let place = Placement {
            corner,
            frame: &frame,
            map: map.as_ref(),
            safety: &safety,
            arena: &arena,
            signing,
        };
        for i in 0..file.vehicles.len() {
            if let Some(v) = place.vehicle(&file, i, &mut p) {
                vehicles.push(v);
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
            arena,
            origin: frame.origin(),
            obstacles: Vec::new(),
            starts: Vec::new(),
            goals: Vec::new(),
        });
        Ok(Self {
            daemon: file.daemon,
            safety,
            rerun: file.rerun,
            vehicles,
            map,
            frame,
        })
    }
}

/// The map `daemon.map` names and the frame origin (`daemon.origin`, else the map's).
fn map_and_origin(d: &DaemonSection, p: &mut Problems) -> (Option<Scene>, GeoOrigin) {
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
    (map, origin)
}

/// Where the vehicles are placed: the frame their goals resolve in and what bounds them.
struct Placement<'a> {
    corner: Vec3,
    frame: &'a GeoFrame,
    map: Option<&'a Scene>,
    safety: &'a SafetyConfig,
    arena: &'a Arena,
    signing: Option<[u8; 32]>,
}

impl Placement<'_> {
    /// `[[vehicle]]` `i` of `file`, its goal resolved and checked; `None` when its endpoint
    /// does not parse (the problem is in `p`).
    fn vehicle(&self, file: &FileConfig, i: usize, p: &mut Problems) -> Option<VehicleConfig> {
        let (v, d) = (&file.vehicles[i], &file.daemon);
        let (corner, frame) = (self.corner, self.frame);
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
            GoalSpec::Ned { ned } => Vec3::from_array(ned) - corner,
            GoalSpec::Geo { lat, lon, alt } => {
                if !(lat.abs() <= 90.0 && lon.abs() <= 180.0 && alt.is_finite()) {
                    p.push((
                        key("goal"),
                        format!("lat {lat}, lon {lon}, alt {alt}: lat must be -90 to 90 deg, lon -180 to 180 deg, alt finite"),
                    ));
                }
                frame.to_ned(lat, lon, alt)
            }
        };
        if !goal.is_finite() || goal.length() > 10_000.0 {
            p.push((
                key("goal"),
                "must be finite and within 10 km of the origin".into(),
            ));
        }
        if let Some(m) = self.map {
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
        if goal.is_finite()
            && let Some(why) = checks::goal_in_fence(goal, self.safety, self.arena)
        {
            p.push((key("goal"), why));
        }
        let signing_key = match &v.signing {
            Some(sg) => checks::signing_key(sg, &key("signing"), p),
            None => self.signing,
        };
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
        endpoint.map(|endpoint| VehicleConfig {
            name: v.name.clone().unwrap_or_else(|| format!("uav{}", v.sysid)),
            endpoint,
            sysid: v.sysid,
            goal,
            commanded,
            takeoff_alt,
            signing_key,
            failsafe: Some(FailsafePlan {
                on_loss: file.failsafe.on_companion_loss,
                accept_unsafe: file.failsafe.accept_unsafe_failsafe,
                our_sysid: d.sysid,
                max_reaction_s: file.failsafe.max_reaction_s,
            }),
        })
    }
}

#[cfg(test)]
mod tests;
