//! The scene file format (TOML): save and load any scene; the daemon reads the same file as
//! its map.
//!
//! ```toml
//! format = 1
//! name = "urban-50-seed1"
//! kind = "urban"          # optional
//! density = 0.5           # optional
//! seed = 1                # optional
//!
//! [arena]
//! size_x = 100.0          # north (m)
//! size_y = 100.0          # east (m)
//! floor = 2.0             # flight band, m above ground
//! ceiling = 20.0
//!
//! [origin]                # WGS84 of the arena's south-west ground corner
//! lat = 47.397742
//! lon = 8.545594
//! alt = 488.0
//!
//! [[obstacles]]
//! shape = "cylinder"
//! x = 12.5
//! y = 40.0
//! radius = 0.8
//! height = 18.0
//!
//! [[obstacles]]
//! shape = "box"
//! x = 30.0
//! y = 30.0
//! half_x = 2.0
//! half_y = 1.5
//! yaw = 0.3               # radians from north towards east; optional, default 0
//! height = 25.0
//!
//! [[drones]]              # optional: a map for the daemon needs none
//! start = [3.0, 10.0, 8.0]   # north, east (m), altitude above ground (m)
//! goal = [97.0, 60.0, 8.0]
//! ```
//!
//! Loading refuses a malformed file with an error that names the file, the field (as a path
//! such as `obstacles[3].radius`) and the problem. A drone's start and goal must each lie at
//! least a drone's radius (0.3 m) inside the arena and its flight band and clear of every
//! obstacle; a start must not stand over an obstacle (the SITL's drone takes off from the
//! ground below it); two starts, or two goals, must be at least 3 m
//! ([`MIN_SEPARATION`](crate::scene::MIN_SEPARATION)) apart across the ground, and a goal as
//! far from its own start.

use std::path::{Path, PathBuf};

use serde::{Deserialize, Serialize};

mod checks;

use checks::{check_drones, check_header};

use super::{GeoOrigin, Scene, SceneKind};
use crate::Vec3;
use crate::geometry::{Arena, Obstacle};

/// The file format version this build reads and writes.
pub const FORMAT: u32 = 1;

/// The largest scene file read (bytes): far more obstacles than the grid bound lets fly.
pub const MAX_FILE_BYTES: u64 = 256 << 20;

/// A scene file could not be read, parsed or accepted.
#[derive(Debug, thiserror::Error)]
pub enum SceneFileError {
    /// The file could not be read or written.
    /// (The cause is in the message, not a `source`: a daemon lists its problems as
    /// messages alone.)
    #[error("{path}: {action}: {error}")]
    Io {
        /// File.
        path: PathBuf,
        /// "cannot read" or "cannot write".
        action: &'static str,
        /// Cause.
        error: std::io::Error,
    },
    /// The file is not valid TOML, or a field has the wrong type or is missing or unknown.
    #[error("{path}:{line}: field `{field}`: {problem}")]
    Syntax {
        /// File.
        path: PathBuf,
        /// 1-based line of the problem (0 if unknown).
        line: usize,
        /// Field path, e.g. `obstacles[3].radius` (`.` for the document).
        field: String,
        /// What is wrong.
        problem: String,
    },
    /// The file parses, but a value is unacceptable.
    #[error("{}{}: field `{field}`: {problem}", path.display(), at_line(*line))]
    Invalid {
        /// File.
        path: PathBuf,
        /// 1-based line of the field (or of the deepest part of its path the file has; 0
        /// if none).
        line: usize,
        /// Field path.
        field: String,
        /// What is wrong.
        problem: String,
    },
}

/// `:LINE`, or nothing for line 0 (unknown).
fn at_line(line: usize) -> String {
    if line == 0 {
        String::new()
    } else {
        format!(":{line}")
    }
}

impl SceneFileError {
    /// The field at fault, if the error is about one.
    pub fn field(&self) -> Option<&str> {
        match self {
            SceneFileError::Syntax { field, .. } | SceneFileError::Invalid { field, .. } => {
                Some(field)
            }
            SceneFileError::Io { .. } => None,
        }
    }
}

