//! The swarm's shared local NED frame: WGS84 geodetic positions to metres around one origin.

use nalgebra::{Matrix3, Vector3};
use swarmpilot_sitl::Vec3;
use swarmpilot_sitl::scene::GeoOrigin;

const A: f64 = 6_378_137.0;
const F: f64 = 1.0 / 298.257_223_563;

/// A tangent-plane NED frame at a geodetic origin (exact ECEF rotation, no flat-earth
/// approximation, so it holds over the few kilometres a swarm spans).
#[derive(Clone, Debug)]
pub struct GeoFrame {
    origin: GeoOrigin,
    ecef0: Vector3<f64>,
    /// ECEF to NED rotation.
    rot: Matrix3<f64>,
}

fn ecef(lat: f64, lon: f64, alt: f64) -> Vector3<f64> {
    let e2 = F * (2.0 - F);
    let (sl, cl) = lat.to_radians().sin_cos();
    let (so, co) = lon.to_radians().sin_cos();
    let n = A / (1.0 - e2 * sl * sl).sqrt();
    Vector3::new(
        (n + alt) * cl * co,
        (n + alt) * cl * so,
        (n * (1.0 - e2) + alt) * sl,
    )
}

impl GeoFrame {
    /// The frame at `origin`.
    pub fn new(origin: GeoOrigin) -> Self {
        let (sl, cl) = origin.lat.to_radians().sin_cos();
        let (so, co) = origin.lon.to_radians().sin_cos();
        #[rustfmt::skip]
        let rot = Matrix3::new(
            -sl * co, -sl * so,  cl,
            -so,       co,       0.0,
            -cl * co, -cl * so, -sl,
        );
        Self {
            origin,
            ecef0: ecef(origin.lat, origin.lon, origin.alt),
            rot,
        }
    }

    /// The geodetic point the frame's NED axes start from.
    pub fn origin(&self) -> GeoOrigin {
        self.origin
    }

    /// Geodetic (deg, deg, m AMSL) to NED metres.
    pub fn to_ned(&self, lat: f64, lon: f64, alt: f64) -> Vec3 {
        let v = self.rot * (ecef(lat, lon, alt) - self.ecef0);
        Vec3::new(v.x as f32, v.y as f32, v.z as f32)
    }

    /// NED metres to geodetic (deg, deg, m AMSL), by Bowring's iteration.
    pub fn to_geodetic(&self, p: Vec3) -> (f64, f64, f64) {
        let v =
            self.ecef0 + self.rot.transpose() * Vector3::new(p.x as f64, p.y as f64, p.z as f64);
        let e2 = F * (2.0 - F);
        let lon = v.y.atan2(v.x);
        let r = (v.x * v.x + v.y * v.y).sqrt();
        let mut lat = v.z.atan2(r * (1.0 - e2));
        let mut alt = 0.0;
        for _ in 0..5 {
            let sl = lat.sin();
            let n = A / (1.0 - e2 * sl * sl).sqrt();
            alt = r / lat.cos() - n;
            lat = v.z.atan2(r * (1.0 - e2 * n / (n + alt)));
        }
        (lat.to_degrees(), lon.to_degrees(), alt)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn agrees_with_the_sitl_and_round_trips() {
        let origin = GeoOrigin {
            lat: 47.397742,
            lon: 8.545594,
            alt: 488.0,
        };
        let ours = GeoFrame::new(origin);
        // The SITL's own WGS84 code is an independent implementation (glam, its own maths).
        let theirs = swarmpilot_sitl::autopilot::geo::LocalFrame::new(origin);
        for p in [
            Vec3::new(0.0, 0.0, 0.0),
            Vec3::new(100.0, -50.0, -12.0),
            Vec3::new(-2000.0, 3000.0, -150.0),
        ] {
            let (lat, lon, alt) = theirs.to_geodetic(p);
            let back = ours.to_ned(lat, lon, alt);
            assert!((back - p).length() < 0.01, "{p} -> {back}");
            let (la, lo, al) = ours.to_geodetic(p);
            assert!((la - lat).abs() < 1e-7 && (lo - lon).abs() < 1e-7 && (al - alt).abs() < 0.01);
        }
        // 1e-7 deg of latitude (GLOBAL_POSITION_INT's unit) is about 1.1 cm.
        let north = ours.to_ned(origin.lat + 1e-5, origin.lon, origin.alt);
        assert!((north.x - 1.1132).abs() < 0.01 && north.y.abs() < 1e-3);
    }
}
