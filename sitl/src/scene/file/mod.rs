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
//! such as `obstacles[3].radius`) and the problem.

use std::path::{Path, PathBuf};

use serde::{Deserialize, Serialize};

mod checks;

use checks::{check_drones, check_header};

use super::{GeoOrigin, Scene, SceneKind};
use crate::Vec3;
use crate::geometry::{Arena, Obstacle};

/// The file format version this build reads and writes.
pub const FORMAT: u32 = 1;

/// A scene file could not be read, parsed or accepted.
#[derive(Debug, thiserror::Error)]
pub enum SceneFileError {
    /// The file could not be read or written.
    #[error("{path}: {action}")]
    Io {
        /// File.
        path: PathBuf,
        /// "cannot read" or "cannot write".
        action: &'static str,
        /// Cause.
        source: std::io::Error,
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
    let fail = |source| SceneFileError::Io {
        path: path.to_owned(),
        action: "cannot write",
        source,
    };
    // `scene generate -o maps/x.toml` on a fresh checkout, where maps/ does not exist.
    if let Some(dir) = path.parent().filter(|d| !d.as_os_str().is_empty()) {
        std::fs::create_dir_all(dir).map_err(fail)?;
    }
    std::fs::write(path, to_toml(scene)).map_err(fail)
}

/// Reads and validates the scene file at `path`.
pub fn load(path: &Path) -> Result<Scene, SceneFileError> {
    let text = std::fs::read_to_string(path).map_err(|source| SceneFileError::Io {
        path: path.to_owned(),
        action: "cannot read",
        source,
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
mod tests {
    use super::*;
    use crate::scene::{SceneSpec, generate};

    #[test]
    fn generated_scenes_round_trip_exactly() {
        for kind in SceneKind::PAPER {
            let s = generate(&SceneSpec::new(kind, 0.5, 8, 5)).unwrap();
            let back = parse(&to_toml(&s), Path::new("mem.toml")).unwrap();
            assert_eq!(back, s, "{kind}");
        }
    }

    #[test]
    fn save_and_load_through_a_file() {
        let s = generate(&SceneSpec::new(SceneKind::Cluttered, 0.25, 4, 9)).unwrap();
        let dir = std::env::temp_dir().join(format!("swarmpilot-scene-{}", std::process::id()));
        // A folder that does not exist yet: saving makes it.
        let path = dir.join("maps/s.toml");
        save(&s, &path).unwrap();
        assert_eq!(load(&path).unwrap(), s);
        std::fs::remove_dir_all(&dir).unwrap();
    }

    const GOOD: &str = r#"
format = 1
name = "t"
[arena]
size_x = 50.0
size_y = 50.0
floor = 2.0
ceiling = 20.0
[[obstacles]]
shape = "cylinder"
x = 10.0
y = 10.0
radius = 1.0
height = 10.0
[[obstacles]]
shape = "box"
x = 20.0
y = 20.0
half_x = 1.0
half_y = 2.0
height = 10.0
[[drones]]
start = [3.0, 3.0, 5.0]
goal = [45.0, 45.0, 5.0]
"#;

    fn err(text: &str) -> SceneFileError {
        parse(text, Path::new("maps/bad.toml")).unwrap_err()
    }

    #[test]
    fn good_file_loads() {
        let s = parse(GOOD, Path::new("good.toml")).unwrap();
        assert_eq!(s.obstacles.len(), 2);
        assert_eq!(s.starts[0], Vec3::new(3.0, 3.0, -5.0));
        assert_eq!(s.origin, GeoOrigin::default());
    }

    #[test]
    fn malformed_files_name_file_field_and_problem() {
        let cases: &[(&str, &str, &str)] = &[
            (
                r#"radius = 1.0"#,
                r#"radius = "big""#,
                "obstacles[0].radius",
            ),
            (r#"radius = 1.0"#, r#"radius = -1.0"#, "obstacles[0].radius"),
            (r#"radius = 1.0"#, r#"radiuss = 1.0"#, "obstacles[0]"),
            (r#"radius = 1.0"#, r#"half_x = 1.0"#, "obstacles[0].half_x"),
            (
                r#"shape = "box""#,
                r#"shape = "sphere""#,
                "obstacles[1].shape",
            ),
            (r#"half_y = 2.0"#, r#"yaw = 0.1"#, "obstacles[1].half_y"),
            (r#"ceiling = 20.0"#, r#"ceiling = 1.0"#, "arena.ceiling"),
            (r#"format = 1"#, r#"format = 2"#, "format"),
            (
                r#"goal = [45.0, 45.0, 5.0]"#,
                r#"goal = [45.0, 45.0]"#,
                "drones[0].goal",
            ),
            (
                r#"goal = [45.0, 45.0, 5.0]"#,
                r#"goal = [10.0, 10.0, 5.0]"#,
                "drones[0].goal",
            ),
            (
                r#"start = [3.0, 3.0, 5.0]"#,
                r#"start = [3.0, 3.0, 50.0]"#,
                "drones[0].start",
            ),
            (r#"size_y = 50.0"#, r#""#, "arena"),
        ];
        for (from, to, field) in cases {
            assert!(GOOD.contains(from));
            let text = GOOD.replacen(from, to, 1);
            let e = err(&text);
            let msg = e.to_string();
            // The changed line, or its table's header (a key missing from the table).
            let lines: Vec<&str> = GOOD.lines().collect();
            let changed = lines.iter().position(|l| l == from).unwrap();
            let header = lines[..changed].iter().rposition(|l| l.starts_with('['));
            let named = |l: usize| msg.starts_with(&format!("maps/bad.toml:{}:", l + 1));
            assert!(named(changed) || header.is_some_and(named), "{msg}");
            assert!(
                e.field().is_some_and(|f| f.starts_with(field)),
                "wanted field {field}, got: {msg}"
            );
        }
        let e = err("format = 1\nname = \"x\"\n[arena\n");
        assert!(e.to_string().contains("maps/bad.toml:3"), "{e}");
    }

    #[test]
    fn obstacles_that_would_fill_the_grid_past_its_bound_are_refused() {
        // A 2 km arena is 400 x 400 cells of 5 m: each of these covers all 160,000.
        let mut text = GOOD
            .replace("size_x = 50.0", "size_x = 2000.0")
            .replace("size_y = 50.0", "size_y = 2000.0");
        for _ in 0..200 {
            text += "[[obstacles]]\nshape = \"cylinder\"\nx = 1000.0\ny = 1000.0\n\
                     radius = 1e9\nheight = 10.0\n";
        }
        let e = err(&text);
        // The file's two small obstacles, then 104 of these fit under 2^24 entries.
        assert_eq!(e.field(), Some("obstacles[106]"), "{e}");
        assert!(e.to_string().contains("160000"), "{e}");
    }

    #[test]
    fn more_drones_than_an_environment_holds_are_refused() {
        let drone = "[[drones]]\nstart = [3.0, 3.0, 5.0]\ngoal = [45.0, 45.0, 5.0]\n";
        let text = GOOD.to_string() + &drone.repeat(crate::env::MAX_DRONES);
        assert_eq!(err(&text).field(), Some("drones"));
    }

    #[test]
    fn missing_file_names_the_path() {
        let e = load(Path::new("/nonexistent/scene.toml")).unwrap_err();
        assert!(
            e.to_string()
                .starts_with("/nonexistent/scene.toml: cannot read"),
            "{e}"
        );
    }
}