#[derive(Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
struct FileScene {
    format: u32,
    name: String,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    kind: Option<SceneKind>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    density: Option<f32>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    seed: Option<u64>,
    arena: Arena,
    #[serde(default)]
    origin: GeoOrigin,
    #[serde(default)]
    obstacles: Vec<FileObstacle>,
    #[serde(default)]
    drones: Vec<FileDrone>,
}

/// Obstacles as written: a flat table (not a tagged enum) so that a bad value is reported
/// at its own field rather than at the whole obstacle.
#[derive(Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
struct FileObstacle {
    shape: Shape,
    x: f32,
    y: f32,
    height: f32,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    radius: Option<f32>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    half_x: Option<f32>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    half_y: Option<f32>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    yaw: Option<f32>,
}

#[derive(Clone, Copy, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
enum Shape {
    Cylinder,
    Box,
}

impl From<&Obstacle> for FileObstacle {
    fn from(o: &Obstacle) -> Self {
        match *o {
            Obstacle::Cylinder {
                x,
                y,
                radius,
                height,
            } => FileObstacle {
                shape: Shape::Cylinder,
                x,
                y,
                height,
                radius: Some(radius),
                half_x: None,
                half_y: None,
                yaw: None,
            },
            Obstacle::Box {
                x,
                y,
                half_x,
                half_y,
                yaw,
                height,
            } => FileObstacle {
                shape: Shape::Box,
                x,
                y,
                height,
                radius: None,
                half_x: Some(half_x),
                half_y: Some(half_y),
                yaw: Some(yaw),
            },
        }
    }
}

impl FileObstacle {
    /// The obstacle, or the (field, problem) that prevents it.
    fn to_obstacle(&self) -> Result<Obstacle, (&'static str, String)> {
        let need = |v: Option<f32>, name: &'static str, shape: &str| {
            v.ok_or((name, format!("required for a {shape}")))
        };
        let refuse = |v: Option<f32>, name: &'static str, shape: &str| match v {
            Some(_) => Err((name, format!("does not apply to a {shape}"))),
            None => Ok(()),
        };
        let o = match self.shape {
            Shape::Cylinder => {
                refuse(self.half_x, "half_x", "cylinder")?;
                refuse(self.half_y, "half_y", "cylinder")?;
                refuse(self.yaw, "yaw", "cylinder")?;
                Obstacle::Cylinder {
                    x: self.x,
                    y: self.y,
                    radius: need(self.radius, "radius", "cylinder")?,
                    height: self.height,
                }
            }
            Shape::Box => {
                refuse(self.radius, "radius", "box")?;
                Obstacle::Box {
                    x: self.x,
                    y: self.y,
                    half_x: need(self.half_x, "half_x", "box")?,
                    half_y: need(self.half_y, "half_y", "box")?,
                    yaw: self.yaw.unwrap_or(0.0),
                    height: self.height,
                }
            }
        };
        o.validate()?;
        Ok(o)
    }
}

#[derive(Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
struct FileDrone {
    start: [f32; 3],
    goal: [f32; 3],
}

fn to_ned(p: [f32; 3]) -> Vec3 {
    Vec3::new(p[0], p[1], -p[2])
}

fn from_ned(p: Vec3) -> [f32; 3] {
    [p.x, p.y, -p.z]
}

/// Serialises a scene to the TOML text of the file format.
pub fn to_toml(scene: &Scene) -> String {
    let f = FileScene {
        format: FORMAT,
        name: scene.name.clone(),
        kind: scene.kind,
        density: scene.density,
        seed: scene.seed,
        arena: scene.arena,
        origin: scene.origin,
        obstacles: scene.obstacles.iter().map(FileObstacle::from).collect(),
        drones: scene
            .starts
            .iter()
            .zip(&scene.goals)
            .map(|(s, g)| FileDrone {
                start: from_ned(*s),
                goal: from_ned(*g),
            })
            .collect(),
    };
    toml::to_string(&f).expect("a scene always serialises: it holds only numbers and strings")
}

