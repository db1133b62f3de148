//! MAVLink framing for the SITL: an incremental frame scanner that counts every kind of
//! bad input, and an encoder with optional signing.
//!
//! We scan frames ourselves (rather than use the crate's reader) so that garbage, truncated
//! frames, bad CRCs, unknown ids, bad signatures and replays are each counted, and so that a
//! COMMAND_LONG/INT with a command id outside the dialect can still be answered UNSUPPORTED.

use mavlink::dialects::common::MavMessage;
use mavlink::{
    MAVLinkV1MessageRaw, MAVLinkV2MessageRaw, MavHeader, MavlinkVersion, Message, SigningData,
};
use serde::Serialize;

const STX_V1: u8 = 0xFE;
const STX_V2: u8 = 0xFD;
const IFLAG_SIGNED: u8 = 0x01;

/// Counters of what arrived on a link, good and bad.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize)]
pub struct LinkStats {
    /// Frames accepted and decoded.
    pub frames: u64,
    /// Bytes skipped while looking for a frame start.
    pub garbage_bytes: u64,
    /// Frames cut short (a datagram ended inside one).
    pub truncated: u64,
    /// Frames whose checksum did not match.
    pub bad_crc: u64,
    /// Frames with a message id outside the dialect.
    pub unknown_id: u64,
    /// Frames that passed the checksum but did not decode (bad enum value, ...).
    pub undecodable: u64,
    /// Frames with incompatibility flags we do not support.
    pub bad_flags: u64,
    /// Unsigned frames refused because signing is required.
    pub unsigned_rejected: u64,
    /// Signed frames whose signature is wrong.
    pub bad_signature: u64,
    /// Correctly signed frames refused for an old timestamp (replays).
    pub replayed: u64,
    /// Valid frames from a system other than the link's own vehicle, dropped (the
    /// daemon's links; a SITL drone answers every sender).
    pub foreign: u64,
    /// Frames sent.
    pub sent: u64,
    /// Frames that could not be sent (socket full or closed).
    pub send_failed: u64,
    /// TCP clients closed at connect: a SITL drone's past its
    /// [`crate::autopilot::server::MAX_CLIENTS`], a daemon `tcpin` link's from a host
    /// other than its vehicle's.
    pub refused_clients: u64,
}

/// One decoded frame.
#[derive(Clone, Debug)]
pub struct Frame {
    /// Sender's header.
    pub header: MavHeader,
    /// The payload, decoded (CRC checked).
    pub message: MavMessage,
    /// The raw bytes (for the tlog).
    pub bytes: Vec<u8>,
}

/// A command whose id the dialect does not know: all a reply needs.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct UnknownCommand {
    /// Sender.
    pub header: MavHeader,
    /// Raw MAV_CMD number.
    pub command: u16,
    /// Addressed system.
    pub target_system: u8,
    /// Addressed component.
    pub target_component: u8,
}

/// What the scanner found.
#[derive(Clone, Debug)]
pub enum Scanned {
    /// A good frame.
    Frame(Box<Frame>),
    /// A command with an unknown MAV_CMD (to be answered UNSUPPORTED).
    UnknownCommand(UnknownCommand),
}

/// Incremental scanner: push bytes in, take frames out.
pub struct Scanner {
    buf: Vec<u8>,
    /// Where the unread bytes of `buf` begin: consumed bytes are only dropped once per push,
    /// so a datagram of false starts costs a pass, not a shift of the buffer per byte.
    at: usize,
    /// Whether `buf` holds one whole datagram ([`Scanner::push_datagram`]): a frame start
    /// it cannot complete is then a false start, since no more bytes will come.
    whole: bool,
    /// In a whole datagram, the first start it could not complete: the bytes from there to
    /// the next frame are garbage, and to the end, a truncated frame.
    cut: Option<usize>,
    /// Shared by every link of a drone, so a replay on a new connection is still a replay.
    signing: Option<std::sync::Arc<(SigningData, [u8; 32])>>,
    /// What it has seen.
    pub stats: LinkStats,
}

