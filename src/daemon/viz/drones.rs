//! Each tick's drones: position with a phase label that changes only with the phase, the
//! sent setpoint beside the policy's own action, rays while flying (cleared when it stops),
//! a marker where the shield acts, trails appended in chunks, and one series per drone and
//! quantity in the drone's colour.

use swarmpilot_sitl::geometry::RangeSensor;

use super::{VizDrone, colour, enu};
use crate::daemon::safety::Interventions;

/// Points per trail entity: a trail is logged in chunks, each re-logged only while it grows,
/// so the file grows with the flight's length, not its square.
const TRAIL_CHUNK: usize = 20;
/// Ticks between trail points (two a second at 10 Hz).
const TRAIL_EVERY: u32 = 5;
/// The policy's own action, beside the setpoint the shield let through.
const POLICY_GREY: [u8; 3] = [200, 200, 200];

/// What has been drawn of one drone, so that only changes are logged.
#[derive(Default)]
pub(super) struct Drawn {
    styled: bool,
    phase: String,
    flying: bool,
    marked: bool,
    seen: Interventions,
    trail: Vec<[f32; 3]>,
    chunk: usize,
    ticks: u32,
}

fn rgb(c: [u8; 3]) -> rerun::Color {
    rerun::Color::from_rgb(c[0], c[1], c[2])
}

impl Drawn {
    pub(super) fn draw(
        &mut self,
        rec: &rerun::RecordingStream,
        i: usize,
        d: &VizDrone<'_>,
        sensor: &RangeSensor,
    ) {
        let Some(p) = d.pos else { return };
        let base = format!("world/drones/{}", d.name);
        if !self.styled {
            style(rec, &base, d.name, colour(i));
            self.styled = true;
        }
        let _ = rec.log(
            base.as_str(),
            &rerun::Points3D::update_fields().with_positions([enu(p)]),
        );
        if self.phase != d.phase {
            self.phase = d.phase.to_string();
            let label = format!("{} {}", d.name, d.phase);
            let _ = rec.log(
                base.as_str(),
                &rerun::Points3D::update_fields().with_labels([label]),
            );
        }
        if d.flying {
            if let Some(v) = d.setpoint {
                let _ = rec.log(
                    format!("{base}/setpoint"),
                    &rerun::Arrows3D::from_vectors([enu(v)]).with_origins([enu(p)]),
                );
            }
            if let Some(a) = d.action {
                let _ = rec.log(
                    format!("{base}/policy"),
                    &rerun::Arrows3D::from_vectors([enu(a)]).with_origins([enu(p)]),
                );
            }
            let rays: Vec<[[f32; 3]; 2]> = d
                .ranges
                .iter()
                .enumerate()
                .map(|(k, &r)| {
                    let (dx, dy) = sensor.dir(k);
                    [
                        enu(p),
                        enu(p + swarmpilot_sitl::Vec3::new(dx * r, dy * r, 0.0)),
                    ]
                })
                .collect();
            let _ = rec.log(format!("{base}/rays"), &rerun::LineStrips3D::new(rays));
        } else if self.flying {
            for part in ["setpoint", "policy", "rays"] {
                let _ = rec.log(format!("{base}/{part}"), &rerun::Clear::flat());
            }
        }
        self.flying = d.flying;
        self.mark(rec, &base, p, d.interventions);
        self.trail(rec, d.name, i, p);
        series(rec, d);
    }

