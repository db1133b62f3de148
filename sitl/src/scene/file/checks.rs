//! A parsed scene file's checks: the header's fields, then every drone's start and goal
//! against the world and the other drones', each failure as the `(field, problem)` its
//! error names.

use super::{FORMAT, FileDrone, FileScene, to_ned};
use crate::Vec3;
use crate::geometry::{Arena, Obstacle, World};
use crate::rules::DRONE_RADIUS;
use crate::scene::{MIN_SEPARATION, takeoff_obstacle};

/// The format, arena, origin and density checked: the first `(field, problem)` found.
pub(super) fn check_header(f: &FileScene) -> Result<(), (String, String)> {
    if f.format != FORMAT {
        return Err((
            "format".into(),
            format!(
                "this build reads format {FORMAT}, the file is format {}",
                f.format
            ),
        ));
    }
    f.arena
        .validate()
        .map_err(|(field, problem)| (format!("arena.{field}"), problem))?;
    for (name, v) in [
        ("origin.lat", f.origin.lat),
        ("origin.lon", f.origin.lon),
        ("origin.alt", f.origin.alt),
    ] {
        if !v.is_finite() {
            return Err((name.into(), format!("must be a finite number, got {v}")));
        }
    }
    if f.origin.lat.abs() > 90.0 {
        return Err((
            "origin.lat".into(),
            format!("must be within [-90, 90] degrees, got {}", f.origin.lat),
        ));
    }
    if f.origin.lon.abs() > 180.0 {
        return Err((
            "origin.lon".into(),
            format!("must be within [-180, 180] degrees, got {}", f.origin.lon),
        ));
    }
    if let Some(d) = f.density
        && !(0.0..=1.0).contains(&d)
    {
        return Err((
            "density".into(),
            format!("must be a share in [0, 1], got {d}"),
        ));
    }
    Ok(())
}

/// The first obstacle wholly outside the arena's footprint, and why that is refused: no
/// drone can meet it, so it is a slip (a coordinate in other units, a sign), not a map.
pub(super) fn outside_arena(arena: &Arena, obstacles: &[Obstacle]) -> Option<(usize, String)> {
    obstacles.iter().enumerate().find_map(|(i, o)| {
        let (x, y) = o.centre();
        let off = |v: f32, size: f32| (-v).max(v - size).max(0.0);
        let apart = off(x, arena.size_x).hypot(off(y, arena.size_y));
        (apart > o.bounding_radius()).then(|| {
            (
                i,
                format!(
                    "at ({x}, {y}) it lies wholly outside the arena (0-{} m N, 0-{} m E)",
                    arena.size_x, arena.size_y
                ),
            )
        })
    })
}

/// Every drone's start and goal checked against `world`: finite, at least a drone's
/// radius inside the arena and its flight band, clear of obstacles (a start's take-off
/// column too), and apart from the other drones'. The first `(field, problem)` found.
pub(super) fn check_drones(drones: &[FileDrone], world: &World) -> Result<(), (String, String)> {
    if drones.len() > crate::env::MAX_DRONES {
        return Err((
            "drones".into(),
            format!(
                "{} drones: a scene places at most {}",
                drones.len(),
                crate::env::MAX_DRONES
            ),
        ));
    }
    for (i, d) in drones.iter().enumerate() {
        for (what, p) in [("start", d.start), ("goal", d.goal)] {
            check_point(p, what == "start", world)
                .map_err(|problem| (format!("drones[{i}].{what}"), problem))?;
        }
        let trip = Vec3::from_array(d.start).distance(Vec3::from_array(d.goal));
        if trip < MIN_SEPARATION {
            return Err((
                format!("drones[{i}].goal"),
                format!(
                    "{:?} is {trip:.2} m from its start: a goal must be at least \
                     {MIN_SEPARATION} m from its own start (a trip shorter than two drones' \
                     separation is none to learn or rate)",
                    d.goal
                ),
            ));
        }
    }
    check_apart(drones, "start", |d| d.start)?;
    check_apart(drones, "goal", |d| d.goal)
}

/// One start (`start`) or goal `p` against `world`: what is wrong with it, if anything.
fn check_point(p: [f32; 3], start: bool, world: &World) -> Result<(), String> {
    if p.iter().any(|v| !v.is_finite()) {
        return Err(format!("must be three finite numbers, got {p:?}"));
    }
    let q = to_ned(p);
    // A drone there would touch the floor, the ceiling or a wall at step 0.
    if world.arena().inner_distance(q).0 < DRONE_RADIUS {
        return Err(format!(
            "{p:?} is not {DRONE_RADIUS} m (a drone's radius) inside the arena and its flight band"
        ));
    }
    if let Some((o, _)) = world.obstacle_contact(q, DRONE_RADIUS) {
        return Err(format!(
            "{p:?} lies within {DRONE_RADIUS} m of obstacles[{o}]"
        ));
    }
    if start && let Some(o) = takeoff_obstacle(world, q) {
        return Err(format!(
            "{p:?} stands over obstacles[{o}]: its drone takes off from the ground below it, \
             within {DRONE_RADIUS} m of that obstacle"
        ));
    }
    Ok(())
}

/// Every two drones' `what` (`start` or `goal`, read by `at`) at least [`MIN_SEPARATION`]
/// apart horizontally, as the generators place them: drones take off from the ground
/// below their starts and land below their goals, so stacked ones would collide there.
fn check_apart(
    drones: &[FileDrone],
    what: &str,
    at: impl Fn(&FileDrone) -> [f32; 3],
) -> Result<(), (String, String)> {
    for (j, b) in drones.iter().enumerate() {
        let pb = at(b);
        for (i, a) in drones[..j].iter().enumerate() {
            let pa = at(a);
            let apart = (pa[0] - pb[0]).hypot(pa[1] - pb[1]);
            if apart < MIN_SEPARATION {
                return Err((
                    format!("drones[{j}].{what}"),
                    format!(
                        "{pb:?} is {apart:.2} m from drones[{i}].{what} across the ground: \
                         drones' {what}s must be at least {MIN_SEPARATION} m apart"
                    ),
                ));
            }
        }
    }
    Ok(())
}