impl Scanner {
    /// A scanner; with `key`, only correctly signed MAVLink 2 frames are accepted.
    pub fn new(key: Option<[u8; 32]>) -> Self {
        let signing = key.map(|k| {
            std::sync::Arc::new((
                SigningData::from_config(mavlink::SigningConfig::new(k, 0, true, false)),
                k,
            ))
        });
        Self::with_signing(signing)
    }

    /// A scanner verifying against shared signing state (timestamps tracked across links).
    pub fn with_signing(signing: Option<std::sync::Arc<(SigningData, [u8; 32])>>) -> Self {
        Self {
            buf: Vec::with_capacity(4096),
            at: 0,
            whole: false,
            cut: None,
            signing,
            stats: LinkStats::default(),
        }
    }

    /// Appends received bytes.
    pub fn push(&mut self, bytes: &[u8]) {
        self.buf.drain(..self.at);
        self.at = 0;
        self.buf.extend_from_slice(bytes);
    }

    /// Takes one whole datagram (UDP): a start inside it that cannot complete (a false
    /// start in an unknown message's payload, a cut frame) hides none of the frames after
    /// it. End it with [`Scanner::end_datagram`].
    pub fn push_datagram(&mut self, bytes: &[u8]) {
        self.push(bytes);
        self.whole = true;
        self.cut = None;
    }

    /// The bytes not yet scanned.
    fn rest(&self) -> &[u8] {
        &self.buf[self.at..]
    }

    fn clear(&mut self) {
        self.buf.clear();
        self.at = 0;
    }

    /// Ends a datagram: whatever is left is a truncated frame or garbage.
    pub fn end_datagram(&mut self) {
        self.whole = false;
        if self.cut.take().is_some() {
            self.stats.truncated += 1;
            self.clear();
            return;
        }
        match self.rest().first() {
            None => {}
            Some(&b) if b == STX_V2 || b == STX_V1 => self.stats.truncated += 1,
            Some(_) => self.stats.garbage_bytes += self.rest().len() as u64,
        }
        self.clear();
    }

    /// The next frame, or `None` when more bytes are needed.
    pub fn next_frame(&mut self) -> Option<Scanned> {
        loop {
            let start = self.rest().iter().position(|&b| b == STX_V2 || b == STX_V1);
            match start {
                None => {
                    if self.cut.is_none() {
                        self.stats.garbage_bytes += self.rest().len() as u64;
                    }
                    self.clear();
                    return None;
                }
                Some(s) => {
                    if self.cut.is_none() {
                        self.stats.garbage_bytes += s as u64;
                    }
                    self.at += s;
                }
            }
            let head = self.rest();
            if head.len() < 3 {
                if self.short() {
                    continue;
                }
                return None;
            }
            let v2 = head[0] == STX_V2;
            let payload_len = usize::from(head[1]);
            let len = if v2 {
                let flags = head[2];
                if flags & !IFLAG_SIGNED != 0 {
                    self.stats.bad_flags += 1;
                    self.at += 1;
                    continue;
                }
                10 + payload_len + 2 + if flags & IFLAG_SIGNED != 0 { 13 } else { 0 }
            } else {
                6 + payload_len + 2
            };
            if head.len() < len {
                if self.short() {
                    continue;
                }
                return None;
            }
            let outcome = if v2 {
                self.decode_v2(len)
            } else {
                self.decode_v1(len)
            };
            match outcome {
                Ok(s) => {
                    if let Some(c) = self.cut.take() {
                        self.stats.garbage_bytes += (self.at - c) as u64;
                    }
                    self.at += len;
                    self.stats.frames += u64::from(matches!(s, Scanned::Frame(_)));
                    return Some(s);
                }
                Err(Skip::Frame) => self.at += len,
                // A false start (or a corrupt frame): resynchronise one byte later.
                Err(Skip::Byte) => self.at += 1,
            }
        }
    }

