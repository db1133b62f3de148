//! WGS84 geodesy: geodetic <-> ECEF <-> local NED about an origin.

use crate::Vec3;
use crate::scene::GeoOrigin;

const A: f64 = 6_378_137.0;
const F: f64 = 1.0 / 298.257_223_563;
const E2: f64 = F * (2.0 - F);

/// Geodetic (degrees, degrees, metres above the ellipsoid) to ECEF (m).
pub fn geodetic_to_ecef(lat: f64, lon: f64, alt: f64) -> [f64; 3] {
    let (la, lo) = (lat.to_radians(), lon.to_radians());
    let n = A / (1.0 - E2 * la.sin().powi(2)).sqrt();
    [
        (n + alt) * la.cos() * lo.cos(),
        (n + alt) * la.cos() * lo.sin(),
        (n * (1.0 - E2) + alt) * la.sin(),
    ]
}

/// ECEF (m) to geodetic (degrees, degrees, m), by Bowring's iteration (sub-millimetre).
pub fn ecef_to_geodetic(p: [f64; 3]) -> (f64, f64, f64) {
    let lon = p[1].atan2(p[0]);
    let r = (p[0] * p[0] + p[1] * p[1]).sqrt();
    let mut lat = p[2].atan2(r * (1.0 - E2));
    let mut alt = 0.0;
    for _ in 0..5 {
        let n = A / (1.0 - E2 * lat.sin().powi(2)).sqrt();
        alt = r / lat.cos() - n;
        lat = p[2].atan2(r * (1.0 - E2 * n / (n + alt)));
    }
    (lat.to_degrees(), lon.to_degrees(), alt)
}

/// Converts between world NED (about a geodetic origin) and WGS84.
#[derive(Clone, Copy, Debug)]
pub struct LocalFrame {
    origin: GeoOrigin,
    ecef0: [f64; 3],
    /// Rows: north, east, down unit vectors in ECEF.
    rot: [[f64; 3]; 3],
}

impl LocalFrame {
    /// The frame whose NED origin is `origin`.
    pub fn new(origin: GeoOrigin) -> Self {
        let (la, lo) = (origin.lat.to_radians(), origin.lon.to_radians());
        let (sl, cl, so, co) = (la.sin(), la.cos(), lo.sin(), lo.cos());
        let rot = [
            [-sl * co, -sl * so, cl],
            [-so, co, 0.0],
            [-cl * co, -cl * so, -sl],
        ];
        Self {
            origin,
            ecef0: geodetic_to_ecef(origin.lat, origin.lon, origin.alt),
            rot,
        }
    }

    /// The geodetic point the local NED axes start from.
    pub fn origin(&self) -> GeoOrigin {
        self.origin
    }

    /// World NED (m) to geodetic (deg, deg, m AMSL).
    pub fn to_geodetic(&self, p: Vec3) -> (f64, f64, f64) {
        let n = [f64::from(p.x), f64::from(p.y), f64::from(p.z)];
        let mut e = self.ecef0;
        for (i, ei) in e.iter_mut().enumerate() {
            *ei += self.rot[0][i] * n[0] + self.rot[1][i] * n[1] + self.rot[2][i] * n[2];
        }
        ecef_to_geodetic(e)
    }

    /// Geodetic (deg, deg, m AMSL) to world NED (m).
    pub fn to_ned(&self, lat: f64, lon: f64, alt: f64) -> Vec3 {
        let e = geodetic_to_ecef(lat, lon, alt);
        let d = [
            e[0] - self.ecef0[0],
            e[1] - self.ecef0[1],
            e[2] - self.ecef0[2],
        ];
        let dot = |r: [f64; 3]| r[0] * d[0] + r[1] * d[1] + r[2] * d[2];
        Vec3::new(
            dot(self.rot[0]) as f32,
            dot(self.rot[1]) as f32,
            dot(self.rot[2]) as f32,
        )
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn round_trips_and_known_distances() {
        let f = LocalFrame::new(GeoOrigin::default());
        let p = Vec3::new(120.0, -45.0, -18.0);
        let (lat, lon, alt) = f.to_geodetic(p);
        assert!((f.to_ned(lat, lon, alt) - p).length() < 1e-3);
        assert!((alt - (488.0 + 18.0)).abs() < 1e-2, "{alt}");
        // 1 degree of latitude near 47 N is about 111.2 km.
        let q = f.to_ned(47.397_742 + 0.001, 8.545_594, 488.0);
        assert!((q.x - 111.2).abs() < 0.5 && q.y.abs() < 0.01, "{q:?}");
        let (la, lo, h) = ecef_to_geodetic(geodetic_to_ecef(-33.9, 151.2, 42.0));
        assert!((la + 33.9).abs() < 1e-9 && (lo - 151.2).abs() < 1e-9 && (h - 42.0).abs() < 1e-4);
    }
}
