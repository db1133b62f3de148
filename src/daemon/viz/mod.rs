//! Rerun visualisation: a layout sent with every recording, the map with the geofence,
//! each drone in its own colour (point, trail, goal, arrows, rays and plot lines), the
//! shield made visible, and events with levels. Behind the default `rerun` feature.

#[cfg(feature = "rerun")]
mod drones;
#[cfg(feature = "rerun")]
mod layout;
#[cfg(feature = "rerun")]
mod map;

use swarmpilot_sitl::Vec3;
use swarmpilot_sitl::geometry::RangeSensor;
use swarmpilot_sitl::scene::Scene;

use super::config::{Geofence, RerunMode, RerunSection};
use super::safety::Interventions;

/// One drone at one tick, as drawn.
#[derive(Clone, Copy, Debug)]
pub struct VizDrone<'a> {
    /// Name (entity path component).
    pub name: &'a str,
    /// Position (shared NED).
    pub pos: Option<Vec3>,
    /// Velocity (shared NED), from telemetry.
    pub vel: Option<Vec3>,
    /// Velocity setpoint sent this tick.
    pub setpoint: Option<Vec3>,
    /// The policy's velocity this tick, before the shield.
    pub action: Option<Vec3>,
    /// State machine phase.
    pub phase: &'a str,
    /// The policy flies it.
    pub flying: bool,
    /// Range readings (K), when flying.
    pub ranges: &'a [f32],
    /// Interventions so far, by kind.
    pub interventions: Interventions,
    /// Distance to the goal (m).
    pub goal_distance: Option<f32>,
    /// Distance to the nearest other drone now (m).
    pub separation: Option<f32>,
    /// Distance to the nearest obstacle now (m).
    pub clearance: Option<f32>,
}

/// How serious an event is (the viewer's log levels).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Level {
    /// Something went wrong with a vehicle.
    Error,
    /// Something to look at.
    Warn,
    /// The normal course of a flight.
    Info,
    /// Detail (what the shield did).
    Debug,
}

/// ENU for the viewer (x east, y north, z up), from NED.
#[cfg(feature = "rerun")]
fn enu(p: Vec3) -> [f32; 3] {
    [p.y, p.x, -p.z]
}

/// Drone `i`'s colour: hues spaced by the golden ratio, so neighbours in the list differ
/// and any number of drones get distinct colours.
pub fn colour(i: usize) -> [u8; 3] {
    let h = (i as f32 * 0.618_034).fract() * 6.0;
    let (s, v) = (0.75f32, 0.95f32);
    let c = v * s;
    let x = c * (1.0 - ((h % 2.0) - 1.0).abs());
    let (r, g, b) = match h as u32 {
        0 => (c, x, 0.0),
        1 => (x, c, 0.0),
        2 => (0.0, c, x),
        3 => (0.0, x, c),
        4 => (x, 0.0, c),
        _ => (c, 0.0, x),
    };
    let m = v - c;
    [r, g, b].map(|u| ((u + m) * 255.0).round() as u8)
}

/// Where visualisation goes; does nothing when off.
pub struct Viz {
    #[cfg(feature = "rerun")]
    rec: Option<rerun::RecordingStream>,
    #[cfg(feature = "rerun")]
    drones: Vec<drones::Drawn>,
}

impl std::fmt::Debug for Viz {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str("Viz")
    }
}

impl Viz {
    /// No visualisation.
    pub fn off() -> Self {
        Self {
            #[cfg(feature = "rerun")]
            rec: None,
            #[cfg(feature = "rerun")]
            drones: Vec::new(),
        }
    }

