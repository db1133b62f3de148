//! Messages from its autopilot: telemetry checked (a bad value quarantines it), acks and
//! parameter values passed on, and the local frame's offset kept from position pairs.

use mavlink::dialects::common::MavMessage;
use swarmpilot_sitl::Vec3;
use tokio::time::Instant;

use super::{Phase, Sample, Vehicle};
use crate::daemon::frame::GeoFrame;

/// An offset this far (m) from the kept one is a jump of the local frame, not noise.
const OFFSET_JUMP_M: f32 = 2.0;
/// Consecutive agreeing pairs that confirm a jump. A pair takes a new sample of each kind,
/// so one bad sample is in one pair, however slow the other stream.
const OFFSET_JUMP_PAIRS: u8 = 5;
/// The most a pair's samples may be measured apart (s): at 1 Hz, the nearest are half a
/// period apart at worst; projected by the velocity, hover or cruise, the error is small.
const PAIR_MEASURED_S: f32 = 0.6;
/// The most a pair's samples may arrive apart (s).
const PAIR_STALE_S: f32 = 1.5;
/// Without `time_boot_ms`, the most a pair's samples may arrive apart (s).
const PAIR_ARRIVAL_S: f32 = 0.03;

/// Seconds from a global sample's measurement to a local one's (positive: the local later)
/// by the autopilot's clock, or None where they are too far apart to pair. By arrival,
/// PX4's two streams at a low `position_hz` can stay up to half a period apart for good
/// (each keeps its own phase), and a backlog read at once would look simultaneous.
fn measured_gap(g: &Sample, l: &Sample) -> Option<f32> {
    let (first, last) = (g.at.min(l.at), g.at.max(l.at));
    let arrival = last.saturating_duration_since(first).as_secs_f32();
    if g.boot_ms == 0 || l.boot_ms == 0 {
        // No clock to read: only arrivals this close are a pair.
        let signed = if l.at >= g.at { arrival } else { -arrival };
        return (arrival <= PAIR_ARRIVAL_S).then_some(signed);
    }
    // Arrivals far apart are from either side of a stall or a reboot, whatever the clock.
    let measured = (f64::from(l.boot_ms) - f64::from(g.boot_ms)) as f32 * 1e-3;
    (arrival <= PAIR_STALE_S && measured.abs() <= PAIR_MEASURED_S).then_some(measured)
}

impl Vehicle {
    /// Takes one message from the vehicle's autopilot.
    pub fn on_message(&mut self, msg: &MavMessage, now: Instant, frame: &GeoFrame) {
        if matches!(self.phase, Phase::Quarantined(_)) {
            return;
        }
        if let Err(e) = self.tel.update(msg, now, frame) {
            self.quarantine(now, e.0);
            return;
        }
        match msg {
            MavMessage::COMMAND_ACK(a) => self.cmd.on_ack(a, now),
            MavMessage::PARAM_VALUE(p) => {
                if let Some(f) = &mut self.failsafe {
                    f.on_value(p);
                }
            }
            MavMessage::STATUSTEXT(_) => {
                if let Some(t) = &self.tel.last_text {
                    tracing::info!(vehicle = %self.cfg.name, "autopilot says: {t}");
                }
            }
            MavMessage::LOCAL_POSITION_NED(_) | MavMessage::GLOBAL_POSITION_INT(_) => {
                self.update_offset();
            }
            _ => {}
        }
    }

    /// Re-estimates the local frame's offset from a pair of samples close in time. The EKF
    /// origin does not move, so the offset is smoothed heavily once known.
    fn update_offset(&mut self) {
        let (Some(g), Some(l)) = (self.tel.global, self.tel.local) else {
            return;
        };
        let Some(dt) = measured_gap(&g, &l) else {
            return;
        };
        if self.paired.is_some_and(|(pg, pl)| pg == g || pl == l) {
            return;
        }
        self.paired = Some((g, l));
        // Project the older sample to the newer one's time with its velocity.
        let (gp, lp) = if dt >= 0.0 {
            (g.pos + g.vel * dt, l.pos)
        } else {
            (g.pos, l.pos - l.vel * dt)
        };
        let off = gp - lp;
        match self.local_offset {
            Some(o) if (o - off).length() < OFFSET_JUMP_M => {
                self.local_offset = Some(o + (off - o) * 0.05);
                self.offset_jump = None;
            }
            // A jump (an EKF reset) is taken once that many pairs in a row agree on it:
            // one bad sample cannot move every position setpoint.
            Some(_) => {
                let seen = match self.offset_jump {
                    Some((j, n)) if (j - off).length() < OFFSET_JUMP_M => n + 1,
                    _ => 1,
                };
                self.offset_jump = Some((off, seen));
                if seen >= OFFSET_JUMP_PAIRS {
                    (self.local_offset, self.offset_jump) = (Some(off), None);
                }
            }
            None => self.local_offset = Some(off),
        }
    }

    /// A shared-frame point in the vehicle's own LOCAL_NED frame.
    pub fn to_local(&self, p: Vec3) -> Option<Vec3> {
        self.local_offset.map(|o| p - o)
    }
}
