//! One MAVLink connection per vehicle endpoint (tokio): frames in, counted when bad or not
//! the vehicle's; messages out with our ids, signed when the vehicle's link has a key; the
//! companion heartbeat, sent only while the daemon is healthy.
//!
//! A `udpin` link replies to its vehicle's address, learned only from a valid (and, with a
//! key, correctly signed) frame carrying the vehicle's own sysid: a stray datagram or
//! another system's frame cannot move where the setpoints go.

use std::io::Write;
use std::net::SocketAddr;
use std::sync::{Arc, Mutex};
use std::time::Duration;

use mavlink::MavHeader;
use mavlink::dialects::common::{
    HEARTBEAT_DATA, MavAutopilot, MavMessage, MavModeFlag, MavState, MavType,
};
use swarmpilot_sitl::autopilot::wire::{self, LinkStats, Scanned, Scanner};
use tokio::io::{AsyncRead, AsyncReadExt, AsyncWrite, AsyncWriteExt};
use tokio::net::{TcpListener, TcpStream, UdpSocket};
use tokio::sync::{mpsc, watch};
use tokio::time::Instant;

use super::endpoint::Endpoint;

/// Our component id: MAV_COMP_ID_ONBOARD_COMPUTER.
pub const COMPID: u8 = 191;
/// Heartbeats stop when the control loop has not ticked for this long.
pub const HEALTH_TIMEOUT: Duration = Duration::from_millis(1000);

/// A frame from a vehicle's link.
#[derive(Clone, Debug)]
pub struct Inbound {
    /// Index of the vehicle whose link it came on.
    pub vehicle: usize,
    /// Sender's header.
    pub header: MavHeader,
    /// The message.
    pub msg: MavMessage,
    /// UDP: the datagram's source (impostors show up as a second source).
    pub peer: Option<SocketAddr>,
    /// Arrival time.
    pub at: Instant,
}

/// A shared tlog writer: every frame in and out of every link.
pub type Tlog = Arc<Mutex<std::io::BufWriter<std::fs::File>>>;

/// What a link needs to know of its vehicle and of us.
#[derive(Clone, Debug)]
pub struct LinkSpec {
    /// Where the vehicle is reached.
    pub endpoint: Endpoint,
    /// The vehicle's sysid: only its frames are passed on, or may set a `udpin` peer.
    pub vehicle_sysid: u8,
    /// Our sysid.
    pub sysid: u8,
    /// MAVLink 2 signing key: every frame sent is signed, and only correctly signed,
    /// fresh frames are accepted.
    pub key: Option<[u8; 32]>,
}

/// An endpoint that could not be opened.
#[derive(Debug, thiserror::Error)]
#[error("{endpoint}: {source}")]
pub struct OpenError {
    /// The endpoint as configured.
    pub endpoint: Endpoint,
    /// The cause.
    pub source: std::io::Error,
}

/// A bound socket or open device, before its task runs.
enum Opened {
    Udp(UdpSocket, Option<SocketAddr>),
    TcpOut(SocketAddr),
    TcpIn(TcpListener),
    Serial(tokio_serial::SerialStream),
}

/// Binds the endpoint's socket or opens its device, so that a port in use or a missing
/// device fails the start, naming the endpoint, instead of a vehicle that never connects.
async fn open(endpoint: &Endpoint) -> std::io::Result<Opened> {
    Ok(match endpoint {
        Endpoint::UdpIn(addr) => Opened::Udp(UdpSocket::bind(addr).await?, None),
        Endpoint::UdpOut(addr) => {
            let any: SocketAddr = if addr.is_ipv4() {
                (std::net::Ipv4Addr::UNSPECIFIED, 0).into()
            } else {
                (std::net::Ipv6Addr::UNSPECIFIED, 0).into()
            };
            Opened::Udp(UdpSocket::bind(any).await?, Some(*addr))
        }
        Endpoint::TcpOut(addr) => Opened::TcpOut(*addr),
        Endpoint::TcpIn(addr) => Opened::TcpIn(TcpListener::bind(addr).await?),
        Endpoint::Serial { path, baud } => Opened::Serial(
            tokio_serial::SerialStream::open(&tokio_serial::new(path.to_string_lossy(), *baud))
                .map_err(std::io::Error::other)?,
        ),
    })
}

/// The controller's side of a link.
#[derive(Debug)]
pub struct LinkHandle {
    /// Messages to send to the vehicle.
    pub tx: mpsc::Sender<MavMessage>,
    /// What arrived, good and bad.
    pub stats: Arc<Mutex<LinkStats>>,
    /// The local address once bound (UDP and TCP listeners).
    pub local: watch::Receiver<Option<SocketAddr>>,
    task: tokio::task::JoinHandle<()>,
}

impl Drop for LinkHandle {
    fn drop(&mut self) {
        self.task.abort();
    }
}

