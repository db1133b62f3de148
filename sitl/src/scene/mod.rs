//! Scenes: the arena, its obstacles, each drone's start and goal, and the geodetic origin.
//!
//! A [`Scene`] is plain data; [`Scene::world`] builds the query structures once. Scenes come
//! from [`generate`] (seeded, feasibility-checked) or from a scene file ([`file`]).

mod feasibility;
pub mod file;
mod generate;

pub use feasibility::FreeSpace;
pub use generate::{GenerateError, MIN_SEPARATION, SceneSpec, generate, place_drones};

use serde::{Deserialize, Serialize};

use crate::Vec3;
use crate::geometry::{Arena, Obstacle, World};

/// The scene families of the paper.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum SceneKind {
    /// Scene-I: scattered cylinders (trees, poles).
    Forest,
    /// Scene-II: boxes (buildings) on a street grid.
    Urban,
    /// Scene-III: a mix of cylinders and boxes with walls that have narrow gaps.
    Cluttered,
    /// No obstacles (tests, sanity checks).
    Empty,
}

impl SceneKind {
    /// The three paper scenes, in table order.
    pub const PAPER: [SceneKind; 3] = [SceneKind::Forest, SceneKind::Urban, SceneKind::Cluttered];

    /// Our name (`forest`, `urban`, `cluttered`, `empty`).
    pub fn name(self) -> &'static str {
        match self {
            SceneKind::Forest => "forest",
            SceneKind::Urban => "urban",
            SceneKind::Cluttered => "cluttered",
            SceneKind::Empty => "empty",
        }
    }

    /// The paper's label (`Scene-I`, ...).
    pub fn paper_label(self) -> &'static str {
        match self {
            SceneKind::Forest => "Scene-I",
            SceneKind::Urban => "Scene-II",
            SceneKind::Cluttered => "Scene-III",
            SceneKind::Empty => "Empty",
        }
    }
}

impl std::str::FromStr for SceneKind {
    type Err = String;

    /// Accepts our names and the paper's (`scene-i`, `scene-ii`, `scene-iii`, `1`, `2`, `3`).
    fn from_str(s: &str) -> Result<Self, String> {
        match s.to_ascii_lowercase().as_str() {
            "forest" | "scene-i" | "scene1" | "i" | "1" => Ok(SceneKind::Forest),
            "urban" | "scene-ii" | "scene2" | "ii" | "2" => Ok(SceneKind::Urban),
            "cluttered" | "scene-iii" | "scene3" | "iii" | "3" => Ok(SceneKind::Cluttered),
            "empty" => Ok(SceneKind::Empty),
            other => Err(format!(
                "unknown scene `{other}`: expected forest (scene-i), urban (scene-ii), cluttered (scene-iii) or empty"
            )),
        }
    }
}

impl std::fmt::Display for SceneKind {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(self.name())
    }
}

/// WGS84 position of the world frame's origin (the arena's south-west corner on the ground).
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct GeoOrigin {
    /// Latitude (degrees).
    pub lat: f64,
    /// Longitude (degrees).
    pub lon: f64,
    /// Altitude above mean sea level (m).
    pub alt: f64,
}

impl Default for GeoOrigin {
    /// PX4 SITL's default home (Zurich), so ground stations show the swarm somewhere familiar.
    fn default() -> Self {
        Self {
            lat: 47.397_742,
            lon: 8.545_594,
            alt: 488.0,
        }
    }
}

/// A complete scene: geometry plus one start and goal per drone.
#[derive(Clone, Debug, PartialEq)]
pub struct Scene {
    /// Human-readable name.
    pub name: String,
    /// Family, if generated.
    pub kind: Option<SceneKind>,
    /// Share of 5 m grid cells holding an obstacle, if generated.
    pub density: Option<f32>,
    /// Seed it was generated from, if any.
    pub seed: Option<u64>,
    /// Bounds.
    pub arena: Arena,
    /// Geodetic origin of the world frame.
    pub origin: GeoOrigin,
    /// Obstacles, in the world frame.
    pub obstacles: Vec<Obstacle>,
    /// Start of each drone (world NED).
    pub starts: Vec<Vec3>,
    /// Goal of each drone (world NED).
    pub goals: Vec<Vec3>,
}

impl Scene {
    /// Builds the world's query structures (grid and BVH).
    pub fn world(&self) -> World {
        World::new(self.arena, self.obstacles.clone())
    }

    /// Number of drones the scene places.
    pub fn drones(&self) -> usize {
        self.starts.len()
    }
}

/// A density as users give it, to the share of cells it names: a number below 1 is a share
/// (0.25), 1 and above a percentage (25, and 1 is 1%). Outside 0-100% or not a number is
/// refused. The one reading of the command line's and the bindings' densities.
pub fn density_share(v: f64) -> Result<f32, String> {
    let share = if v >= 1.0 { v / 100.0 } else { v };
    if !(0.0..=1.0).contains(&share) {
        return Err(format!("density {v} is outside 0-100%"));
    }
    Ok(share as f32)
}

/// The obstacle (its index) that a drone taking off for `start` touches, if any: the SITL
/// spawns each drone on the ground below its start and climbs to it, and every obstacle
/// stands on the ground, so the climb's column touches one exactly where its foot does.
pub(crate) fn takeoff_obstacle(world: &World, start: Vec3) -> Option<usize> {
    let ground = Vec3::new(start.x, start.y, 0.0);
    world
        .obstacle_contact(ground, crate::rules::DRONE_RADIUS)
        .map(|(o, _)| o)
}