    /// A start too short to complete: in a whole datagram, passed over (true); in a
    /// stream, waited on (false).
    fn short(&mut self) -> bool {
        if self.whole {
            self.cut.get_or_insert(self.at);
            self.at += 1;
        }
        self.whole
    }

    fn decode_v2(&mut self, len: usize) -> Result<Scanned, Skip> {
        let mut raw = MAVLinkV2MessageRaw::new();
        raw.as_mut_slice()[..len].copy_from_slice(&self.rest()[..len]);
        let id = raw.message_id();
        let known = MavMessage::default_message_from_id(id).is_some();
        if !known {
            // The checksum cannot be checked without the id's CRC extra, so this may be a
            // false start inside other data: resynchronise a byte on, not a frame on.
            self.stats.unknown_id += 1;
            return Err(Skip::Byte);
        }
        if !raw.has_valid_crc::<MavMessage>() {
            self.stats.bad_crc += 1;
            return Err(Skip::Byte);
        }
        let signed = raw.incompatibility_flags() & IFLAG_SIGNED != 0;
        if let Some(sk) = &self.signing {
            let (sd, key) = (&sk.0, &sk.1);
            if !signed {
                self.stats.unsigned_rejected += 1;
                return Err(Skip::Frame);
            }
            let mut sig = [0u8; 6];
            raw.calculate_signature(key, &mut sig);
            if sig != raw.signature_value() {
                self.stats.bad_signature += 1;
                return Err(Skip::Frame);
            }
            if !sd.verify_signature(&raw) {
                self.stats.replayed += 1;
                return Err(Skip::Frame);
            }
        }
        let header = MavHeader {
            system_id: raw.system_id(),
            component_id: raw.component_id(),
            sequence: raw.sequence(),
        };
        self.parsed(MavlinkVersion::V2, header, id, raw.payload(), len)
    }

    fn decode_v1(&mut self, len: usize) -> Result<Scanned, Skip> {
        let mut raw = MAVLinkV1MessageRaw::new();
        raw.as_mut_slice()[..len].copy_from_slice(&self.rest()[..len]);
        let id = u32::from(raw.message_id());
        if MavMessage::default_message_from_id(id).is_none() {
            self.stats.unknown_id += 1;
            return Err(Skip::Byte);
        }
        if !raw.has_valid_crc::<MavMessage>() {
            self.stats.bad_crc += 1;
            return Err(Skip::Byte);
        }
        if self.signing.is_some() {
            // MAVLink 1 cannot be signed.
            self.stats.unsigned_rejected += 1;
            return Err(Skip::Frame);
        }
        let header = MavHeader {
            system_id: u32::from(raw.system_id()),
            component_id: raw.component_id(),
            sequence: raw.sequence(),
        };
        self.parsed(MavlinkVersion::V1, header, id, raw.payload(), len)
    }

    /// A frame that passed its checksum but did not decode. Commands are decoded by hand so
    /// an unknown MAV_CMD still gets its UNSUPPORTED.
    /// The frame of the `len` bytes at the read offset, its payload parsed as `id`.
    fn parsed(
        &mut self,
        version: MavlinkVersion,
        header: MavHeader,
        id: u32,
        payload: &[u8],
        len: usize,
    ) -> Result<Scanned, Skip> {
        match MavMessage::parse(version, id, payload) {
            Ok(message) => Ok(Scanned::Frame(Box::new(Frame {
                header,
                message,
                bytes: self.rest()[..len].to_vec(),
            }))),
            Err(_) => self.undecodable(header, id, payload),
        }
    }

