//! Rerun visualisation: the map, drones with trails, goals, range rays, setpoints, states,
//! interventions and metrics over time. Behind the default `rerun` feature.

use swarmpilot_sitl::Vec3;
use swarmpilot_sitl::geometry::RangeSensor;
use swarmpilot_sitl::scene::Scene;

use super::config::{RerunMode, RerunSection};

/// One drone at one tick, as drawn.
#[derive(Clone, Copy, Debug)]
pub struct VizDrone<'a> {
    /// Name (entity path component).
    pub name: &'a str,
    /// Position (shared NED).
    pub pos: Option<Vec3>,
    /// Velocity setpoint sent this tick.
    pub setpoint: Option<Vec3>,
    /// State machine phase.
    pub phase: &'a str,
    /// Range readings (K), when flying.
    pub ranges: &'a [f32],
    /// Interventions so far.
    pub interventions: u32,
    /// Distance to the goal (m).
    pub goal_distance: Option<f32>,
}

/// ENU for the viewer (x east, y north, z up), from NED.
#[cfg(feature = "rerun")]
fn enu(p: Vec3) -> [f32; 3] {
    [p.y, p.x, -p.z]
}

/// Where visualisation goes; does nothing when off.
pub struct Viz {
    #[cfg(feature = "rerun")]
    rec: Option<rerun::RecordingStream>,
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
        }
    }

    /// Opens the sink `cfg` names.
    pub fn open(cfg: &RerunSection) -> Result<Self, String> {
        if cfg.mode == RerunMode::Off {
            return Ok(Self::off());
        }
        #[cfg(feature = "rerun")]
        {
            let b = rerun::RecordingStreamBuilder::new("swarmpilot");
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
            Ok(Self { rec: Some(rec) })
        }
        #[cfg(not(feature = "rerun"))]
        Err("this build has no Rerun support (built with --no-default-features)".into())
    }

    /// Draws the map and the goals (static).
    #[allow(unused_variables)]
    pub fn map(&self, scene: &Scene, goals: &[(String, Vec3)]) {
        #[cfg(feature = "rerun")]
        if let Some(rec) = &self.rec {
            use swarmpilot_sitl::geometry::Obstacle;
            let (mut cyl_c, mut cyl_l, mut cyl_r) = (Vec::new(), Vec::new(), Vec::new());
            let (mut box_c, mut box_h, mut box_rot) = (Vec::new(), Vec::new(), Vec::new());
            for o in &scene.obstacles {
                match *o {
                    Obstacle::Cylinder {
                        x,
                        y,
                        radius,
                        height,
                    } => {
                        cyl_c.push([y, x, height / 2.0]);
                        cyl_l.push(height);
                        cyl_r.push(radius);
                    }
                    Obstacle::Box {
                        x,
                        y,
                        half_x,
                        half_y,
                        yaw,
                        height,
                    } => {
                        box_c.push([y, x, height / 2.0]);
                        box_h.push([half_y, half_x, height / 2.0]);
                        box_rot.push(rerun::RotationAxisAngle::new(
                            [0.0, 0.0, 1.0],
                            rerun::Angle::from_radians(-yaw),
                        ));
                    }
                }
            }
            let _ = rec.log_static(
                "world/obstacles/cylinders",
                &rerun::Cylinders3D::from_lengths_and_radii(cyl_l, cyl_r)
                    .with_centers(cyl_c)
                    .with_colors([rerun::Color::from_rgb(110, 140, 110)]),
            );
            let _ = rec.log_static(
                "world/obstacles/boxes",
                &rerun::Boxes3D::from_centers_and_half_sizes(box_c, box_h)
                    .with_rotation_axis_angles(box_rot)
                    .with_colors([rerun::Color::from_rgb(150, 150, 160)]),
            );
            let a = scene.arena;
            let _ = rec.log_static(
                "world/arena",
                &rerun::Boxes3D::from_mins_and_sizes(
                    [[0.0, 0.0, a.floor]],
                    [[a.size_y, a.size_x, a.ceiling - a.floor]],
                )
                .with_colors([rerun::Color::from_rgb(80, 80, 200)]),
            );
            let _ = rec.log_static(
                "world/goals",
                &rerun::Points3D::new(goals.iter().map(|(_, g)| enu(*g)))
                    .with_labels(goals.iter().map(|(n, _)| format!("goal {n}")))
                    .with_radii([0.6])
                    .with_colors([rerun::Color::from_rgb(240, 200, 40)]),
            );
        }
    }

    /// Draws one tick.
    #[allow(unused_variables)]
    pub fn tick(&self, t: f64, drones: &[VizDrone<'_>], sensor: &RangeSensor) {
        #[cfg(feature = "rerun")]
        if let Some(rec) = &self.rec {
            rec.set_duration_secs("time", t);
            for d in drones {
                let Some(p) = d.pos else { continue };
                let base = format!("world/drones/{}", d.name);
                let _ = rec.log(
                    base.as_str(),
                    &rerun::Points3D::new([enu(p)])
                        .with_radii([0.4])
                        .with_labels([format!("{} ({})", d.name, d.phase)]),
                );
                if let Some(v) = d.setpoint {
                    let _ = rec.log(
                        format!("{base}/setpoint"),
                        &rerun::Arrows3D::from_vectors([enu(v)]).with_origins([enu(p)]),
                    );
                }
                if !d.ranges.is_empty() {
                    let rays: Vec<[[f32; 3]; 2]> = d
                        .ranges
                        .iter()
                        .enumerate()
                        .map(|(k, &r)| {
                            let (dx, dy) = sensor.dir(k);
                            [enu(p), enu(p + Vec3::new(dx * r, dy * r, 0.0))]
                        })
                        .collect();
                    let _ = rec.log(
                        format!("{base}/rays"),
                        &rerun::LineStrips3D::new(rays)
                            .with_colors([rerun::Color::from_unmultiplied_rgba(255, 80, 80, 90)]),
                    );
                }
                let _ = rec.log(format!("state/{}", d.name), &rerun::TextLog::new(d.phase));
                let _ = rec.log(
                    format!("metrics/interventions/{}", d.name),
                    &rerun::Scalars::single(f64::from(d.interventions)),
                );
                if let Some(g) = d.goal_distance {
                    let _ = rec.log(
                        format!("metrics/goal_distance/{}", d.name),
                        &rerun::Scalars::single(f64::from(g)),
                    );
                }
            }
        }
    }

    /// Appends a trail segment (drawn as a growing line strip per drone).
    #[allow(unused_variables)]
    pub fn trail(&self, name: &str, points: &[Vec3]) {
        #[cfg(feature = "rerun")]
        if let Some(rec) = &self.rec {
            let strip: Vec<[f32; 3]> = points.iter().map(|p| enu(*p)).collect();
            let _ = rec.log(
                format!("world/trails/{name}"),
                &rerun::LineStrips3D::new([strip]),
            );
        }
    }

    /// A state change or an intervention, as a log line in the viewer.
    #[allow(unused_variables)]
    pub fn event(&self, t: f64, name: &str, text: &str) {
        #[cfg(feature = "rerun")]
        if let Some(rec) = &self.rec {
            rec.set_duration_secs("time", t);
            let _ = rec.log(format!("events/{name}"), &rerun::TextLog::new(text));
        }
    }

    /// A swarm-wide metric.
    #[allow(unused_variables)]
    pub fn metric(&self, t: f64, name: &str, v: f64) {
        #[cfg(feature = "rerun")]
        if let Some(rec) = &self.rec {
            rec.set_duration_secs("time", t);
            let _ = rec.log(format!("metrics/{name}"), &rerun::Scalars::single(v));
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
