//! The static picture: obstacles, the arena as an outline, a configured geofence polygon
//! and altitude band as lines, and each goal in its drone's colour.

use swarmpilot_sitl::Vec3;
use swarmpilot_sitl::geometry::Obstacle;
use swarmpilot_sitl::scene::Scene;

use super::{colour, enu};
use crate::daemon::config::Geofence;

pub(super) fn draw(
    rec: &rerun::RecordingStream,
    scene: &Scene,
    goals: &[(String, Vec3)],
    fence: &Geofence,
) {
    obstacles(rec, scene);
    let a = scene.arena;
    let corners = [
        [0.0, 0.0],
        [a.size_x, 0.0],
        [a.size_x, a.size_y],
        [0.0, a.size_y],
    ];
    let _ = rec.log_static(
        "world/arena",
        &rerun::LineStrips3D::new(prism(&corners, a.floor, a.ceiling))
            .with_colors([rerun::Color::from_rgb(90, 90, 200)])
            .with_radii([rerun::Radius::new_ui_points(1.0)]),
    );
    if !fence.polygon.is_empty() {
        let (lo, hi) = (
            fence.alt_min.unwrap_or(a.floor),
            fence.alt_max.unwrap_or(a.ceiling),
        );
        let _ = rec.log_static(
            "world/geofence",
            &rerun::LineStrips3D::new(prism(&fence.polygon, lo, hi))
                .with_colors([rerun::Color::from_rgb(230, 120, 30)])
                .with_radii([rerun::Radius::new_ui_points(1.5)]),
        );
    }
    for (i, (name, g)) in goals.iter().enumerate() {
        let _ = rec.log_static(
            format!("world/goals/{name}"),
            &rerun::Points3D::new([enu(*g)])
                .with_labels([format!("goal {name}")])
                .with_radii([0.6])
                .with_colors([rerun::Color::from_rgb(
                    colour(i)[0],
                    colour(i)[1],
                    colour(i)[2],
                )]),
        );
    }
}

/// A vertical prism over a `[north, east]` polygon, from altitude `lo` to `hi`: the floor
/// and ceiling loops and a vertical edge at each corner (ENU line strips).
fn prism(poly: &[[f32; 2]], lo: f32, hi: f32) -> Vec<Vec<[f32; 3]>> {
    let ring = |z: f32| -> Vec<[f32; 3]> {
        poly.iter()
            .chain(poly.first())
            .map(|&[n, e]| [e, n, z])
            .collect()
    };
    let mut strips = vec![ring(lo), ring(hi)];
    strips.extend(poly.iter().map(|&[n, e]| vec![[e, n, lo], [e, n, hi]]));
    strips
}

fn obstacles(rec: &rerun::RecordingStream, scene: &Scene) {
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
}
