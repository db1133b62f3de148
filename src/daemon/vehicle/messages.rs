//! Messages from its autopilot: telemetry checked (a bad value quarantines it), acks and
//! parameter values passed on, and the local frame's offset kept from position pairs.

use mavlink::dialects::common::MavMessage;
use swarmpilot_sitl::Vec3;
use tokio::time::Instant;

use super::{Phase, Vehicle};
use crate::daemon::frame::GeoFrame;

/// An offset this far (m) from the kept one is a jump of the local frame, not noise.
const OFFSET_JUMP_M: f32 = 2.0;
/// Consecutive agreeing pairs that confirm a jump. Each message pairs with the other
/// kind's latest, so one bad sample makes at most two.
const OFFSET_JUMP_PAIRS: u8 = 5;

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
        let dt =
            g.at.max(l.at)
                .saturating_duration_since(g.at.min(l.at))
                .as_secs_f32();
        if dt > 0.03 {
            return;
        }
        // Project the older sample to the newer one's time with its velocity.
        let (gp, lp) = if g.at >= l.at {
            (g.pos, l.pos + l.vel * dt)
        } else {
            (g.pos + g.vel * dt, l.pos)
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
