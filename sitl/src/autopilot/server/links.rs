//! Each drone's side of the wire: its sockets, its links (a scanner and the message
//! streams of each), its signing state, and the streams each flavour sends by default.

use std::net::{SocketAddr, TcpListener, TcpStream, UdpSocket};
use std::sync::Arc;

use mavlink::SigningData;

use super::super::flavour::Flavour;
use super::super::protocol::msg;
use super::super::wire::{LinkStats, Scanner};
use super::Endpoint;

/// One link of a drone's: a UDP partner or a TCP client, read by its own scanner.
pub(super) struct Link {
    pub(super) scanner: Scanner,
    pub(super) io: LinkIo,
    /// `(message id, interval s (infinite = off), next due)`.
    pub(super) streams: Vec<(u32, f64, f64)>,
    pub(super) closed: bool,
}

/// Where a link's frames go.
pub(super) enum LinkIo {
    /// To `partner`; `locked` once a PX4 link has taken its first sender for good (an
    /// ArduPilot link's stays its `remote`).
    Udp {
        partner: SocketAddr,
        locked: bool,
    },
    Tcp(TcpStream),
}

/// One drone's endpoint: its socket or listener, its links, sequence and signing.
pub(super) struct DroneIo {
    pub(super) endpoint: Endpoint,
    pub(super) udp: Option<UdpSocket>,
    pub(super) tcp: Option<TcpListener>,
    pub(super) links: Vec<Link>,
    pub(super) retired: LinkStats,
    pub(super) seq: u8,
    pub(super) tx_signing: Option<SigningData>,
    /// Verification state shared by all of this drone's links (replays are per drone).
    pub(super) rx_signing: RxSigning,
}

pub(super) type RxSigning = Option<Arc<(SigningData, [u8; 32])>>;

/// Messages each drone streams by default and their rates (Hz), per flavour. PX4's are its
/// onboard-link defaults; ArduPilot's are typical SRx stream rates.
pub(super) fn default_streams(f: Flavour) -> &'static [(u32, f64)] {
    match f {
        Flavour::Px4 => &[
            (msg::HEARTBEAT, 1.0),
            (msg::SYS_STATUS, 5.0),
            (msg::SYSTEM_TIME, 1.0),
            (msg::ATTITUDE, 100.0),
            (msg::LOCAL_POSITION_NED, 30.0),
            (msg::GLOBAL_POSITION_INT, 50.0),
            (msg::POSITION_TARGET_LOCAL_NED, 10.0),
            (msg::HOME_POSITION, 0.5),
            (msg::EXTENDED_SYS_STATE, 5.0),
            (msg::OBSTACLE_DISTANCE, 10.0),
            (msg::GPS_RAW_INT, 10.0),
            (msg::VFR_HUD, 10.0),
        ],
        Flavour::ArduPilot => &[
            (msg::HEARTBEAT, 1.0),
            (msg::SYS_STATUS, 2.0),
            (msg::SYSTEM_TIME, 1.0),
            (msg::ATTITUDE, 10.0),
            (msg::LOCAL_POSITION_NED, 10.0),
            (msg::GLOBAL_POSITION_INT, 10.0),
            (msg::POSITION_TARGET_LOCAL_NED, 4.0),
            (msg::HOME_POSITION, 0.2),
            (msg::EXTENDED_SYS_STATE, 2.0),
            (msg::OBSTACLE_DISTANCE, 5.0),
            (msg::GPS_RAW_INT, 2.0),
            (msg::VFR_HUD, 4.0),
        ],
    }
}

/// Messages that can be requested or streamed on request.
pub(super) const PRODUCIBLE: [u32; 14] = [
    msg::HEARTBEAT,
    msg::SYS_STATUS,
    msg::SYSTEM_TIME,
    msg::ATTITUDE,
    msg::LOCAL_POSITION_NED,
    msg::GLOBAL_POSITION_INT,
    msg::POSITION_TARGET_LOCAL_NED,
    msg::AUTOPILOT_VERSION,
    msg::HOME_POSITION,
    msg::EXTENDED_SYS_STATE,
    msg::OBSTACLE_DISTANCE,
    msg::GPS_RAW_INT,
    msg::VFR_HUD,
    msg::PROTOCOL_VERSION,
];

impl Link {
    pub(super) fn new(flavour: Flavour, signing: RxSigning, io: LinkIo) -> Self {
        let streams = default_streams(flavour)
            .iter()
            .map(|&(id, hz)| (id, 1.0 / hz, 0.0))
            .collect();
        Self {
            scanner: Scanner::with_signing(signing),
            io,
            streams,
            closed: false,
        }
    }
}

pub(super) fn add_stats(into: &mut LinkStats, s: &LinkStats) {
    into.frames += s.frames;
    into.garbage_bytes += s.garbage_bytes;
    into.truncated += s.truncated;
    into.bad_crc += s.bad_crc;
    into.unknown_id += s.unknown_id;
    into.undecodable += s.undecodable;
    into.bad_flags += s.bad_flags;
    into.unsigned_rejected += s.unsigned_rejected;
    into.bad_signature += s.bad_signature;
    into.replayed += s.replayed;
    into.sent += s.sent;
    into.send_failed += s.send_failed;
    into.refused_clients += s.refused_clients;
}
