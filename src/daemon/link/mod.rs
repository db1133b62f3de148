//! One MAVLink connection per vehicle endpoint (tokio): frames in, counted when bad or not
//! the vehicle's; messages out with our ids, signed when the vehicle's link has a key; the
//! companion heartbeat, sent only while the daemon is healthy and in charge of the vehicle.
//!
//! A `udpin` link replies to its vehicle's address, learned from the first valid (and, with
//! a key, correctly signed) frame of the vehicle's autopilot (its sysid, component 1) and
//! then kept: a stray datagram, another system's frame or the vehicle's sysid spoken from
//! a second address cannot move where the setpoints go (the swarm quarantines the latter).

use std::io::Write;
use std::net::SocketAddr;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{Arc, Mutex};
use std::time::Duration;

use mavlink::MavHeader;
use mavlink::dialects::common::MavMessage;
use swarmpilot_sitl::autopilot::wire::{LinkStats, Scanner};
use tokio::net::{TcpListener, UdpSocket};
use tokio::sync::{mpsc, watch};
use tokio::time::Instant;

use super::endpoint::Endpoint;
use framing::Io;

mod framing;
mod transport;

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
    /// The device and what reopens it after it drops out.
    Serial(tokio_serial::SerialStream, std::path::PathBuf, u32),
}

/// Opens a serial device at `baud`.
fn open_serial(path: &std::path::Path, baud: u32) -> std::io::Result<tokio_serial::SerialStream> {
    tokio_serial::SerialStream::open(&tokio_serial::new(path.to_string_lossy(), baud))
        .map_err(std::io::Error::other)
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
        Endpoint::Serial { path, baud } => {
            Opened::Serial(open_serial(path, *baud)?, path.clone(), *baud)
        }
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
    in_charge: Arc<AtomicBool>,
    task: tokio::task::JoinHandle<()>,
}

impl LinkHandle {
    /// Says whether the daemon commands the vehicle: its heartbeat stops when not.
    pub fn set_in_charge(&self, yes: bool) {
        self.in_charge.store(yes, Ordering::Relaxed);
    }
}

impl Drop for LinkHandle {
    fn drop(&mut self) {
        self.task.abort();
    }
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
        Opened::TcpOut(_) | Opened::Serial(..) => None,
    };
    let (local_tx, local) = watch::channel(bound);
    let in_charge = Arc::new(AtomicBool::new(true));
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
        in_charge: in_charge.clone(),
        heard: false,
        stats: stats.clone(),
        tlog,
        buf: Vec::with_capacity(300),
    };
    let what = spec.endpoint.to_string();
    let task = tokio::spawn(async move {
        if let Err(e) = transport::run(opened, io, rx, local_tx).await {
            tracing::error!("link {what}: {e}");
        }
    });
    Ok(LinkHandle {
        tx,
        stats,
        local,
        in_charge,
        task,
    })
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
