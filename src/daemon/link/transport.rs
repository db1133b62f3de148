//! Each kind of endpoint's loop: UDP (a `udpin` peer learned from the vehicle's own
//! frames), a TCP stream (`tcpout` reconnecting, `tcpin` accepting), a serial device
//! (reopened when it drops out); all send the heartbeat while the daemon is healthy and in
//! charge of the vehicle.

use std::net::SocketAddr;
use std::time::Duration;

use mavlink::dialects::common::MavMessage;
use tokio::io::{AsyncRead, AsyncReadExt, AsyncWrite, AsyncWriteExt};
use tokio::net::{TcpStream, UdpSocket};
use tokio::sync::{mpsc, watch};

use super::Opened;
use super::framing::{Io, heartbeat};

/// A `tcpin` client is closed once the vehicle's autopilot has sent nothing on it this
/// long (from the start): one that never speaks, or a connection gone half-open, would
/// otherwise keep the vehicle's own (re)connection waiting in the backlog for good.
pub(super) const TCPIN_SILENCE: Duration = Duration::from_secs(5);

pub(super) async fn run(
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
                let Some(connected) = drained(TcpStream::connect(addr), &mut io, &mut rx).await
                else {
                    return Ok(());
                };
                match connected {
                    Ok(s) => {
                        refusals = 0;
                        let _ = s.set_nodelay(true);
                        local.send_replace(s.local_addr().ok());
                        tracing::info!("link tcpout:{addr}: connected");
                        if !stream(s, &mut io, &mut rx, None).await.0 {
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
        Opened::TcpIn(l) => {
            // The host the vehicle's autopilot first spoke from is the vehicle's: a client
            // from another host is closed unheard (as a udpin link never answers a second
            // address), so one waiting in the backlog cannot take over when the vehicle's
            // connection drops. It reconnects from a new port of the same host.
            let mut host = None;
            loop {
                let Some(accepted) = drained(l.accept(), &mut io, &mut rx).await else {
                    return Ok(());
                };
                let (s, peer) = match accepted {
                    Ok(c) => c,
                    // Out of descriptors, and the like: try again, not give the link up.
                    Err(e) => {
                        tracing::warn!("link tcpin: accept: {e}");
                        if !idle(Duration::from_secs(1), &mut io, &mut rx).await {
                            return Ok(());
                        }
                        continue;
                    }
                };
                if let Some(h) = host.filter(|&h| h != peer.ip()) {
                    io.refused_client();
                    tracing::warn!(
                        "link tcpin: client {peer} refused: sysid {}'s autopilot spoke from {h}",
                        io.vehicle_sysid
                    );
                    continue;
                }
                let _ = s.set_nodelay(true);
                tracing::info!("link tcpin: client {peer}");
                let (alive, spoke) = stream(s, &mut io, &mut rx, Some(TCPIN_SILENCE)).await;
                if spoke {
                    host.get_or_insert(peer.ip());
                }
                if !alive {
                    return Ok(());
                }
            }
        }
        Opened::Serial(port, path, baud) => {
            let mut port = Some(port);
            let mut failures = 0u32;
            loop {
                if let Some(p) = port.take() {
                    failures = 0;
                    if !stream(p, &mut io, &mut rx, None).await.0 {
                        return Ok(());
                    }
                    tracing::warn!("link serial:{}: device closed; reopening", path.display());
                }
                // A USB adapter that drops out, an autopilot that reboots and enumerates
                // again: the device comes back under its path, and the link with it.
                if !idle(Duration::from_secs(1), &mut io, &mut rx).await {
                    return Ok(());
                }
                match super::open_serial(&path, baud) {
                    Ok(p) => {
                        tracing::info!("link serial:{}: reopened", path.display());
                        port = Some(p);
                    }
                    Err(e) => {
                        if failures.is_multiple_of(RETRY_WARN_EVERY) {
                            tracing::warn!(
                                "link serial:{}: {e}; retrying every second ({failures} so far)",
                                path.display()
                            );
                        }
                        failures += 1;
                    }
                }
            }
        }
    }
}

/// A refused `tcpout` connection is logged at warn on the first try and every this many.
const RETRY_WARN_EVERY: u32 = 10;

/// Waits `d`, draining (and dropping) outgoing messages; false when the daemon is gone.
async fn idle(d: Duration, io: &mut Io, rx: &mut mpsc::Receiver<MavMessage>) -> bool {
    drained(tokio::time::sleep(d), io, rx).await.is_some()
}

/// `f`'s output, outgoing messages dropped (counted as failed sends) while it runs; none
/// when the daemon is gone. Without a connection nothing can be sent, and what queued
/// while waiting for one would reach the vehicle stale when it came: the setpoints of
/// seconds ago, and commands the swarm has since given up on.
async fn drained<F: std::future::Future>(
    f: F,
    io: &mut Io,
    rx: &mut mpsc::Receiver<MavMessage>,
) -> Option<F::Output> {
    tokio::pin!(f);
    loop {
        tokio::select! {
            r = &mut f => return Some(r),
            m = rx.recv() => match m {
                Some(_) => io.sent(false),
                None => return None,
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
    // The last other address the vehicle's sysid was heard from (warned once in a row).
    let mut other = None;
    let mut buf = vec![0u8; 65536];
    let mut beat = tokio::time::interval(Duration::from_secs(1));
    loop {
        tokio::select! {
            r = sock.recv_from(&mut buf) => match r {
                Ok((n, from)) => {
                    let Some(autopilot) = io.take(&buf[..n], true, Some(from)).await else {
                        return Ok(());
                    };
                    // udpin: reply to where the vehicle's autopilot first spoke from. Its
                    // sysid heard from elsewhere never moves that: the swarm quarantines
                    // the vehicle instead, so nothing is ever sent to a second source.
                    if fixed.is_none() && autopilot {
                        match peer {
                            None => {
                                tracing::info!("link of sysid {}: vehicle at {from}", io.vehicle_sysid);
                                peer = Some(from);
                            }
                            Some(p) if p != from && other != Some(from) => {
                                tracing::warn!(
                                    "link of sysid {}: its sysid also heard from {from}; replies stay with {p}",
                                    io.vehicle_sysid
                                );
                                other = Some(from);
                            }
                            Some(_) => {}
                        }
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
                if io.beats() && let Some(p) = peer {
                    let bytes = io.encode(&heartbeat()).to_vec();
                    let ok = sock.send_to(&bytes, p).await.is_ok();
                    io.sent(ok);
                }
            }
        }
    }
}

/// Runs a byte stream (TCP, serial) until it closes, or with `silence` until the vehicle's
/// autopilot has sent nothing for that long -> (false when the daemon is gone, whether the
/// vehicle's autopilot spoke on it).
async fn stream<S: AsyncRead + AsyncWrite + Unpin>(
    s: S,
    io: &mut Io,
    rx: &mut mpsc::Receiver<MavMessage>,
    silence: Option<Duration>,
) -> (bool, bool) {
    let (mut r, mut w) = tokio::io::split(s);
    let mut buf = vec![0u8; 8192];
    let mut beat = tokio::time::interval(Duration::from_secs(1));
    let mut spoke = false;
    let mut heard = tokio::time::Instant::now();
    loop {
        let quiet = async {
            match silence {
                Some(d) => tokio::time::sleep_until(heard + d).await,
                None => std::future::pending().await,
            }
        };
        tokio::select! {
            n = r.read(&mut buf) => match n {
                Ok(0) | Err(_) => return (true, spoke),
                Ok(n) => match io.take(&buf[..n], false, None).await {
                    Some(autopilot) => {
                        spoke |= autopilot;
                        if autopilot {
                            heard = tokio::time::Instant::now();
                        }
                    }
                    None => return (false, spoke),
                },
            },
            () = quiet => {
                tracing::warn!(
                    "link tcpin: no frame of sysid {}'s autopilot for {} s: client closed",
                    io.vehicle_sysid,
                    silence.unwrap_or_default().as_secs()
                );
                if !spoke {
                    io.refused_client();
                }
                return (true, spoke);
            }
            m = rx.recv() => {
                let Some(m) = m else { return (false, spoke) };
                let bytes = io.encode(&m).to_vec();
                let ok = w.write_all(&bytes).await.is_ok();
                io.sent(ok);
                if !ok {
                    return (true, spoke);
                }
            }
            _ = beat.tick() => {
                if io.beats() {
                    let bytes = io.encode(&heartbeat()).to_vec();
                    let ok = w.write_all(&bytes).await.is_ok();
                    io.sent(ok);
                }
            }
        }
    }
}
