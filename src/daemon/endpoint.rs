//! Vehicle endpoint strings (`udpin:0.0.0.0:14540`, `tcpout:127.0.0.1:5760`, `serial:/dev/ttyUSB0:921600`).

use std::net::SocketAddr;
use std::path::PathBuf;

/// Where a vehicle's autopilot is reached.
#[derive(Clone, Debug, PartialEq, Eq)]
pub enum Endpoint {
    /// Listen on a UDP address; reply to whoever last sent a datagram (PX4's offboard link).
    UdpIn(SocketAddr),
    /// Send UDP to a fixed address from an OS-chosen port.
    UdpOut(SocketAddr),
    /// Connect to a TCP server (ArduPilot SITL); reconnect when it drops.
    TcpOut(SocketAddr),
    /// Accept one TCP client at a time on this address.
    TcpIn(SocketAddr),
    /// A serial device at a baud rate.
    Serial {
        /// Device path.
        path: PathBuf,
        /// Baud rate.
        baud: u32,
    },
}

impl std::str::FromStr for Endpoint {
    type Err = String;

    fn from_str(s: &str) -> Result<Self, String> {
        let (scheme, rest) = s.split_once(':').ok_or_else(|| {
            format!("`{s}`: expected SCHEME:ADDRESS (udpin, udpout, tcpout, tcpin, serial)")
        })?;
        let addr = |rest: &str| -> Result<SocketAddr, String> {
            rest.parse::<SocketAddr>().map_err(|_| {
                match rest.rsplit_once(':').map(|(_, port)| port.parse::<u64>()) {
                    Some(Ok(port)) if port > 65535 => {
                        format!("`{s}`: port {port} is not 0-65535")
                    }
                    _ => format!(
                        "`{s}`: `{rest}` is not HOST:PORT with a numeric IP (use [::1]:PORT for IPv6)"
                    ),
                }
            })
        };
        match scheme {
            "udpin" | "udp" => Ok(Self::UdpIn(addr(rest)?)),
            "udpout" => Ok(Self::UdpOut(addr(rest)?)),
            "tcpout" | "tcp" => Ok(Self::TcpOut(addr(rest)?)),
            "tcpin" => Ok(Self::TcpIn(addr(rest)?)),
            "serial" => {
                let (path, baud) = rest
                    .rsplit_once(':')
                    .ok_or_else(|| format!("`{s}`: expected serial:DEVICE:BAUD"))?;
                let baud: u32 = baud
                    .parse()
                    .map_err(|_| format!("`{s}`: baud rate `{baud}` is not a number"))?;
                if path.is_empty() || baud == 0 {
                    return Err(format!("`{s}`: expected serial:DEVICE:BAUD"));
                }
                Ok(Self::Serial {
                    path: path.into(),
                    baud,
                })
            }
            other => Err(format!(
                "`{s}`: unknown scheme `{other}` (udpin, udpout, tcpout, tcpin, serial)"
            )),
        }
    }
}

impl std::fmt::Display for Endpoint {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            Self::UdpIn(a) => write!(f, "udpin:{a}"),
            Self::UdpOut(a) => write!(f, "udpout:{a}"),
            Self::TcpOut(a) => write!(f, "tcpout:{a}"),
            Self::TcpIn(a) => write!(f, "tcpin:{a}"),
            Self::Serial { path, baud } => write!(f, "serial:{}:{baud}", path.display()),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn parses_every_scheme_and_round_trips() {
        for s in [
            "udpin:0.0.0.0:14540",
            "udpout:127.0.0.1:14580",
            "tcpout:127.0.0.1:5760",
            "tcpin:[::1]:5760",
            "serial:/dev/ttyUSB0:921600",
        ] {
            let e: Endpoint = s.parse().unwrap();
            assert_eq!(e.to_string(), s);
        }
        assert_eq!(
            "tcp:127.0.0.1:5760".parse::<Endpoint>().unwrap(),
            Endpoint::TcpOut("127.0.0.1:5760".parse().unwrap())
        );
    }

    #[test]
    fn bad_strings_say_what_is_wrong() {
        for (s, says) in [
            ("udpin", "SCHEME:ADDRESS"),
            ("http:1.2.3.4:80", "unknown scheme"),
            ("udpin:localhost:14540", "numeric IP"),
            ("serial:/dev/ttyS0:fast", "baud rate"),
            ("udpin:127.0.0.1:99999", "port 99999 is not 0-65535"),
        ] {
            let e = s.parse::<Endpoint>().unwrap_err();
            assert!(e.contains(says), "{s}: {e}");
        }
    }
}