struct Io {
    vehicle: usize,
    vehicle_sysid: u8,
    sysid: u8,
    /// Sysids heard on this link that are not its vehicle's (warned once each).
    foreign: Vec<u8>,
    foreign_frames: u64,
    seq: u8,
    scanner: Scanner,
    inbound: mpsc::Sender<Inbound>,
    health: watch::Receiver<Instant>,
    stats: Arc<Mutex<LinkStats>>,
    tlog: Option<Tlog>,
    buf: Vec<u8>,
}

impl Io {
    fn encode(&mut self, msg: &MavMessage) -> &[u8] {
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
    /// frames was among them, `None` when the daemon is gone.
    async fn take(
        &mut self,
        bytes: &[u8],
        datagram: bool,
        peer: Option<SocketAddr>,
    ) -> Option<bool> {
        self.scanner.push(bytes);
        let at = Instant::now();
        let mut own = false;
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
            own = true;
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
        Some(own)
    }

    /// A valid frame from another system: that link's problem, never another vehicle's.
    fn on_foreign(&mut self, sysid: u8, peer: Option<SocketAddr>) {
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

    fn publish(&self) {
        if let Ok(mut s) = self.stats.lock() {
            let sent = s.sent;
            let failed = s.send_failed;
            *s = self.scanner.stats;
            s.sent = sent;
            s.send_failed = failed;
            s.foreign = self.foreign_frames;
        }
    }

    fn sent(&self, ok: bool) {
        if let Ok(mut s) = self.stats.lock() {
            if ok {
                s.sent += 1;
            } else {
                s.send_failed += 1;
            }
        }
    }

    fn healthy(&self) -> bool {
        self.health.borrow().elapsed() < HEALTH_TIMEOUT
    }
}

fn heartbeat() -> MavMessage {
    MavMessage::HEARTBEAT(HEARTBEAT_DATA {
        custom_mode: 0,
        mavtype: MavType::MAV_TYPE_ONBOARD_CONTROLLER,
        autopilot: MavAutopilot::MAV_AUTOPILOT_INVALID,
        base_mode: MavModeFlag::empty(),
        system_status: MavState::MAV_STATE_ACTIVE,
        mavlink_version: 3,
    })
}

/// Opens the link for vehicle `vehicle` (binding its socket or device now) and runs it in
/// the background.
pub async fn spawn(
    vehicle: usize,
    spec: LinkSpec,
    inbound: mpsc::Sender<Inbound>,
    health: watch::Receiver<Instant>,
    tlog: Option<Tlog>,
) -> Result<LinkHandle, OpenError> {
    let opened = open(&spec.endpoint).await.map_err(|source| OpenError {
        endpoint: spec.endpoint.clone(),
        source,
    })?;
    let (tx, rx) = mpsc::channel(256);
    let stats = Arc::new(Mutex::new(LinkStats::default()));
    let bound = match &opened {
        Opened::Udp(sock, _) => sock.local_addr().ok(),
        Opened::TcpIn(l) => l.local_addr().ok(),
        Opened::TcpOut(_) | Opened::Serial(_) => None,
    };
    let (local_tx, local) = watch::channel(bound);
    let io = Io {
        vehicle,
        vehicle_sysid: spec.vehicle_sysid,
        sysid: spec.sysid,
        foreign: Vec::new(),
        foreign_frames: 0,
        seq: 0,
        scanner: Scanner::new(spec.key),
        inbound,
        health,
        stats: stats.clone(),
        tlog,
        buf: Vec::with_capacity(300),
    };
    let what = spec.endpoint.to_string();
    let task = tokio::spawn(async move {
        if let Err(e) = run(opened, io, rx, local_tx).await {
            tracing::error!("link {what}: {e}");
        }
    });
    Ok(LinkHandle {
        tx,
        stats,
        local,
        task,
    })
}

async fn run(
    opened: Opened,
    mut io: Io,
    mut rx: mpsc::Receiver<MavMessage>,
    local: watch::Sender<Option<SocketAddr>>,
) -> std::io::Result<()> {
    match opened {
        Opened::Udp(sock, fixed) => udp(sock, fixed, io, rx).await,
        Opened::TcpOut(addr) => {
            let mut refusals = 0u32;
            loop {
                match TcpStream::connect(addr).await {
                    Ok(s) => {
                        refusals = 0;
                        let _ = s.set_nodelay(true);
                        local.send_replace(s.local_addr().ok());
                        tracing::info!("link tcpout:{addr}: connected");
                        if !stream(s, &mut io, &mut rx).await {
                            return Ok(());
                        }
                        tracing::warn!("link tcpout:{addr}: connection closed; reconnecting");
                    }
                    // The first refusal, then one every RETRY_WARN_EVERY tries, at warn: a
                    // dead endpoint shows at once, without a line a second.
                    Err(e) => {
                        if refusals.is_multiple_of(RETRY_WARN_EVERY) {
                            tracing::warn!(
                                "link tcpout:{addr}: {e}; retrying every second ({refusals} so far)"
                            );
                        }
                        refusals += 1;
                    }
                }
                if !idle(Duration::from_secs(1), &mut io, &mut rx).await {
                    return Ok(());
                }
            }
        }
        Opened::TcpIn(l) => loop {
            let (s, peer) = l.accept().await?;
            let _ = s.set_nodelay(true);
            tracing::info!("link tcpin: client {peer}");
            if !stream(s, &mut io, &mut rx).await {
                return Ok(());
            }
        },
        Opened::Serial(port) => {
            stream(port, &mut io, &mut rx).await;
            Ok(())
        }
    }
}

/// A refused `tcpout` connection is logged at warn on the first try and every this many.
const RETRY_WARN_EVERY: u32 = 10;

/// Waits `d`, draining (and dropping) outgoing messages; false when the daemon is gone.
async fn idle(d: Duration, io: &mut Io, rx: &mut mpsc::Receiver<MavMessage>) -> bool {
    let end = tokio::time::sleep(d);
    tokio::pin!(end);
    loop {
        tokio::select! {
            _ = &mut end => return true,
            m = rx.recv() => match m {
                Some(_) => io.sent(false),
                None => return false,
            },
        }
    }
}

async fn udp(
    sock: UdpSocket,
    fixed: Option<SocketAddr>,
    mut io: Io,
    mut rx: mpsc::Receiver<MavMessage>,
) -> std::io::Result<()> {
    let mut peer = fixed;
    let mut buf = vec![0u8; 65536];
    let mut beat = tokio::time::interval(Duration::from_secs(1));
    loop {
        tokio::select! {
            r = sock.recv_from(&mut buf) => match r {
                Ok((n, from)) => {
                    let Some(own) = io.take(&buf[..n], true, Some(from)).await else {
                        return Ok(());
                    };
                    // udpin: reply to where the vehicle itself last spoke from.
                    if fixed.is_none() && own && peer != Some(from) {
                        match peer {
                            None => tracing::info!("link of sysid {}: vehicle at {from}", io.vehicle_sysid),
                            Some(p) => tracing::warn!("link of sysid {}: vehicle moved from {p} to {from}", io.vehicle_sysid),
                        }
                        peer = Some(from);
                    }
                }
                // ICMP port-unreachable after a send surfaces here on some systems.
                Err(e) => tracing::debug!("udp recv: {e}"),
            },
            m = rx.recv() => {
                let Some(m) = m else { return Ok(()) };
                let ok = match peer {
                    Some(p) => {
                        let bytes = io.encode(&m).to_vec();
                        sock.send_to(&bytes, p).await.is_ok()
                    }
                    // Nobody to send to yet: a udpin link waits for the vehicle to speak.
                    None => false,
                };
                io.sent(ok);
            }
            _ = beat.tick() => {
                if io.healthy() && let Some(p) = peer {
                    let bytes = io.encode(&heartbeat()).to_vec();
                    let ok = sock.send_to(&bytes, p).await.is_ok();
                    io.sent(ok);
                }
            }
        }
    }
}

/// Runs a byte stream (TCP, serial) until it closes; false when the daemon is gone.
async fn stream<S: AsyncRead + AsyncWrite + Unpin>(
    s: S,
    io: &mut Io,
    rx: &mut mpsc::Receiver<MavMessage>,
) -> bool {
    let (mut r, mut w) = tokio::io::split(s);
    let mut buf = vec![0u8; 8192];
    let mut beat = tokio::time::interval(Duration::from_secs(1));
    loop {
        tokio::select! {
            n = r.read(&mut buf) => match n {
                Ok(0) | Err(_) => return true,
                Ok(n) => {
                    if io.take(&buf[..n], false, None).await.is_none() {
                        return false;
                    }
                }
            },
            m = rx.recv() => {
                let Some(m) = m else { return false };
                let bytes = io.encode(&m).to_vec();
                let ok = w.write_all(&bytes).await.is_ok();
                io.sent(ok);
                if !ok {
                    return true;
                }
            }
            _ = beat.tick() => {
                if io.healthy() {
                    let bytes = io.encode(&heartbeat()).to_vec();
                    let ok = w.write_all(&bytes).await.is_ok();
                    io.sent(ok);
                }
            }
        }
    }
}

/// Opens the tlog file.
pub fn open_tlog(path: &std::path::Path) -> std::io::Result<Tlog> {
    if let Some(dir) = path.parent()
        && !dir.as_os_str().is_empty()
    {
        std::fs::create_dir_all(dir)?;
    }
    Ok(Arc::new(Mutex::new(std::io::BufWriter::new(
        std::fs::File::create(path)?,
    ))))
}

/// Flushes the tlog.
pub fn flush_tlog(t: &Tlog) {
    if let Ok(mut w) = t.lock() {
        let _ = w.flush();
    }
}

#[cfg(test)]
mod tests;