    /// Opens the sink `cfg` names and sends the layout.
    pub fn open(cfg: &RerunSection) -> Result<Self, String> {
        if cfg.mode == RerunMode::Off {
            return Ok(Self::off());
        }
        #[cfg(feature = "rerun")]
        {
            let mut b = rerun::RecordingStreamBuilder::new("swarmpilot");
            if cfg.mode == RerunMode::Save {
                // A file is read later: a chunk every few seconds instead of every 200 ms
                // (rows of one entity compact into a few large chunks, not hundreds).
                b = b.batcher_config(rerun::log::ChunkBatcherConfig {
                    flush_tick: std::time::Duration::from_secs(5),
                    flush_num_bytes: 8 * 1024 * 1024,
                    ..rerun::log::ChunkBatcherConfig::DEFAULT
                });
            }
            let rec = match cfg.mode {
                RerunMode::Off => unreachable!("handled above"),
                RerunMode::Spawn => b.spawn(),
                RerunMode::Connect => match &cfg.url {
                    Some(u) => b.connect_grpc_opts(u.clone()),
                    None => b.connect_grpc(),
                },
                RerunMode::Save => {
                    let path = cfg.path.clone().ok_or("rerun.path is required to save")?;
                    if let Some(d) = path.parent()
                        && !d.as_os_str().is_empty()
                    {
                        std::fs::create_dir_all(d).map_err(|e| format!("{}: {e}", d.display()))?;
                    }
                    b.save(path)
                }
            }
            .map_err(|e| format!("rerun: {e}"))?;
            let _ = rec.log_static("/", &rerun::ViewCoordinates::RIGHT_HAND_Z_UP());
            layout::send(&rec, cfg.mode == RerunMode::Save).map_err(|e| format!("rerun: {e}"))?;
            Ok(Self {
                rec: Some(rec),
                drones: Vec::new(),
            })
        }
        #[cfg(not(feature = "rerun"))]
        Err("this build has no Rerun support (built with --no-default-features)".into())
    }

    /// Draws the map, the flight area and the goals (static), each goal in its drone's colour.
    #[allow(unused_variables)]
    pub fn map(&self, scene: &Scene, goals: &[(String, Vec3)], fence: &Geofence) {
        #[cfg(feature = "rerun")]
        if let Some(rec) = &self.rec {
            map::draw(rec, scene, goals, fence);
        }
    }

    /// Draws one tick.
    #[allow(unused_variables)]
    pub fn tick(&mut self, t: f64, drones: &[VizDrone<'_>], sensor: &RangeSensor) {
        #[cfg(feature = "rerun")]
        if let Some(rec) = &self.rec {
            rec.set_duration_secs("time", t);
            self.drones.resize_with(drones.len(), Default::default);
            for (i, (d, drawn)) in drones.iter().zip(&mut self.drones).enumerate() {
                drawn.draw(rec, i, d, sensor);
            }
            drones::shield_series(rec, drones);
        }
    }

    /// A state change or what the shield did, as a log line of `level` in the viewer.
    #[allow(unused_variables)]
    pub fn event(&self, t: f64, name: &str, level: Level, text: &str) {
        #[cfg(feature = "rerun")]
        if let Some(rec) = &self.rec {
            rec.set_duration_secs("time", t);
            let level = match level {
                Level::Error => rerun::TextLogLevel::ERROR,
                Level::Warn => rerun::TextLogLevel::WARN,
                Level::Info => rerun::TextLogLevel::INFO,
                Level::Debug => rerun::TextLogLevel::DEBUG,
            };
            let _ = rec.log(
                format!("events/{name}"),
                &rerun::TextLog::new(text).with_level(level),
            );
        }
    }

    /// A swarm-wide metric, plotted under `plots/swarm/`.
    #[allow(unused_variables)]
    pub fn metric(&self, t: f64, name: &str, v: f64) {
        #[cfg(feature = "rerun")]
        if let Some(rec) = &self.rec {
            rec.set_duration_secs("time", t);
            let _ = rec.log(format!("plots/swarm/{name}"), &rerun::Scalars::single(v));
        }
    }

    /// Flushes everything to the sink.
    pub fn close(&self) {
        #[cfg(feature = "rerun")]
        if let Some(rec) = &self.rec {
            let _ = rec.flush_blocking();
        }
    }
}

#[cfg(test)]
mod tests {
    use super::colour;

    #[test]
    fn sixty_four_drones_get_sixty_four_colours() {
        let all: std::collections::HashSet<[u8; 3]> = (0..64).map(colour).collect();
        assert_eq!(all.len(), 64);
        // Neighbours in the list are far apart in hue, not shades of one colour.
        for i in 0..63 {
            let (a, b) = (colour(i), colour(i + 1));
            let d: i32 = a
                .iter()
                .zip(b)
                .map(|(x, y)| (i32::from(*x) - i32::from(y)).abs())
                .sum();
            assert!(d > 120, "{i}: {a:?} vs {b:?}");
        }
    }
}
