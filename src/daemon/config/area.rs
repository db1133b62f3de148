//! The flight area of a configuration without a map: what the user said (the geofence
//! polygon, or a square around the origin), so no wall stands where they put none.

use swarmpilot_sitl::Vec3;
use swarmpilot_sitl::geometry::{Arena, MAX_SIDE};
use swarmpilot_sitl::scene::GeoOrigin;

use super::file::Geofence;
use crate::daemon::frame::GeoFrame;

/// Side of the flight area without a map or a polygon, centred on the origin (m).
pub const DEFAULT_SIDE: f32 = 200.0;

/// A flight area: the arena the world is built on, and where its south-west corner lies.
#[derive(Clone, Debug, PartialEq)]
pub struct FlightArea {
    /// The arena (`[0, size]` north and east of `origin`).
    pub arena: Arena,
    /// The geodetic point of its south-west ground corner: the shared frame's origin.
    pub origin: GeoOrigin,
    /// Where that corner lies in the frame the file is written in (NED, m): subtracted
    /// from every NED position the file gives.
    pub corner: Vec3,
}

/// The flight area around `origin` (the file's frame origin) that `fence` bounds: the
/// polygon's bounding box, or `extent` (`[north, east]`, default DEFAULT_SIDE square)
/// centred on the origin; its floor and ceiling are the fence's, or the task's flight band.
pub fn flight_area(
    origin: GeoOrigin,
    fence: &Geofence,
    extent: Option<[f32; 2]>,
) -> Result<FlightArea, String> {
    let (lo, hi) = if fence.polygon.is_empty() {
        let [n, e] = extent.unwrap_or([DEFAULT_SIDE; 2]);
        if !(n.is_finite() && e.is_finite() && n > 0.0 && e > 0.0) {
            return Err(format!("[{n}, {e}] m: each side must be more than 0"));
        }
        ([-n / 2.0, -e / 2.0], [n / 2.0, e / 2.0])
    } else {
        fence.polygon.iter().fold(
            ([f32::INFINITY; 2], [f32::NEG_INFINITY; 2]),
            |(lo, hi), v| {
                (
                    [lo[0].min(v[0]), lo[1].min(v[1])],
                    [hi[0].max(v[0]), hi[1].max(v[1])],
                )
            },
        )
    };
    let default = Arena::default();
    let arena = Arena {
        size_x: hi[0] - lo[0],
        size_y: hi[1] - lo[1],
        floor: fence.alt_min.unwrap_or(default.floor),
        ceiling: fence.alt_max.unwrap_or(default.ceiling),
    };
    if arena.size_x > MAX_SIDE || arena.size_y > MAX_SIDE {
        return Err(format!(
            "spans {:.0} x {:.0} m; the flight area may be at most {MAX_SIDE} m a side",
            arena.size_x, arena.size_y
        ));
    }
    let corner = Vec3::new(lo[0], lo[1], 0.0);
    let (lat, lon, alt) = GeoFrame::new(origin).to_geodetic(corner);
    Ok(FlightArea {
        arena,
        origin: GeoOrigin { lat, lon, alt },
        corner,
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_area_is_the_polygons_box_and_its_corner_the_new_origin() {
        let fence = Geofence {
            polygon: vec![[-20.0, -30.0], [80.0, -30.0], [80.0, 70.0], [-20.0, 70.0]],
            alt_min: Some(2.0),
            alt_max: Some(25.0),
            ..Geofence::default()
        };
        let o = GeoOrigin::default();
        let a = flight_area(o, &fence, None).unwrap();
        assert_eq!(
            (a.arena.size_x, a.arena.size_y, a.arena.ceiling),
            (100.0, 100.0, 25.0)
        );
        // The old origin, seen from the new one, is 20 m north and 30 m east of it.
        let home = GeoFrame::new(a.origin).to_ned(o.lat, o.lon, o.alt);
        assert!(
            (home - Vec3::new(20.0, 30.0, 0.0)).length() < 0.01,
            "{home}"
        );
        let square = flight_area(o, &Geofence::default(), None).unwrap();
        assert_eq!(square.corner, Vec3::new(-100.0, -100.0, 0.0));
        // An explicit extent, centred on the origin; the polygon, where given, wins.
        let stated = flight_area(o, &Geofence::default(), Some([60.0, 300.0])).unwrap();
        assert_eq!(
            (stated.arena.size_x, stated.arena.size_y, stated.corner),
            (60.0, 300.0, Vec3::new(-30.0, -150.0, 0.0))
        );
        assert_eq!(flight_area(o, &fence, Some([60.0, 300.0])).unwrap(), a);
        assert!(
            flight_area(o, &Geofence::default(), Some([0.0, 10.0]))
                .unwrap_err()
                .contains("more than 0")
        );
        let huge = Geofence {
            polygon: vec![[0.0, 0.0], [5000.0, 0.0], [0.0, 10.0]],
            ..Geofence::default()
        };
        assert!(flight_area(o, &huge, None).unwrap_err().contains("at most"));
        let wide = flight_area(o, &Geofence::default(), Some([100.0, 2500.0]));
        assert!(wide.unwrap_err().contains("at most"));
    }
}
