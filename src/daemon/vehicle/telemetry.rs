//! What a vehicle's telemetry says, checked: NaN or absurd values are reported, never stored.

use mavlink::dialects::common::{MavAutopilot, MavFrame, MavLandedState, MavMessage, MavModeFlag};
use swarmpilot_sitl::Vec3;
use swarmpilot_sitl::autopilot::Flavour;
use tokio::time::Instant;

use crate::daemon::frame::GeoFrame;

/// Positions farther than this from the frame origin are absurd (m).
pub const MAX_RANGE_M: f32 = 10_000.0;
/// Speeds above this are absurd for a multicopter (m/s).
pub const MAX_SPEED: f32 = 60.0;

/// A timestamped position and velocity.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Sample {
    /// When it arrived.
    pub at: Instant,
    /// Position (NED, m).
    pub pos: Vec3,
    /// Velocity (NED, m/s).
    pub vel: Vec3,
}

/// An OBSTACLE_DISTANCE reading, in metres.
#[derive(Clone, Debug, PartialEq)]
pub struct Obstacles {
    /// When it arrived.
    pub at: Instant,
    /// Bearing of bin 0 (deg clockwise from north, or from the nose when `body`).
    pub offset_deg: f32,
    /// Bin width (deg).
    pub increment_deg: f32,
    /// The bins turn with the vehicle (MAV_FRAME_BODY_FRD): bearings are from its nose.
    /// Otherwise (MAV_FRAME_GLOBAL, the default, or LOCAL_NED) they are from north.
    pub body: bool,
    /// Distances (m); `None` = no reading, `Some(f32::INFINITY)` = clear to max range.
    pub bins: Vec<Option<f32>>,
}

/// Readings older than this are not fused (s).
pub const OBSTACLES_MAX_AGE_S: f32 = 0.5;

impl Obstacles {
    /// Folds this reading into range rays cast on the map (`ranges[k]` points `k * 360 /
    /// len` degrees clockwise from north): each ray takes the nearer of the map and the
    /// sensor bin it falls in, capped at `max_range`. A reading older than
    /// [`OBSTACLES_MAX_AGE_S`], or a body-frame one without a known heading, changes
    /// nothing.
    pub fn fuse(&self, now: Instant, heading_deg: Option<f32>, ranges: &mut [f32], max_range: f32) {
        if now.saturating_duration_since(self.at).as_secs_f32() > OBSTACLES_MAX_AGE_S
            || self.bins.is_empty()
        {
            return;
        }
        let turn = match (self.body, heading_deg) {
            (false, _) => 0.0,
            (true, Some(h)) => h,
            (true, None) => return,
        };
        let k = ranges.len();
        for (ray, r) in ranges.iter_mut().enumerate() {
            let bearing = ray as f32 * 360.0 / k as f32;
            let rel = (bearing - turn - self.offset_deg).rem_euclid(360.0);
            let bin = (rel / self.increment_deg).floor() as usize;
            if let Some(Some(d)) = self.bins.get(bin) {
                *r = r.min(d.min(max_range));
            }
        }
    }
}

/// The latest checked telemetry of one vehicle.
#[derive(Clone, Debug, Default)]
pub struct Telemetry {
    /// Last frame of any kind from it.
    pub last_frame: Option<Instant>,
    /// Last autopilot HEARTBEAT.
    pub last_heartbeat: Option<Instant>,
    /// Flavour from the heartbeat's autopilot field.
    pub flavour: Option<Flavour>,
    /// HEARTBEAT.custom_mode.
    pub custom_mode: u32,
    /// Armed (base_mode bit 128).
    pub armed: bool,
    /// EXTENDED_SYS_STATE.landed_state.
    pub landed: Option<MavLandedState>,
    /// Shared-frame position from GLOBAL_POSITION_INT.
    pub global: Option<Sample>,
    /// The vehicle's own LOCAL_POSITION_NED.
    pub local: Option<Sample>,
    /// Shared-frame home.
    pub home: Option<Vec3>,
    /// Last OBSTACLE_DISTANCE.
    pub obstacles: Option<Obstacles>,
    /// Heading from GLOBAL_POSITION_INT.hdg (deg clockwise from north), when it is known.
    pub heading_deg: Option<f32>,
    /// Last STATUSTEXT.
    pub last_text: Option<String>,
}

