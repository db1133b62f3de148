//! The SITL's wire side: reading every endpoint, dispatching what arrives to its drone,
//! the message streams, and writing replies, to the links and the tlog.

use std::io::{ErrorKind, Read, Write};

use mavlink::MavHeader;
use mavlink::dialects::common::{MESSAGE_INTERVAL_DATA, MavCmd, MavMessage, MavResult};

use super::super::drone::{Outbox, ack};
use super::super::flavour::Flavour;
use super::super::protocol::msg;
use super::super::wire::{self, Scanned, encode, encode_unknown_ack};
use std::net::SocketAddr;
use std::sync::atomic::Ordering;

use super::Sitl;
use super::links::{Link, LinkIo, PRODUCIBLE, add_stats, default_streams};

/// The fastest any stream runs, however short the interval asked (PX4 likewise sends no
/// faster than its link allows).
const MAX_RATE_HZ: f64 = 200.0;

/// TCP clients one drone serves at once.
pub const MAX_CLIENTS: usize = 16;

/// Seconds PX4 waits before it takes a partner other than its loopback default.
const PX4_PARTNER_WAIT: f64 = 3.0;

/// What one poll reads from one link at most (UDP datagrams, TCP bytes): a sender faster
/// than the loop cannot hold it in a read.
const READ_DATAGRAMS: usize = 64;
const READ_BYTES: usize = 64 * 1024;

/// A command's message-id parameter, when it is one (a whole number within u32).
fn message_id(p: f32) -> Option<u32> {
    (p.is_finite() && p >= 0.0 && p.fract() == 0.0 && p <= u32::MAX as f32).then_some(p as u32)
}

impl Sitl {
    /// Reads everything available on every endpoint and handles it.
    pub(super) fn poll(&mut self, now: f64) {
        let mut datagram = [0u8; 2048];
        for i in 0..self.drones.len() {
            self.accept_clients(i);
            self.read_udp(i, now, &mut datagram);
            self.read_tcp(i, now, &mut datagram);
            self.retire_closed(i);
        }
    }

    /// Drone `i`'s new TCP clients, each a link of its own, up to [`MAX_CLIENTS`]: the
    /// ones past it are closed at once (every link streams telemetry on the one thread).
    fn accept_clients(&mut self, i: usize) {
        let (mut accepted, mut refused) = (Vec::new(), 0);
        let mut open = self.io[i]
            .links
            .iter()
            .filter(|l| matches!(l.io, LinkIo::Tcp(_)))
            .count();
        if let Some(l) = &self.io[i].tcp {
            while let Ok((stream, from)) = l.accept() {
                if open >= MAX_CLIENTS {
                    refused += 1;
                    tracing::warn!(
                        drone = i,
                        "client {from} refused: {MAX_CLIENTS} already connected"
                    );
                    continue;
                }
                let _ = stream.set_nonblocking(true);
                let _ = stream.set_nodelay(true);
                accepted.push(stream);
                open += 1;
            }
        }
        self.io[i].retired.refused_clients += refused;
        for stream in accepted {
            let link = Link::new(
                self.cfg.flavour,
                self.io[i].rx_signing.clone(),
                LinkIo::Tcp(stream),
            );
            self.io[i].links.push(link);
        }
    }

    /// Drone `i`'s UDP datagrams, on its one link: PX4 keeps its first sender as partner;
    /// ArduPilot (`--serial0 udpclient:remote`, a connected socket) reads `remote` alone.
    fn read_udp(&mut self, i: usize, now: f64, datagram: &mut [u8]) {
        let mut datagrams = Vec::new();
        if let Some(sock) = &self.io[i].udp {
            while datagrams.len() < READ_DATAGRAMS {
                match sock.recv_from(datagram) {
                    Ok((len, from)) => datagrams.push((datagram[..len].to_vec(), from)),
                    Err(e) if e.kind() == ErrorKind::WouldBlock => break,
                    // ICMP port-unreachable from an absent client, and the like.
                    Err(e) => {
                        tracing::debug!(drone = i, "udp receive: {e}");
                        break;
                    }
                }
            }
        }
        if self.silenced[i].load(Ordering::Relaxed) {
            datagrams.clear();
        }
        for (bytes, from) in datagrams {
            let read = match self.cfg.flavour {
                Flavour::Px4 => self.px4_partner(i, now, from),
                Flavour::ArduPilot => self.ardupilot_peer(i, from),
            };
            if !read {
                continue;
            }
            self.io[i].links[0].scanner.push_datagram(&bytes);
            self.drain(i, 0, now);
            self.io[i].links[0].scanner.end_datagram();
        }
    }

