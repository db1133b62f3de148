//! What a SITL run is given: how each drone is reached, the run's configuration, and why
//! it could not start.

use std::net::SocketAddr;
use std::path::PathBuf;

use serde::Serialize;

use super::super::drone::AutopilotConfig;
use super::super::flavour::Flavour;
use crate::dynamics::ParamRanges;
use crate::scene::Scene;

/// How a drone is reached.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize)]
pub enum Endpoint {
    /// Listen on `bind` and send to `remote`. PX4 (udpout's peer): to `remote` until a peer
    /// speaks, then to the first for good. ArduPilot (`udpclient:remote`): to `remote`
    /// only, reading nobody else.
    Udp {
        /// Local address.
        bind: SocketAddr,
        /// Where telemetry goes before anyone has spoken.
        remote: SocketAddr,
    },
    /// ArduPilot style (SITL's `tcp:5760`): a TCP server; every client is a link of its
    /// own. ArduPilot serves one client at a time; serving several at once is ours.
    TcpServer {
        /// Local address.
        bind: SocketAddr,
    },
}

impl std::fmt::Display for Endpoint {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            Endpoint::Udp { bind, remote } => write!(f, "udp {bind} -> {remote}"),
            Endpoint::TcpServer { bind } => write!(f, "tcp server {bind}"),
        }
    }
}

/// Everything a SITL run needs.
#[derive(Clone, Debug)]
pub struct SitlConfig {
    /// Autopilot flavour of every drone.
    pub flavour: Flavour,
    /// The scene: obstacles, and drone `i` starts on the ground below `starts[i]`.
    pub scene: Scene,
    /// One endpoint per drone (their count is the number of drones).
    pub endpoints: Vec<Endpoint>,
    /// Simulation seconds per wall-clock second.
    pub speed: f64,
    /// MAV_SYS_ID of drone 0 (drone i gets `sysid_base + i`).
    pub sysid_base: u8,
    /// With a key, every link requires and sends MAVLink 2 signed frames.
    pub signing_key: Option<[u8; 32]>,
    /// Record all traffic here in the tlog format.
    pub tlog: Option<PathBuf>,
    /// Autopilot parameters.
    pub autopilot: AutopilotConfig,
    /// Airframe randomisation.
    pub dynamics: ParamRanges,
    /// Seed for the airframes and gusts.
    pub seed: u64,
}

impl SitlConfig {
    /// The conventional endpoints for `n` drones of `flavour` on `host`: PX4 instance i
    /// listens on `listen_base + i` and sends to `remote_base + i`
    /// (14580 + i and 14540 + i by default); ArduPilot instance i serves TCP on
    /// `remote_base + 10 i` (5760 + 10 i). A base of 0 leaves each of those ports to the OS.
    pub fn conventional_endpoints(
        flavour: Flavour,
        n: usize,
        host: std::net::IpAddr,
        remote_base: u16,
        listen_base: u16,
    ) -> Vec<Endpoint> {
        // A base of 0 lets the OS pick every drone's port, not ports 0, 1, 2...
        let port = |base: u16, offset: u16| if base == 0 { 0 } else { base + offset };
        (0..n as u16)
            .map(|i| match flavour {
                Flavour::Px4 => Endpoint::Udp {
                    bind: SocketAddr::new(host, port(listen_base, i)),
                    remote: SocketAddr::new(host, remote_base + i),
                },
                Flavour::ArduPilot => Endpoint::TcpServer {
                    bind: SocketAddr::new(host, port(remote_base, 10 * i)),
                },
            })
            .collect()
    }
}

/// The SITL could not start.
#[derive(Debug, thiserror::Error)]
// Each variant's #[error] message says what its fields are.
#[allow(missing_docs)]
pub enum SitlError {
    /// An endpoint could not be bound.
    #[error("drone {drone} (sysid {sysid}): cannot bind {addr}: {source}")]
    Bind {
        /// Drone index.
        drone: usize,
        /// The MAV_SYS_ID it would have had.
        sysid: u8,
        /// Address.
        addr: SocketAddr,
        /// Cause (e.g. address in use).
        source: std::io::Error,
    },
    /// More drones than the scene places.
    #[error("the scene `{scene}` places {placed} drones, {asked} endpoints were given")]
    TooManyDrones {
        /// Scene name.
        scene: String,
        /// Starts in the scene.
        placed: usize,
        /// Endpoints given.
        asked: usize,
    },
    /// The tlog could not be created.
    #[error("cannot create tlog {path}: {source}")]
    Tlog {
        path: PathBuf,
        source: std::io::Error,
    },
    /// A sysid would exceed 255.
    #[error("sysid base {base} with {n} drones exceeds 255")]
    Sysid { base: u8, n: usize },
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_base_port_of_0_lets_the_os_pick_every_drones_port() {
        let host = "127.0.0.1".parse().unwrap();
        for flavour in [Flavour::Px4, Flavour::ArduPilot] {
            let base = if flavour == Flavour::Px4 { 14540 } else { 0 };
            for e in SitlConfig::conventional_endpoints(flavour, 3, host, base, 0) {
                let (Endpoint::Udp { bind, .. } | Endpoint::TcpServer { bind }) = e;
                assert_eq!(bind.port(), 0, "{flavour:?}");
            }
        }
    }
}
