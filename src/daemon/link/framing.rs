//! One link's framing: our ids and sequence on what goes out, the scanner and its
//! counters on what comes in (other systems' frames counted and dropped), the tlog, and
//! what the heartbeat follows: the daemon's health and whether it is in charge of the vehicle.

use std::net::SocketAddr;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{Arc, Mutex};

use mavlink::MavHeader;
use mavlink::dialects::common::{
    HEARTBEAT_DATA, MavAutopilot, MavMessage, MavModeFlag, MavState, MavType,
};
use swarmpilot_sitl::autopilot::wire::{self, LinkStats, Scanned, Scanner};
use tokio::sync::{mpsc, watch};
use tokio::time::Instant;

use super::{COMPID, HEALTH_TIMEOUT, Inbound, Tlog};

/// A link's state beside its socket or device.
pub(super) struct Io {
    pub(super) vehicle: usize,
    pub(super) vehicle_sysid: u8,
    pub(super) sysid: u8,
    /// Sysids heard on this link that are not its vehicle's (warned once each).
    pub(super) foreign: Vec<u8>,
    pub(super) foreign_frames: u64,
    pub(super) seq: u8,
    pub(super) scanner: Scanner,
    pub(super) inbound: mpsc::Sender<Inbound>,
    pub(super) health: watch::Receiver<Instant>,
    /// Set by the swarm: whether the daemon commands the vehicle (see [`Io::beats`]).
    pub(super) in_charge: Arc<AtomicBool>,
    /// Whether the vehicle's autopilot has spoken on this link.
    pub(super) heard: bool,
    pub(super) stats: Arc<Mutex<LinkStats>>,
    pub(super) tlog: Option<Tlog>,
    pub(super) buf: Vec<u8>,
}

impl Io {
    pub(super) fn encode(&mut self, msg: &MavMessage) -> &[u8] {
        let header = MavHeader {
            system_id: self.sysid.into(),
            component_id: COMPID,
            sequence: self.seq,
        };
        self.seq = self.seq.wrapping_add(1);
        wire::encode(&mut self.buf, header, msg, self.scanner.signing());
        if let Some(t) = &self.tlog
            && let Ok(mut w) = t.lock()
        {
            let _ = wire::tlog_record(&mut *w, &self.buf);
        }
        &self.buf
    }

    /// Takes received bytes and forwards every good frame of the vehicle's; other
    /// systems' frames are counted and dropped. `Some(true)` when one of the vehicle's
    /// autopilot's (component 1) frames was among them, `None` when the daemon is gone.
    pub(super) async fn take(
        &mut self,
        bytes: &[u8],
        datagram: bool,
        peer: Option<SocketAddr>,
    ) -> Option<bool> {
        if datagram {
            self.scanner.push_datagram(bytes);
        } else {
            self.scanner.push(bytes);
        }
        let at = Instant::now();
        let mut autopilot = false;
        while let Some(s) = self.scanner.next_frame() {
            let Scanned::Frame(f) = s else { continue };
            if let Some(t) = &self.tlog
                && let Ok(mut w) = t.lock()
            {
                let _ = wire::tlog_record(&mut *w, &f.bytes);
            }
            let sysid = f.header.system_id as u8;
            if sysid != self.vehicle_sysid {
                self.on_foreign(sysid, peer);
                continue;
            }
            autopilot |= f.header.component_id == 1;
            let msg = Inbound {
                vehicle: self.vehicle,
                header: f.header,
                msg: f.message,
                peer,
                at,
            };
            if self.inbound.send(msg).await.is_err() {
                return None;
            }
        }
        if datagram {
            self.scanner.end_datagram();
        }
        self.publish();
        self.heard |= autopilot;
        Some(autopilot)
    }

    /// A valid frame from another system: that link's problem, never another vehicle's.
    pub(super) fn on_foreign(&mut self, sysid: u8, peer: Option<SocketAddr>) {
        self.foreign_frames += 1;
        if !self.foreign.contains(&sysid) {
            self.foreign.push(sysid);
            let from = peer.map_or(String::new(), |p| format!(" from {p}"));
            tracing::warn!(
                "link of sysid {}: frames of sysid {sysid}{from} ignored (counted as foreign)",
                self.vehicle_sysid
            );
        }
    }

    pub(super) fn publish(&self) {
        if let Ok(mut s) = self.stats.lock() {
            let (sent, failed, refused) = (s.sent, s.send_failed, s.refused_clients);
            *s = self.scanner.stats;
            (s.sent, s.send_failed, s.refused_clients) = (sent, failed, refused);
            s.foreign = self.foreign_frames;
        }
    }

    /// Counts a `tcpin` client closed unheard.
    pub(super) fn refused_client(&self) {
        if let Ok(mut s) = self.stats.lock() {
            s.refused_clients += 1;
        }
    }

    pub(super) fn sent(&self, ok: bool) {
        if let Ok(mut s) = self.stats.lock() {
            if ok {
                s.sent += 1;
            } else {
                s.send_failed += 1;
            }
        }
    }

    /// Whether a heartbeat goes out now: while the daemon is healthy and in charge of the
    /// vehicle. ArduPilot's GCS failsafe watches our sysid's heartbeats alone, so one sent
    /// to a vehicle nobody commands (quarantined, another process's) would keep it hovering
    /// in GUIDED for ever. Until its autopilot first speaks, the
    /// heartbeat is also what opens a `udpout` path for its telemetry.
    pub(super) fn beats(&self) -> bool {
        self.health.borrow().elapsed() < HEALTH_TIMEOUT
            && (self.in_charge.load(Ordering::Relaxed) || !self.heard)
    }
}

pub(super) fn heartbeat() -> MavMessage {
    MavMessage::HEARTBEAT(HEARTBEAT_DATA {
        custom_mode: 0,
        mavtype: MavType::MAV_TYPE_ONBOARD_CONTROLLER,
        autopilot: MavAutopilot::MAV_AUTOPILOT_INVALID,
        base_mode: MavModeFlag::empty(),
        system_status: MavState::MAV_STATE_ACTIVE,
        mavlink_version: 3,
    })
}