    fn undecodable(&mut self, header: MavHeader, id: u32, payload: &[u8]) -> Result<Scanned, Skip> {
        // MAVLink 2 trims trailing zeros from payloads; pad back.
        let mut p = [0u8; 64];
        let n = payload.len().min(64);
        p[..n].copy_from_slice(&payload[..n]);
        let command = match id {
            // COMMAND_LONG: 7 floats, then command (u16), target system, target component.
            76 => Some((u16::from_le_bytes([p[28], p[29]]), p[30], p[31])),
            // COMMAND_INT: 4 floats, 2 i32, 1 float, then command, target system, component.
            75 => Some((u16::from_le_bytes([p[28], p[29]]), p[30], p[31])),
            _ => None,
        };
        match command {
            Some((command, target_system, target_component)) => {
                self.stats.frames += 1;
                Ok(Scanned::UnknownCommand(UnknownCommand {
                    header,
                    command,
                    target_system,
                    target_component,
                }))
            }
            None => {
                self.stats.undecodable += 1;
                Err(Skip::Frame)
            }
        }
    }

    /// Whether this link requires signing.
    pub fn signing(&self) -> Option<&SigningData> {
        self.signing.as_ref().map(|s| &s.0)
    }
}

enum Skip {
    Frame,
    Byte,
}

/// Appends one frame to a tlog: the wall-clock time in microseconds since the Unix epoch
/// (big-endian u64), then the frame's bytes (the format MAVProxy and pymavlink read).
pub fn tlog_record(w: &mut impl std::io::Write, frame: &[u8]) -> std::io::Result<()> {
    let us = std::time::SystemTime::now()
        .duration_since(std::time::SystemTime::UNIX_EPOCH)
        .map_or(0, |d| d.as_micros() as u64);
    w.write_all(&us.to_be_bytes())?;
    w.write_all(frame)
}

/// Serialises `msg` as MAVLink 2 into `out` (cleared first), signed when `signing` is set.
pub fn encode(
    out: &mut Vec<u8>,
    header: MavHeader,
    msg: &MavMessage,
    signing: Option<&SigningData>,
) {
    out.clear();
    // Writing into a Vec cannot fail.
    let _ = mavlink::write_v2_msg_signed(out, header, msg, signing);
}

/// A COMMAND_ACK for a command id outside the dialect: serialised with a placeholder
/// command, then the command field and the checksum patched.
pub fn encode_unknown_ack(
    out: &mut Vec<u8>,
    header: MavHeader,
    cmd: &UnknownCommand,
    signing: Option<&SigningData>,
) {
    use mavlink::dialects::common::{COMMAND_ACK_DATA, MavCmd, MavResult};
    let ack = MavMessage::COMMAND_ACK(COMMAND_ACK_DATA {
        command: MavCmd::MAV_CMD_NAV_WAYPOINT,
        result: MavResult::MAV_RESULT_UNSUPPORTED,
        progress: 0,
        result_param2: 0,
        target_system: cmd.header.system_id as u8,
        target_component: cmd.header.component_id,
    });
    // Patch before signing: the signature covers the patched command and checksum.
    let mut raw = MAVLinkV2MessageRaw::new();
    match signing {
        Some(_) => raw.serialize_message_for_signing(header, &ack),
        None => raw.serialize_message(header, &ack),
    }
    patch_ack(&mut raw, cmd.command);
    if let Some(s) = signing {
        s.sign_message(&mut raw);
    }
    let len = 10 + usize::from(raw.payload_length()) + 2 + if signing.is_some() { 13 } else { 0 };
    out.clear();
    out.extend_from_slice(&raw.as_slice()[..len]);
}

fn patch_ack(raw: &mut MAVLinkV2MessageRaw, command: u16) {
    let plen = usize::from(raw.payload_length());
    // MAVLink 2 may have trimmed the payload; the command is its first two bytes, and the
    // result byte (UNSUPPORTED = 3) guarantees at least three remain.
    let buf = raw.as_mut_slice();
    buf[10..12].copy_from_slice(&command.to_le_bytes());
    let crc = mavlink::calculate_crc(&buf[1..10 + plen], MavMessage::extra_crc(77));
    buf[10 + plen..12 + plen].copy_from_slice(&crc.to_le_bytes());
}

#[cfg(test)]
mod tests;
