//! One MAVLink connection per vehicle endpoint (tokio): frames in, counted when bad;
//! messages out with our ids; the companion heartbeat, sent only while the daemon is healthy.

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
    sysid: u8,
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
        wire::encode(&mut self.buf, header, msg, None);
        if let Some(t) = &self.tlog
            && let Ok(mut w) = t.lock()
        {
            let _ = wire::tlog_record(&mut *w, &self.buf);
        }
        &self.buf
    }

    /// Takes received bytes; forwards every good frame.
    async fn take(&mut self, bytes: &[u8], datagram: bool, peer: Option<SocketAddr>) -> bool {
        self.scanner.push(bytes);
        if datagram {
            // The scanner counts a datagram's leftovers once it sees the end.
        }
        let at = Instant::now();
        while let Some(s) = self.scanner.next_frame() {
            if let Scanned::Frame(f) = s {
                if let Some(t) = &self.tlog
                    && let Ok(mut w) = t.lock()
                {
                    let _ = wire::tlog_record(&mut *w, &f.bytes);
                }
                let msg = Inbound {
                    vehicle: self.vehicle,
                    header: f.header,
                    msg: f.message,
                    peer,
                    at,
                };
                if self.inbound.send(msg).await.is_err() {
                    return false;
                }
            }
        }
        if datagram {
            self.scanner.end_datagram();
        }
        self.publish();
        true
    }

    fn publish(&self) {
        if let Ok(mut s) = self.stats.lock() {
            let sent = s.sent;
            let failed = s.send_failed;
            *s = self.scanner.stats;
            s.sent = sent;
            s.send_failed = failed;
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

/// Opens the link for vehicle `vehicle` in the background.
pub fn spawn(
    vehicle: usize,
    endpoint: Endpoint,
    sysid: u8,
    inbound: mpsc::Sender<Inbound>,
    health: watch::Receiver<Instant>,
    tlog: Option<Tlog>,
) -> LinkHandle {
    let (tx, rx) = mpsc::channel(256);
    let stats = Arc::new(Mutex::new(LinkStats::default()));
    let (local_tx, local) = watch::channel(None);
    let io = Io {
        vehicle,
        sysid,
        seq: 0,
        scanner: Scanner::new(None),
        inbound,
        health,
        stats: stats.clone(),
        tlog,
        buf: Vec::with_capacity(300),
    };
    let task = tokio::spawn(async move {
        let what = endpoint.to_string();
        if let Err(e) = run(endpoint, io, rx, local_tx).await {
            tracing::error!("link {what}: {e}");
        }
    });
    LinkHandle {
        tx,
        stats,
        local,
        task,
    }
}

async fn run(
    endpoint: Endpoint,
    mut io: Io,
    mut rx: mpsc::Receiver<MavMessage>,
    local: watch::Sender<Option<SocketAddr>>,
) -> std::io::Result<()> {
    match endpoint {
        Endpoint::UdpIn(addr) => {
            let sock = UdpSocket::bind(addr).await?;
            local.send_replace(sock.local_addr().ok());
            udp(sock, None, io, rx).await
        }
        Endpoint::UdpOut(addr) => {
            let any: SocketAddr = if addr.is_ipv4() {
                "0.0.0.0:0".parse().map_err(std::io::Error::other)?
            } else {
                "[::]:0".parse().map_err(std::io::Error::other)?
            };
            let sock = UdpSocket::bind(any).await?;
            local.send_replace(sock.local_addr().ok());
            udp(sock, Some(addr), io, rx).await
        }
        Endpoint::TcpOut(addr) => loop {
            match TcpStream::connect(addr).await {
                Ok(s) => {
                    let _ = s.set_nodelay(true);
                    local.send_replace(s.local_addr().ok());
                    tracing::info!("link tcpout:{addr}: connected");
                    if !stream(s, &mut io, &mut rx).await {
                        return Ok(());
                    }
                    tracing::warn!("link tcpout:{addr}: connection closed; reconnecting");
                }
                Err(e) => tracing::debug!("link tcpout:{addr}: {e}; retrying"),
            }
            if !idle(Duration::from_secs(1), &mut io, &mut rx).await {
                return Ok(());
            }
        },
        Endpoint::TcpIn(addr) => {
            let l = TcpListener::bind(addr).await?;
            local.send_replace(l.local_addr().ok());
            loop {
                let (s, peer) = l.accept().await?;
                let _ = s.set_nodelay(true);
                tracing::info!("link tcpin:{addr}: client {peer}");
                if !stream(s, &mut io, &mut rx).await {
                    return Ok(());
                }
            }
        }
        Endpoint::Serial { path, baud } => {
            let port =
                tokio_serial::SerialStream::open(&tokio_serial::new(path.to_string_lossy(), baud))
                    .map_err(std::io::Error::other)?;
            stream(port, &mut io, &mut rx).await;
            Ok(())
        }
    }
}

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
                    if fixed.is_none() {
                        // udpin: reply to whoever spoke last (PX4 and mavlink's own rule).
                        peer = Some(from);
                    }
                    if !io.take(&buf[..n], true, Some(from)).await {
                        return Ok(());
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
                    if !io.take(&buf[..n], false, None).await {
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
mod tests {
    use super::*;
    use swarmpilot_sitl::autopilot::wire::Scanned;

    /// Heartbeats (type 18, compid 191) counted on a real UDP socket for `dur`, while the
    /// control loop's health stamp is refreshed every 100 ms or not at all.
    async fn heartbeats(
        sock: &UdpSocket,
        health: &watch::Sender<Instant>,
        ticking: bool,
        dur: Duration,
    ) -> usize {
        let mut scanner = Scanner::new(None);
        let mut buf = vec![0u8; 2048];
        let (mut n, end) = (0, Instant::now() + dur);
        let mut tick = tokio::time::interval(Duration::from_millis(100));
        loop {
            tokio::select! {
                _ = tokio::time::sleep_until(end) => return n,
                _ = tick.tick() => if ticking {
                    health.send_replace(Instant::now());
                },
                r = sock.recv_from(&mut buf) => {
                    let (len, _) = r.unwrap();
                    scanner.push(&buf[..len]);
                    while let Some(s) = scanner.next_frame() {
                        if let Scanned::Frame(f) = s
                            && let MavMessage::HEARTBEAT(h) = &f.message
                        {
                            assert_eq!(h.mavtype, MavType::MAV_TYPE_ONBOARD_CONTROLLER);
                            assert_eq!((f.header.system_id, f.header.component_id), (245, COMPID));
                            n += 1;
                        }
                    }
                    scanner.end_datagram();
                }
            }
        }
    }

    #[tokio::test]
    async fn heartbeat_stops_while_the_loop_hangs_and_resumes_after() {
        let sock = UdpSocket::bind("127.0.0.1:0").await.unwrap();
        let (in_tx, _in_rx) = mpsc::channel(16);
        let (health, health_rx) = watch::channel(Instant::now());
        let link = spawn(
            0,
            Endpoint::UdpOut(sock.local_addr().unwrap()),
            245,
            in_tx,
            health_rx,
            None,
        );
        let s = Duration::from_secs;
        let alive = heartbeats(&sock, &health, true, s(3)).await;
        assert!(
            (2..=4).contains(&alive),
            "{alive} heartbeats in 3 s of ticking"
        );
        // The loop hangs: the beats already due inside HEALTH_TIMEOUT (on a loaded machine
        // one more, received late or fired late by the 1 s interval), then silence.
        let hung = heartbeats(&sock, &health, false, s(3)).await;
        assert!(hung <= 2, "{hung} heartbeats while the loop hung");
        let silent = heartbeats(&sock, &health, false, s(2)).await;
        assert_eq!(silent, 0, "heartbeats while the loop stayed hung");
        let back = heartbeats(&sock, &health, true, s(3)).await;
        assert!(back >= 2, "{back} heartbeats after the loop came back");
        link.task.abort();
    }
}