    /// PX4's partner rule (MavlinkReceiver::run): the first datagram's sender becomes the
    /// partner for good, at once where the default partner is loopback, else only after
    /// the link's first 3 s, and until then datagrams are dropped unread. Whether drone
    /// `i`'s datagram from `from` at `now` is read.
    fn px4_partner(&mut self, i: usize, now: f64, from: SocketAddr) -> bool {
        let LinkIo::Udp { partner, locked } = &mut self.io[i].links[0].io else {
            return true;
        };
        if !*locked {
            if !partner.ip().is_loopback() && now <= PX4_PARTNER_WAIT {
                tracing::debug!(drone = i, %from, "datagram before PX4 takes a partner: dropped");
                return false;
            }
            (*partner, *locked) = (from, true);
            tracing::info!(drone = i, %from, "partner address locked");
        }
        true
    }

    /// ArduPilot's UDP client (AP_HAL_SITL `_udp_start_client`) connects its socket to
    /// `remote`: the kernel drops every other sender's datagrams, so none is ever read or
    /// answered. Whether drone `i`'s datagram from `from` is read.
    fn ardupilot_peer(&self, i: usize, from: SocketAddr) -> bool {
        let LinkIo::Udp { partner, .. } = &self.io[i].links[0].io else {
            return true;
        };
        if *partner != from {
            tracing::debug!(drone = i, %from, "datagram from another address than udpclient's: dropped");
        }
        *partner == from
    }

    /// What drone `i`'s TCP clients sent; a client that hung up or failed is marked closed.
    fn read_tcp(&mut self, i: usize, now: f64, buf: &mut [u8]) {
        for l in 0..self.io[i].links.len() {
            let mut chunks = Vec::new();
            if let LinkIo::Tcp(stream) = &mut self.io[i].links[l].io {
                let mut read = 0;
                while read < READ_BYTES {
                    match stream.read(buf) {
                        Ok(0) => {
                            self.io[i].links[l].closed = true;
                            break;
                        }
                        Ok(len) => {
                            chunks.push(buf[..len].to_vec());
                            read += len;
                        }
                        Err(e) if e.kind() == ErrorKind::WouldBlock => break,
                        Err(_) => {
                            self.io[i].links[l].closed = true;
                            break;
                        }
                    }
                }
            }
            if self.silenced[i].load(Ordering::Relaxed) {
                chunks.clear();
            }
            for c in chunks {
                self.io[i].links[l].scanner.push(&c);
                self.drain(i, l, now);
            }
        }
    }

    /// Drops drone `i`'s closed links, keeping their counters in its retired total.
    fn retire_closed(&mut self, i: usize) {
        let io = &mut self.io[i];
        let retired = &mut io.retired;
        io.links.retain(|l| {
            if l.closed {
                add_stats(retired, &l.scanner.stats);
            }
            !l.closed
        });
    }

    fn drain(&mut self, i: usize, l: usize, now: f64) {
        while let Some(s) = self.io[i].links[l].scanner.next_frame() {
            match s {
                Scanned::Frame(f) => {
                    self.log(&f.bytes);
                    self.dispatch(i, l, f.header, &f.message, now);
                }
                Scanned::UnknownCommand(u) => {
                    if self.drones[i].takes_command(u.command, u.target_system, u.target_component)
                    {
                        let header = self.next_header(i);
                        let mut buf = std::mem::take(&mut self.buf);
                        encode_unknown_ack(&mut buf, header, &u, self.io[i].tx_signing.as_ref());
                        self.write(i, Some(l), &buf);
                        self.buf = buf;
                    }
                }
            }
        }
    }

