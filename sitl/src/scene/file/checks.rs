//! A parsed scene file's checks: the header's fields, then every drone's start and goal
//! against the world, each failure as the `(field, problem)` its error names.

use super::{FORMAT, FileDrone, FileScene, to_ned};
use crate::geometry::World;
use crate::rules::DRONE_RADIUS;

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

/// Every drone's start and goal checked against `world`: finite, inside the arena's
/// flight band, clear of obstacles. The first `(field, problem)` found.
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
            let field = format!("drones[{i}].{what}");
            if p.iter().any(|v| !v.is_finite()) {
                return Err((field, format!("must be three finite numbers, got {p:?}")));
            }
            let q = to_ned(p);
            if world.arena().inner_distance(q).0 < 0.0 {
                return Err((
                    field,
                    format!("{p:?} lies outside the arena or its flight band"),
                ));
            }
            if let Some((o, _)) = world.obstacle_contact(q, DRONE_RADIUS) {
                return Err((
                    field,
                    format!("{p:?} lies within {DRONE_RADIUS} m of obstacles[{o}]"),
                ));
            }
        }
    }
    Ok(())
}