/// Why a message made the vehicle untrustworthy.
#[derive(Clone, Debug, PartialEq, thiserror::Error)]
#[error("{0}")]
pub struct Absurd(pub String);

fn check(what: &str, v: Vec3, limit: f32) -> Result<Vec3, Absurd> {
    if !v.is_finite() {
        return Err(Absurd(format!("{what} is not finite: {v}")));
    }
    if v.length() > limit {
        return Err(Absurd(format!("{what} {v} exceeds {limit}")));
    }
    Ok(v)
}

impl Telemetry {
    /// Whether the vehicle's airborne, by its landed state (or armed and off the ground).
    pub fn airborne(&self) -> bool {
        match self.landed {
            Some(MavLandedState::MAV_LANDED_STATE_ON_GROUND) => false,
            Some(MavLandedState::MAV_LANDED_STATE_UNDEFINED) | None => self.armed,
            Some(_) => true,
        }
    }

    /// The shared-frame position if it is at most `max_age` old.
    pub fn fresh(&self, now: Instant, max_age: f32) -> Option<Sample> {
        self.global
            .filter(|s| now.saturating_duration_since(s.at).as_secs_f32() <= max_age)
    }

    /// Takes one message from the vehicle's autopilot component. Returns the vehicle's
    /// problem when the message is NaN or absurd; nothing of such a message is kept.
    pub fn update(
        &mut self,
        msg: &MavMessage,
        now: Instant,
        frame: &GeoFrame,
    ) -> Result<(), Absurd> {
        self.last_frame = Some(now);
        match msg {
            MavMessage::HEARTBEAT(h) => {
                self.last_heartbeat = Some(now);
                self.flavour = match h.autopilot {
                    MavAutopilot::MAV_AUTOPILOT_PX4 => Some(Flavour::Px4),
                    MavAutopilot::MAV_AUTOPILOT_ARDUPILOTMEGA => Some(Flavour::ArduPilot),
                    _ => self.flavour,
                };
                self.custom_mode = h.custom_mode;
                self.armed = h
                    .base_mode
                    .contains(MavModeFlag::MAV_MODE_FLAG_SAFETY_ARMED);
            }
            MavMessage::GLOBAL_POSITION_INT(g) => {
                let (lat, lon) = (f64::from(g.lat) * 1e-7, f64::from(g.lon) * 1e-7);
                if lat.abs() > 90.0 || lon.abs() > 180.0 {
                    return Err(Absurd(format!("GLOBAL_POSITION_INT lat/lon {lat}, {lon}")));
                }
                let pos = frame.to_ned(lat, lon, f64::from(g.alt) * 1e-3);
                let pos = check("GLOBAL_POSITION_INT position", pos, MAX_RANGE_M)?;
                let vel = Vec3::new(f32::from(g.vx), f32::from(g.vy), f32::from(g.vz)) * 0.01;
                let vel = check("GLOBAL_POSITION_INT velocity", vel, MAX_SPEED)?;
                if let Some(prev) = self.global {
                    // Faster than MAX_SPEED between samples is a glitch or an impostor.
                    let dt = now.saturating_duration_since(prev.at).as_secs_f32();
                    let jump = (pos - prev.pos).length();
                    if jump > MAX_SPEED * dt + 5.0 {
                        return Err(Absurd(format!("position jumped {jump:.1} m in {dt:.2} s")));
                    }
                }
                self.global = Some(Sample { at: now, pos, vel });
                self.heading_deg = (g.hdg != u16::MAX).then(|| f32::from(g.hdg) * 0.01);
            }
            MavMessage::LOCAL_POSITION_NED(l) => {
                let pos = check(
                    "LOCAL_POSITION_NED position",
                    Vec3::new(l.x, l.y, l.z),
                    MAX_RANGE_M,
                )?;
                let vel = check(
                    "LOCAL_POSITION_NED velocity",
                    Vec3::new(l.vx, l.vy, l.vz),
                    MAX_SPEED,
                )?;
                self.local = Some(Sample { at: now, pos, vel });
            }
            MavMessage::HOME_POSITION(h) => {
                let p = frame.to_ned(
                    f64::from(h.latitude) * 1e-7,
                    f64::from(h.longitude) * 1e-7,
                    f64::from(h.altitude) * 1e-3,
                );
                self.home = Some(check("HOME_POSITION", p, MAX_RANGE_M)?);
            }
            MavMessage::EXTENDED_SYS_STATE(e) => self.landed = Some(e.landed_state),
            MavMessage::OBSTACLE_DISTANCE(o) => {
                let inc = if o.increment_f > 0.0 {
                    o.increment_f
                } else {
                    f32::from(o.increment)
                };
                if !(inc.is_finite() && inc > 0.0 && o.angle_offset.is_finite()) {
                    return Ok(());
                }
                let bins = o
                    .distances
                    .iter()
                    .map(|&d| match d {
                        u16::MAX => None,
                        d if d > o.max_distance => Some(f32::INFINITY),
                        d if d < o.min_distance => None,
                        d => Some(f32::from(d) * 0.01),
                    })
                    .collect();
                let body = matches!(o.frame, MavFrame::MAV_FRAME_BODY_FRD);
                self.obstacles = Some(Obstacles {
                    at: now,
                    offset_deg: o.angle_offset,
                    increment_deg: inc,
                    body,
                    bins,
                });
            }
            MavMessage::STATUSTEXT(t) => {
                let end = t.text.iter().position(|&b| b == 0).unwrap_or(t.text.len());
                self.last_text = Some(String::from_utf8_lossy(&t.text[..end]).into_owned());
            }
            _ => {}
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use mavlink::dialects::common::{GLOBAL_POSITION_INT_DATA, LOCAL_POSITION_NED_DATA};
    use swarmpilot_sitl::scene::GeoOrigin;

    #[tokio::test(start_paused = true)]
    async fn nan_and_jumps_are_refused_and_not_kept() {
        let frame = GeoFrame::new(GeoOrigin::default());
        let mut t = Telemetry::default();
        let nan = MavMessage::LOCAL_POSITION_NED(LOCAL_POSITION_NED_DATA {
            x: f32::NAN,
            ..Default::default()
        });
        assert!(t.update(&nan, Instant::now(), &frame).is_err());
        assert!(t.local.is_none());
        let o = GeoOrigin::default();
        let gpi = |dlat: f64| {
            MavMessage::GLOBAL_POSITION_INT(GLOBAL_POSITION_INT_DATA {
                lat: ((o.lat + dlat) * 1e7) as i32,
                lon: (o.lon * 1e7) as i32,
                alt: (o.alt * 1e3) as i32,
                ..Default::default()
            })
        };
        t.update(&gpi(0.0), Instant::now(), &frame).unwrap();
        tokio::time::advance(std::time::Duration::from_millis(100)).await;
        let err = t.update(&gpi(0.01), Instant::now(), &frame).unwrap_err();
        assert!(err.0.contains("jumped"), "{err}");
        assert!(
            t.global.unwrap().pos.length() < 0.05,
            "the jump was not kept"
        );
        t.update(&gpi(1e-5), Instant::now(), &frame).unwrap();
        assert!((t.global.unwrap().pos.x - 1.11).abs() < 0.02);
    }

    fn obstacle_distance(frame: MavFrame, bins: &[(usize, u16)]) -> MavMessage {
        use mavlink::dialects::common::OBSTACLE_DISTANCE_DATA;
        // 72 bins of 5 deg from bin 0 at 0 deg; 1001 (max + 1) = nothing within range.
        let mut distances = [1001u16; 72];
        for &(i, cm) in bins {
            distances[i] = cm;
        }
        distances[71] = u16::MAX; // no reading there
        MavMessage::OBSTACLE_DISTANCE(OBSTACLE_DISTANCE_DATA {
            distances,
            min_distance: 10,
            max_distance: 1000,
            increment: 5,
            increment_f: 5.0,
            frame,
            ..Default::default()
        })
    }

    #[tokio::test(start_paused = true)]
    async fn obstacle_distance_shortens_the_rays_it_covers() {
        let frame = GeoFrame::new(GeoOrigin::default());
        let mut t = Telemetry::default();
        // An obstacle 3 m away at 90 deg (bin 18), one 0.05 m away (below min_distance:
        // not a reading) at 180 deg, in a north-aligned frame.
        let m = obstacle_distance(MavFrame::MAV_FRAME_LOCAL_NED, &[(18, 300), (36, 5)]);
        t.update(&m, Instant::now(), &frame).unwrap();
        let o = t.obstacles.clone().unwrap();
        assert!(!o.body);
        // 16 rays (22.5 deg): ray 4 points east, ray 8 south, ray 12 west.
        let mut r = [10.0f32; 16];
        r[12] = 4.0; // the map sees something west
        o.fuse(Instant::now(), None, &mut r, 10.0);
        assert_eq!(r[4], 3.0, "east ray takes the sensor's 3 m");
        assert_eq!(r[8], 10.0, "a reading below min_distance is no reading");
        assert_eq!(r[12], 4.0, "the map's nearer obstacle stays");
        assert!(
            r.iter()
                .enumerate()
                .all(|(i, &d)| [4, 12].contains(&i) || d == 10.0)
        );

        // Stale readings are ignored.
        tokio::time::advance(std::time::Duration::from_millis(600)).await;
        let mut r = [10.0f32; 16];
        o.fuse(Instant::now(), None, &mut r, 10.0);
        assert!(r.iter().all(|&d| d == 10.0));
    }

    #[tokio::test(start_paused = true)]
    async fn body_frame_obstacle_distance_turns_with_the_heading() {
        let frame = GeoFrame::new(GeoOrigin::default());
        let mut t = Telemetry::default();
        // 2 m dead ahead of the nose (bin 0), in the body frame.
        let m = obstacle_distance(MavFrame::MAV_FRAME_BODY_FRD, &[(0, 200)]);
        t.update(&m, Instant::now(), &frame).unwrap();
        let o = t.obstacles.clone().unwrap();
        assert!(o.body);
        let mut r = [10.0f32; 16];
        o.fuse(Instant::now(), None, &mut r, 10.0);
        assert!(r.iter().all(|&d| d == 10.0), "no heading: no fusion");
        // The nose points east (hdg 9000 cdeg, from GLOBAL_POSITION_INT).
        let o0 = GeoOrigin::default();
        let gpi = MavMessage::GLOBAL_POSITION_INT(GLOBAL_POSITION_INT_DATA {
            lat: (o0.lat * 1e7) as i32,
            lon: (o0.lon * 1e7) as i32,
            alt: (o0.alt * 1e3) as i32,
            hdg: 9000,
            ..Default::default()
        });
        t.update(&gpi, Instant::now(), &frame).unwrap();
        assert_eq!(t.heading_deg, Some(90.0));
        o.fuse(Instant::now(), t.heading_deg, &mut r, 10.0);
        assert_eq!(r[4], 2.0, "ahead of an east-facing nose is east");
        assert_eq!(r[0], 10.0, "north stays clear");
    }
}
