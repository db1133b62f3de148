//! The horizontal range sensor: K rays over 360 degrees at the drone's altitude.

use serde::{Deserialize, Serialize};

/// Configuration and precomputed directions of a ring of horizontal range rays.
///
/// Ray `k` points `k * 360 / K` degrees clockwise from north (towards east), in the world frame:
/// the observation is heading-free, so the ring does not turn with the drone's yaw.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(from = "SensorSpec", into = "SensorSpec")]
pub struct RangeSensor {
    rays: usize,
    max_range: f32,
    /// Whether the arena's walls return echoes (they are real walls in our scenes).
    walls: bool,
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
}

impl From<SensorSpec> for RangeSensor {
    fn from(s: SensorSpec) -> Self {
        Self::new(s.rays, s.max_range, s.walls)
    }
}

impl From<RangeSensor> for SensorSpec {
    fn from(s: RangeSensor) -> Self {
        SensorSpec {
            rays: s.rays,
            max_range: s.max_range,
            walls: s.walls,
        }
    }
}

impl Default for RangeSensor {
    fn default() -> Self {
        Self::new(16, 10.0, true)
    }
}

impl RangeSensor {
    /// `rays` evenly spaced rays reaching `max_range` metres.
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
            dirs,
            dx,
            dy,
        }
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