    /// A ring where the shield bent this tick's setpoint, labelled with what bent it.
    fn mark(
        &mut self,
        rec: &rerun::RecordingStream,
        base: &str,
        p: swarmpilot_sitl::Vec3,
        now: Interventions,
    ) {
        // The kinds that bent the setpoint since the last tick (the stale ones withheld it).
        let bent: Vec<&str> = now
            .by_kind()
            .iter()
            .zip(self.seen.by_kind())
            .filter(|((kind, n), (_, before))| n > before && !kind.ends_with("_stale"))
            .map(|((kind, _), _)| *kind)
            .collect();
        self.seen = now;
        let path = format!("{base}/shield");
        if !bent.is_empty() {
            let _ = rec.log(
                path,
                &rerun::Points3D::new([enu(p)])
                    .with_radii([0.9])
                    .with_labels([format!("shield: {}", bent.join(", "))])
                    .with_colors([rerun::Color::from_unmultiplied_rgba(255, 40, 40, 110)]),
            );
            self.marked = true;
        } else if self.marked {
            let _ = rec.log(path, &rerun::Clear::flat());
            self.marked = false;
        }
    }

    fn trail(
        &mut self,
        rec: &rerun::RecordingStream,
        name: &str,
        i: usize,
        p: swarmpilot_sitl::Vec3,
    ) {
        self.ticks += 1;
        // Airborne only: from lift-off to touchdown.
        if !self.ticks.is_multiple_of(TRAIL_EVERY) || -p.z < 0.2 {
            return;
        }
        self.trail.push(enu(p));
        let _ = rec.log(
            format!("world/trails/{name}/{}", self.chunk),
            &rerun::LineStrips3D::new([self.trail.clone()]).with_colors([rgb(colour(i))]),
        );
        if self.trail.len() == TRAIL_CHUNK {
            let last = self.trail[TRAIL_CHUNK - 1];
            self.trail = vec![last];
            self.chunk += 1;
        }
    }
}

/// The drone's colour on its point, arrows and rays, and its name and colour on its series
/// (static: logged once).
fn style(rec: &rerun::RecordingStream, base: &str, name: &str, c: [u8; 3]) {
    let _ = rec.log_static(
        base,
        &rerun::Points3D::update_fields()
            .with_colors([rgb(c)])
            .with_radii([0.4]),
    );
    let _ = rec.log_static(
        format!("{base}/setpoint"),
        &rerun::Arrows3D::update_fields().with_colors([rgb(c)]),
    );
    let _ = rec.log_static(
        format!("{base}/policy"),
        &rerun::Arrows3D::update_fields().with_colors([rgb(POLICY_GREY)]),
    );
    let _ = rec.log_static(
        format!("{base}/rays"),
        &rerun::LineStrips3D::update_fields()
            .with_colors([rerun::Color::from_unmultiplied_rgba(c[0], c[1], c[2], 70)]),
    );
    for (folder, _) in super::layout::PLOTS
        .iter()
        .filter(|(f, _)| *f != "interventions")
    {
        let _ = rec.log_static(
            format!("plots/{folder}/{name}"),
            &rerun::SeriesLines::new()
                .with_colors([rgb(c)])
                .with_names([name]),
        );
    }
}

fn series(rec: &rerun::RecordingStream, d: &VizDrone<'_>) {
    let values = [
        ("goal_distance", d.goal_distance),
        ("speed", d.vel.map(|v| v.length())),
        (
            "speed_commanded",
            d.setpoint.filter(|_| d.flying).map(|v| v.length()),
        ),
        ("altitude", d.pos.map(|p| -p.z)),
        ("separation", d.separation),
        ("clearance", d.clearance),
    ];
    for (folder, v) in values {
        if let Some(v) = v {
            let _ = rec.log(
                format!("plots/{folder}/{}", d.name),
                &rerun::Scalars::single(f64::from(v)),
            );
        }
    }
}

/// The swarm's interventions so far, one series per kind.
pub(super) fn shield_series(rec: &rerun::RecordingStream, drones: &[VizDrone<'_>]) {
    let mut all = Interventions::default();
    for d in drones {
        all.add(&d.interventions);
    }
    for (kind, n) in all.by_kind() {
        let _ = rec.log(
            format!("plots/interventions/{kind}"),
            &rerun::Scalars::single(f64::from(n)),
        );
    }
}
