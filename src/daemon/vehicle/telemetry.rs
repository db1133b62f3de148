//! What a vehicle's telemetry says, checked: NaN or absurd values are reported, never stored.

use mavlink::dialects::common::{
    GLOBAL_POSITION_INT_DATA, HEARTBEAT_DATA, LOCAL_POSITION_NED_DATA, MavAutopilot, MavFrame,
    MavLandedState, MavMessage, MavModeFlag, OBSTACLE_DISTANCE_DATA,
};
use std::time::Duration;
use swarmpilot_sitl::Vec3;
use swarmpilot_sitl::autopilot::Flavour;
use tokio::time::Instant;

use crate::daemon::frame::GeoFrame;

/// Positions farther than this from the frame origin are absurd (m).
pub const MAX_RANGE_M: f32 = 10_000.0;
/// Speeds above this are absurd for a multicopter (m/s).
pub const MAX_SPEED: f32 = 60.0;
/// Positions are checked against every sample of this last stretch of time (s): a
/// speed over a window, so a fast drift is caught however finely it is sampled.
pub const SPEED_WINDOW_S: f32 = 1.0;
/// What a receiver's position may jump besides MAX_SPEED (m): GNSS noise and re-locks.
pub const POSITION_NOISE_M: f32 = 5.0;
/// The speed window keeps one position per this many seconds (200 Hz, the highest
/// `position_hz`, is 5 ms apart).
const SPEED_SPACING_S: f32 = 0.004;

/// How fast the boot clock's base pair is let age (s per s): more than two clocks drift.
const CLOCK_CREEP: f64 = 1e-3;

/// The autopilot's clock read on the daemon's, for judging how fast a vehicle moved: when
/// a position was measured, from its `time_boot_ms` and the (arrival, boot time) pair of
/// least latency seen. A backlog that arrives in one read after a link stall keeps its
/// samples' spacing (by arrival they are all one instant). A stamp is never later than
/// its arrival, and a clock that stands still or goes back (a reboot, an autopilot that
/// leaves it 0) gives the arrival itself, so a sender cannot loosen the check with it.
#[derive(Clone, Copy, Debug, Default)]
struct BootClock {
    base: Option<(Instant, u32)>,
    last: Option<u32>,
}

impl BootClock {
    /// When the sample with `boot_ms` that arrived `now` was measured.
    fn stamp(&mut self, now: Instant, boot_ms: u32) -> Instant {
        let advancing = self.last.is_none_or(|l| boot_ms > l);
        self.last = Some(boot_ms);
        if let Some((at, boot)) = self.base
            && advancing
            && boot_ms >= boot
        {
            let creep = now.saturating_duration_since(at).mul_f64(CLOCK_CREEP);
            let measured = at + Duration::from_millis(u64::from(boot_ms - boot)) + creep;
            if measured < now {
                return measured;
            }
        }
        self.base = Some((now, boot_ms));
        now
    }
}

/// A timestamped position and velocity.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Sample {
    /// When it arrived.
    pub at: Instant,
    /// Position (NED, m).
    pub pos: Vec3,
    /// Velocity (NED, m/s).
    pub vel: Vec3,
    /// The autopilot's clock when it was measured (`time_boot_ms`).
    pub boot_ms: u32,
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
            // rem_euclid rounds a hair below 0 up to 360.0 itself: that is bearing 0.
            let rel = (bearing - turn - self.offset_deg).rem_euclid(360.0) % 360.0;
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
    /// Last OBSTACLE_DISTANCE.
    pub obstacles: Option<Obstacles>,
    /// Heading from GLOBAL_POSITION_INT.hdg (deg clockwise from north), when it is known.
    pub heading_deg: Option<f32>,
    /// Last STATUSTEXT.
    pub last_text: Option<String>,
    /// A chunked STATUSTEXT being put back together.
    chunks: Chunks,
    /// Shared-frame positions of the last SPEED_WINDOW_S, oldest first, each stamped
    /// when it was measured ([`BootClock`]).
    recent: std::collections::VecDeque<(Instant, Vec3)>,
    clock: BootClock,
}

/// Reassembles STATUSTEXT's chunked form: chunks of one id in sequence, the last one
/// NUL-terminated. A chunk out of sequence drops what was gathered.
#[derive(Clone, Debug, Default)]
struct Chunks {
    id: u16,
    next: u8,
    text: Vec<u8>,
}

impl Chunks {
    /// The longest text kept (bytes): a flood of chunks cannot grow it further.
    const MAX: usize = 1000;