    /// Link-level commands (stream intervals, message requests) are answered here; the
    /// rest goes to the autopilot.
    // GET_MESSAGE_INTERVAL and REQUEST_AUTOPILOT_CAPABILITIES are superseded but still sent
    // by ground stations and older MAVSDK releases.
    #[allow(deprecated)]
    fn dispatch(&mut self, i: usize, l: usize, from: MavHeader, msg: &MavMessage, now: f64) {
        let mut out = Outbox::default();
        let link_cmd = match msg {
            MavMessage::COMMAND_LONG(c) => Some((
                c.command,
                c.target_system,
                c.target_component,
                c.param1,
                c.param2,
            )),
            MavMessage::COMMAND_INT(c) => Some((
                c.command,
                c.target_system,
                c.target_component,
                c.param1,
                c.param2,
            )),
            _ => None,
        };
        if let Some((command, target_system, target_component, param1, param2)) = link_cmd
            && self.drones[i].takes_command(command as u16, target_system, target_component)
        {
            let handled = match command {
                MavCmd::MAV_CMD_SET_MESSAGE_INTERVAL => {
                    Some(self.set_interval(i, l, param1, param2, now))
                }
                MavCmd::MAV_CMD_GET_MESSAGE_INTERVAL => {
                    let id = message_id(param1).unwrap_or(u32::MAX);
                    let interval = self.io[i].links[l]
                        .streams
                        .iter()
                        .find(|s| s.0 == id)
                        .map_or(0, |s| {
                            if s.1.is_finite() {
                                (s.1 * 1e6) as i32
                            } else {
                                -1
                            }
                        });
                    out.reply
                        .push(MavMessage::MESSAGE_INTERVAL(MESSAGE_INTERVAL_DATA {
                            interval_us: interval,
                            message_id: id as u16,
                        }));
                    Some(MavResult::MAV_RESULT_ACCEPTED)
                }
                // The older requests are what ground stations still send, and both
                // autopilots serve them as REQUEST_MESSAGE of their message.
                #[allow(deprecated)]
                MavCmd::MAV_CMD_REQUEST_MESSAGE
                | MavCmd::MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES
                | MavCmd::MAV_CMD_GET_HOME_POSITION
                | MavCmd::MAV_CMD_REQUEST_PROTOCOL_VERSION => {
                    let id = match command {
                        MavCmd::MAV_CMD_REQUEST_MESSAGE => message_id(param1).unwrap_or(u32::MAX),
                        MavCmd::MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES => msg::AUTOPILOT_VERSION,
                        MavCmd::MAV_CMD_GET_HOME_POSITION => msg::HOME_POSITION,
                        _ => msg::PROTOCOL_VERSION,
                    };
                    match self.drones[i].message(id, now, &self.frame, &self.world, &self.sensor) {
                        Some(m) => {
                            // PX4 answers with the message first, then the ack.
                            out.reply.push(m);
                            Some(MavResult::MAV_RESULT_ACCEPTED)
                        }
                        // A message it does not produce: PX4 DENIED, ArduPilot FAILED.
                        None => Some(match self.cfg.flavour {
                            Flavour::Px4 => MavResult::MAV_RESULT_DENIED,
                            Flavour::ArduPilot => MavResult::MAV_RESULT_FAILED,
                        }),
                    }
                }
                _ => None,
            };
            if let Some(result) = handled {
                out.reply.push(ack(from, command, result));
                self.drones[i].counters.commands += 1;
                self.deliver(i, Some(l), out);
                return;
            }
        }
        self.drones[i].handle(from, msg, now, &self.frame, &mut out);
        self.deliver(i, Some(l), out);
    }

