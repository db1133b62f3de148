//! What a vehicle's telemetry says, checked: NaN or absurd values are reported, never stored.

use mavlink::dialects::common::{MavAutopilot, MavLandedState, MavMessage, MavModeFlag};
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
    /// Bearing of bin 0 (deg clockwise from north) and bin width (deg).
    pub offset_deg: f32,
    /// Bin width (deg).
    pub increment_deg: f32,
    /// Distances (m); `None` = no reading, `Some(f32::INFINITY)` = clear to max range.
    pub bins: Vec<Option<f32>>,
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
                self.obstacles = Some(Obstacles {
                    at: now,
                    offset_deg: o.angle_offset,
                    increment_deg: inc,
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
}
