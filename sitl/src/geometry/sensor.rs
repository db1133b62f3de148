//! The horizontal range sensor: K rays over 360 degrees at the drone's altitude, echoing
//! whatever the airframe would meet flying level.

use serde::{Deserialize, Serialize};

/// Configuration and precomputed directions of a ring of horizontal range rays.
///
/// Ray `k` points `k * 360 / K` degrees clockwise from north (towards east), in the world frame:
/// the observation is heading-free, so the ring does not turn with the drone's yaw.
///
/// A ray echoes every obstacle whose top rises above `band` metres below the drone (task
/// contract v2). A ray drawn at the drone's centre alone (v1) missed a tree top a few
/// decimetres below, which the airframe still hits flying level: most of a braked policy's
/// contacts in forest were such tops (models/dtppo/README.md).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(try_from = "SensorSpec", into = "SensorSpec")]
pub struct RangeSensor {
    rays: usize,
    max_range: f32,
    /// Whether the arena's walls return echoes (they are real walls in our scenes).
    walls: bool,
    /// How far below the drone's centre an obstacle's top still echoes (m).
    band: f32,
    dirs: Vec<(f32, f32)>,
    /// The same directions as separate north and east arrays, for vectorised loops.
    dx: Vec<f32>,
    dy: Vec<f32>,
}

#[derive(Clone, Copy, Serialize, Deserialize)]
struct SensorSpec {
    rays: usize,
    max_range: f32,
    walls: bool,
    #[serde(default = "default_band")]
    band: f32,
}

/// The airframe's radius (0.3 m) and the obstacle margin (0.6 m) of the braking rule: a
/// top is kept as far below as a side is kept away.
pub const DEFAULT_BAND: f32 = 0.9;

fn default_band() -> f32 {
    DEFAULT_BAND
}

/// The most rays a sensor casts: ten times the contract's 16, and a bound on what a task
/// file can make every drone allocate and scan.
pub const MAX_RAYS: usize = 1024;

impl TryFrom<SensorSpec> for RangeSensor {
    type Error = String;

    fn try_from(s: SensorSpec) -> Result<Self, String> {
        if !(1..=MAX_RAYS).contains(&s.rays) {
            return Err(format!("rays: must be 1 to {MAX_RAYS}, got {}", s.rays));
        }
        Ok(Self::new(s.rays, s.max_range, s.walls).with_band(s.band))
    }
}

impl From<RangeSensor> for SensorSpec {
    fn from(s: RangeSensor) -> Self {
        SensorSpec {
            rays: s.rays,
            max_range: s.max_range,
            walls: s.walls,
            band: s.band,
        }
    }
}

impl Default for RangeSensor {
    fn default() -> Self {
        Self::new(16, 10.0, true)
    }
}

impl RangeSensor {
    /// `rays` evenly spaced rays reaching `max_range` metres, with the default band.
    pub fn new(rays: usize, max_range: f32, walls: bool) -> Self {
        let rays = rays.max(1);
        let dirs = (0..rays)
            .map(|k| {
                let a = k as f32 * std::f32::consts::TAU / rays as f32;
                (a.cos(), a.sin())
            })
            .collect::<Vec<(f32, f32)>>();
        let dx = dirs.iter().map(|d| d.0).collect();
        let dy = dirs.iter().map(|d| d.1).collect();
        Self {
            rays,
            max_range,
            walls,
            band: DEFAULT_BAND,
            dirs,
            dx,
            dy,
        }
    }

    /// The same sensor with tops echoing down to `band` metres below the drone.
    pub fn with_band(mut self, band: f32) -> Self {
        self.band = band;
        self
    }

    /// How far below the drone an obstacle's top still echoes (m).
    pub fn band(&self) -> f32 {
        self.band
    }

    /// Number of rays K.
    pub fn rays(&self) -> usize {
        self.rays
    }

    /// Longest reading; "nothing within range" reads as this value.
    pub fn max_range(&self) -> f32 {
        self.max_range
    }

    /// Whether arena walls are seen.
    pub fn sees_walls(&self) -> bool {
        self.walls
    }

    /// Unit direction `(north, east)` of ray `k`.
    #[inline]
    pub fn dir(&self, k: usize) -> (f32, f32) {
        self.dirs[k]
    }

    /// Ray directions as `(north components, east components)`.
    #[inline]
    pub fn dirs_soa(&self) -> (&[f32], &[f32]) {
        (&self.dx, &self.dy)
    }

    /// Angle between neighbouring rays (radians).
    #[inline]
    pub fn spacing(&self) -> f32 {
        std::f32::consts::TAU / self.rays as f32
    }
}