    fn set_interval(&mut self, i: usize, l: usize, id: f32, us: f32, now: f64) -> MavResult {
        // An id it cannot stream: both autopilots' set_message_interval fail (FAILED).
        let Some(id) = message_id(id).filter(|id| PRODUCIBLE.contains(id)) else {
            return MavResult::MAV_RESULT_FAILED;
        };
        // PX4's set_message_interval refuses the heartbeat's, whatever the interval.
        if id == msg::HEARTBEAT && self.cfg.flavour == Flavour::Px4 {
            return MavResult::MAV_RESULT_FAILED;
        }
        if !us.is_finite() {
            return MavResult::MAV_RESULT_DENIED;
        }
        let default = default_streams(self.cfg.flavour)
            .iter()
            .find(|s| s.0 == id)
            .map_or(f64::INFINITY, |s| 1.0 / s.1);
        let interval = if us < 0.0 {
            f64::INFINITY
        } else if us == 0.0 {
            default
        } else {
            // An autopilot may send slower than asked: no stream runs above MAX_RATE_HZ.
            (f64::from(us) / 1e6).max(1.0 / MAX_RATE_HZ)
        };
        let streams = &mut self.io[i].links[l].streams;
        match streams.iter_mut().find(|s| s.0 == id) {
            Some(s) => {
                s.1 = interval;
                s.2 = now;
            }
            None => streams.push((id, interval, now)),
        }
        MavResult::MAV_RESULT_ACCEPTED
    }

    pub(super) fn streams(&mut self, now: f64) {
        for i in 0..self.drones.len() {
            for l in 0..self.io[i].links.len() {
                for k in 0..self.io[i].links[l].streams.len() {
                    let (id, interval, due) = self.io[i].links[l].streams[k];
                    if !interval.is_finite() || due > now {
                        continue;
                    }
                    // Catch up at most one period; never burst.
                    self.io[i].links[l].streams[k].2 = (due + interval).max(now);
                    if let Some(m) =
                        self.drones[i].message(id, now, &self.frame, &self.world, &self.sensor)
                    {
                        self.send(i, Some(l), &m);
                    }
                }
            }
        }
    }

    pub(super) fn deliver(&mut self, i: usize, link: Option<usize>, out: Outbox) {
        for m in &out.reply {
            self.send(i, link, m);
        }
        for m in &out.broadcast {
            self.send(i, None, m);
        }
    }

    fn next_header(&mut self, i: usize) -> MavHeader {
        let io = &mut self.io[i];
        let h = MavHeader {
            system_id: u32::from(self.drones[i].sysid),
            component_id: 1,
            sequence: io.seq,
        };
        io.seq = io.seq.wrapping_add(1);
        h
    }

    fn send(&mut self, i: usize, link: Option<usize>, msg: &MavMessage) {
        let header = self.next_header(i);
        let mut buf = std::mem::take(&mut self.buf);
        encode(&mut buf, header, msg, self.io[i].tx_signing.as_ref());
        self.write(i, link, &buf);
        self.buf = buf;
    }

    fn write(&mut self, i: usize, link: Option<usize>, bytes: &[u8]) {
        if self.silenced[i].load(Ordering::Relaxed) {
            return;
        }
        self.log(bytes);
        let io = &mut self.io[i];
        let range = match link {
            Some(l) => l..l + 1,
            None => 0..io.links.len(),
        };
        for l in range {
            let Some(lk) = io.links.get_mut(l) else {
                continue;
            };
            let ok = match &mut lk.io {
                LinkIo::Udp { partner, .. } => io
                    .udp
                    .as_ref()
                    .is_some_and(|s| s.send_to(bytes, *partner).is_ok()),
                LinkIo::Tcp(stream) => stream.write_all(bytes).is_ok(),
            };
            if ok {
                lk.scanner.stats.sent += 1;
            } else {
                lk.scanner.stats.send_failed += 1;
                // A failed (possibly partial) TCP write leaves a cut frame in the stream:
                // drop the connection rather than feed the client garbage; it reconnects.
                if matches!(lk.io, LinkIo::Tcp(_)) {
                    lk.closed = true;
                }
            }
        }
    }

    fn log(&mut self, bytes: &[u8]) {
        if let Some(t) = &mut self.tlog {
            let _ = wire::tlog_record(t, bytes);
        }
    }
}