    /// Takes one STATUSTEXT's text bytes; returns a whole text when it is complete.
    fn take(&mut self, id: u16, seq: u8, part: &[u8], last: bool) -> Option<String> {
        if id == 0 {
            return Some(String::from_utf8_lossy(part).into_owned());
        }
        if seq == 0 || (id, seq) != (self.id, self.next) {
            self.text.clear();
            if seq != 0 {
                self.id = 0;
                return None;
            }
        }
        (self.id, self.next) = (id, seq.wrapping_add(1));
        let room = Self::MAX.saturating_sub(self.text.len());
        self.text.extend_from_slice(&part[..part.len().min(room)]);
        if !last {
            return None;
        }
        self.id = 0;
        Some(String::from_utf8_lossy(&std::mem::take(&mut self.text)).into_owned())
    }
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
    /// Refuses a position measured at `now` reached faster than MAX_SPEED (beyond
    /// POSITION_NOISE_M) from any position of the last SPEED_WINDOW_S: a glitch, a spoofer
    /// or an impostor.
    fn check_speed(&mut self, now: Instant, pos: Vec3) -> Result<(), Absurd> {
        // The newest sample stays however old: a jump is always judged against where the
        // vehicle last was, never against an empty window (stamps a sender bunched up
        // with a slow time_boot_ms, then skipped past with a true one).
        while self.recent.len() > 1
            && let Some(&(at, _)) = self.recent.front()
            && now.saturating_duration_since(at).as_secs_f32() > SPEED_WINDOW_S
        {
            self.recent.pop_front();
        }
        for &(at, p) in &self.recent {
            let dt = now.saturating_duration_since(at).as_secs_f32();
            let moved = (pos - p).length();
            if moved > MAX_SPEED * dt + POSITION_NOISE_M {
                return Err(Absurd(format!(
                    "position moved {moved:.1} m in {dt:.2} s (over {MAX_SPEED} m/s)"
                )));
            }
        }
        // One position per SPEED_SPACING_S (the slot's first): a flood stamped alike cannot
        // grow the window, and this loop over it, past SPEED_WINDOW_S / SPEED_SPACING_S.
        if self.recent.back().is_none_or(|&(at, _)| {
            now.saturating_duration_since(at).as_secs_f32() >= SPEED_SPACING_S
        }) {
            self.recent.push_back((now, pos));
        }
        Ok(())
    }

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
            MavMessage::HEARTBEAT(h) => self.on_heartbeat(h, now),
            MavMessage::GLOBAL_POSITION_INT(g) => self.on_global(g, now, frame)?,
            MavMessage::LOCAL_POSITION_NED(l) => self.on_local(l, now)?,
            MavMessage::EXTENDED_SYS_STATE(e) => self.landed = Some(e.landed_state),
            MavMessage::OBSTACLE_DISTANCE(o) => self.on_obstacles(o, now),
            MavMessage::STATUSTEXT(t) => {
                let end = t.text.iter().position(|&b| b == 0);
                let part = &t.text[..end.unwrap_or(t.text.len())];
                if let Some(text) = self.chunks.take(t.id, t.chunk_seq, part, end.is_some()) {
                    self.last_text = Some(text);
                }
            }
            _ => {}
        }
        Ok(())
    }

    /// HEARTBEAT: its flavour (kept when the autopilot field names neither), mode and
    /// armed state. One that says it is no autopilot (MAV_AUTOPILOT_INVALID: a GCS or a
    /// companion on the vehicle's ids) is not the vehicle's: its zero mode and disarmed
    /// state would stand the daemon down.
    fn on_heartbeat(&mut self, h: &HEARTBEAT_DATA, now: Instant) {
        if h.autopilot == MavAutopilot::MAV_AUTOPILOT_INVALID {
            return;
        }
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

    /// GLOBAL_POSITION_INT: the shared-frame sample, checked (range, speed, and the
    /// speed since the recent positions), and the heading when it is known.
    fn on_global(
        &mut self,
        g: &GLOBAL_POSITION_INT_DATA,
        now: Instant,
        frame: &GeoFrame,
    ) -> Result<(), Absurd> {
        // ArduPilot streams its default location, lat = lon = 0, until it has a fix or an EKF
        // origin (the normal case when it starts alongside the daemon): no position at all,
        // not one 5,000 km away to quarantine the vehicle for.
        if g.lat == 0 && g.lon == 0 {
            return Ok(());
        }
        let (lat, lon) = (f64::from(g.lat) * 1e-7, f64::from(g.lon) * 1e-7);
        if lat.abs() > 90.0 || lon.abs() > 180.0 {
            return Err(Absurd(format!("GLOBAL_POSITION_INT lat/lon {lat}, {lon}")));
        }
        let pos = frame.to_ned(lat, lon, f64::from(g.alt) * 1e-3);
        let pos = check("GLOBAL_POSITION_INT position", pos, MAX_RANGE_M)?;
        let vel = Vec3::new(f32::from(g.vx), f32::from(g.vy), f32::from(g.vz)) * 0.01;
        let vel = check("GLOBAL_POSITION_INT velocity", vel, MAX_SPEED)?;
        let mut clock = self.clock;
        self.check_speed(clock.stamp(now, g.time_boot_ms), pos)?;
        self.clock = clock;
        self.global = Some(Sample {
            at: now,
            pos,
            vel,
            boot_ms: g.time_boot_ms,
        });
        self.heading_deg = (g.hdg != u16::MAX).then(|| f32::from(g.hdg) * 0.01);
        Ok(())
    }

    /// LOCAL_POSITION_NED: the vehicle's own-frame sample, checked.
    fn on_local(&mut self, l: &LOCAL_POSITION_NED_DATA, now: Instant) -> Result<(), Absurd> {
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
        self.local = Some(Sample {
            at: now,
            pos,
            vel,
            boot_ms: l.time_boot_ms,
        });
        Ok(())
    }

    /// OBSTACLE_DISTANCE in metres; a reading without a usable bin width or offset is
    /// ignored.
    fn on_obstacles(&mut self, o: &OBSTACLE_DISTANCE_DATA, now: Instant) {
        let inc = if o.increment_f > 0.0 {
            o.increment_f
        } else {
            f32::from(o.increment)
        };
        if !(inc.is_finite() && inc > 0.0 && o.angle_offset.is_finite()) {
            return;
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
}

#[cfg(test)]
mod tests;