/// Writes `scene` to `path`, making its folder if need be.
pub fn save(scene: &Scene, path: &Path) -> Result<(), SceneFileError> {
    let fail = |error| SceneFileError::Io {
        path: path.to_owned(),
        action: "cannot write",
        error,
    };
    // `scene generate -o maps/x.toml` on a fresh checkout, where maps/ does not exist.
    if let Some(dir) = path.parent().filter(|d| !d.as_os_str().is_empty()) {
        std::fs::create_dir_all(dir).map_err(fail)?;
    }
    std::fs::write(path, to_toml(scene)).map_err(fail)
}

/// Reads and validates the scene file at `path`.
pub fn load(path: &Path) -> Result<Scene, SceneFileError> {
    let text =
        crate::text_file::read(path, MAX_FILE_BYTES).map_err(|error| SceneFileError::Io {
            path: path.to_owned(),
            action: "cannot read",
            error,
        })?;
    parse(&text, path)
}

/// Parses and validates scene-file text; `path` is only used in error messages.
pub fn parse(text: &str, path: &Path) -> Result<Scene, SceneFileError> {
    let f = deserialize(text, path)?;
    let invalid = |field: String, problem: String| SceneFileError::Invalid {
        path: path.to_owned(),
        line: crate::toml_line::line_of(text, &field).unwrap_or(0),
        field,
        problem,
    };
    check_header(&f).map_err(|(field, problem)| invalid(field, problem))?;
    let obstacles = f
        .obstacles
        .iter()
        .enumerate()
        .map(|(i, o)| {
            o.to_obstacle()
                .map_err(|(field, problem)| invalid(format!("obstacles[{i}].{field}"), problem))
        })
        .collect::<Result<Vec<_>, _>>()?;
    if let Some((i, problem)) = checks::outside_arena(&f.arena, &obstacles) {
        return Err(invalid(format!("obstacles[{i}]"), problem));
    }
    if let Some((i, cells)) = crate::geometry::World::overfull(&f.arena, &obstacles) {
        return Err(invalid(
            format!("obstacles[{i}]"),
            format!(
                "with it the obstacles' footprints cover more than {} cells of the arena's \
                 broad-phase grid (this one {cells}): obstacles far larger than the arena, or \
                 too many",
                crate::geometry::MAX_GRID_ENTRIES
            ),
        ));
    }
    let world = crate::geometry::World::new(f.arena, obstacles);
    check_drones(&f.drones, &world).map_err(|(field, problem)| invalid(field, problem))?;
    Ok(Scene {
        name: f.name,
        kind: f.kind,
        density: f.density,
        seed: f.seed,
        arena: f.arena,
        origin: f.origin,
        obstacles: world.obstacles().to_vec(),
        starts: f.drones.iter().map(|d| to_ned(d.start)).collect(),
        goals: f.drones.iter().map(|d| to_ned(d.goal)).collect(),
    })
}

/// The text as a file's fields: a TOML or type error names its line and field.
fn deserialize(text: &str, path: &Path) -> Result<FileScene, SceneFileError> {
    let line_of = |span: Option<std::ops::Range<usize>>| {
        span.map_or(0, |s| crate::toml_line::line_at(text, s.start))
    };
    let de = toml::Deserializer::parse(text).map_err(|e| SceneFileError::Syntax {
        path: path.to_owned(),
        line: line_of(e.span()),
        field: ".".into(),
        problem: e.message().to_owned(),
    })?;
    serde_path_to_error::deserialize(de).map_err(|e| SceneFileError::Syntax {
        path: path.to_owned(),
        line: line_of(e.inner().span()),
        field: e.path().to_string(),
        problem: e.inner().message().to_owned(),
    })
}

#[cfg(test)]
mod tests;
