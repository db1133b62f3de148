//! Start-up: the drones built on sampled airframes at the scene's starts, and every
//! endpoint bound (a port in use fails here, naming the drone).

use std::net::{TcpListener, UdpSocket};
use std::sync::atomic::AtomicBool;
use std::sync::{Arc, Mutex};

use mavlink::{SigningConfig, SigningData};

use super::super::drone::Drone;
use super::super::geo::LocalFrame;
use super::super::wire::LinkStats;
use super::links::{DroneIo, Link, LinkIo, RxSigning};
use super::truth::Truth;
use super::{Endpoint, Sitl, SitlConfig, SitlError};
use crate::Vec3;
use crate::dynamics::Vehicle;
use crate::geometry::RangeSensor;
use crate::rng;

impl Sitl {
    /// Builds the drones and binds every endpoint.
    pub fn bind(cfg: SitlConfig) -> Result<Self, SitlError> {
        let n = cfg.endpoints.len();
        if n > cfg.scene.starts.len() {
            return Err(SitlError::TooManyDrones {
                scene: cfg.scene.name.clone(),
                placed: cfg.scene.starts.len(),
                asked: n,
            });
        }
        if usize::from(cfg.sysid_base) + n > 256 || cfg.sysid_base == 0 {
            return Err(SitlError::Sysid {
                base: cfg.sysid_base,
                n,
            });
        }
        let mut r = rng::stream(cfg.seed, 0x5171);
        let mut drones = Vec::with_capacity(n);
        let mut io = Vec::with_capacity(n);
        for (i, ep) in cfg.endpoints.iter().enumerate() {
            let sysid = cfg.sysid_base + i as u8;
            let start = cfg.scene.starts[i];
            let vehicle = Vehicle::new(
                cfg.dynamics.sample(&mut r),
                Vec3::new(start.x, start.y, 0.0),
            );
            drones.push(Drone::new(
                i,
                sysid,
                cfg.flavour,
                cfg.autopilot.clone(),
                vehicle,
            ));
            io.push(Self::bind_endpoint(&cfg, i, sysid, *ep)?);
        }
        let tlog = match &cfg.tlog {
            Some(p) => Some(std::io::BufWriter::new(std::fs::File::create(p).map_err(
                |source| SitlError::Tlog {
                    path: p.clone(),
                    source,
                },
            )?)),
            None => None,
        };
        let s = Self {
            world: cfg.scene.world(),
            frame: LocalFrame::new(cfg.scene.origin),
            sensor: RangeSensor::new(72, 20.0, false),
            touching: vec![(false, false); n],
            touched_now: Vec::with_capacity(n),
            drones,
            io,
            rng: rng::stream(cfg.seed, 0x5172),
            tlog,
            buf: Vec::with_capacity(300),
            report: Arc::new(Mutex::new(Vec::new())),
            truth: Arc::new(Truth::default()),
            silenced: Arc::new((0..n).map(|_| AtomicBool::new(false)).collect()),
            cfg,
        };
        s.publish();
        Ok(s)
    }

    /// Drone `i`'s endpoint bound (non-blocking) and its links and signing state: a UDP
    /// endpoint is one link from the start, a TCP server gains one per client.
    fn bind_endpoint(
        cfg: &SitlConfig,
        i: usize,
        sysid: u8,
        ep: Endpoint,
    ) -> Result<DroneIo, SitlError> {
        let rx_signing: RxSigning = cfg.signing_key.map(|k| {
            Arc::new((
                SigningData::from_config(SigningConfig::new(k, 0, true, false)),
                k,
            ))
        });
        let bind_err = |addr, source| SitlError::Bind {
            drone: i,
            sysid,
            addr,
            source,
        };
        let (endpoint, udp, tcp, links) = match ep {
            Endpoint::Udp { bind, remote } => {
                let s = UdpSocket::bind(bind).map_err(|e| bind_err(bind, e))?;
                s.set_nonblocking(true).map_err(|e| bind_err(bind, e))?;
                let local = s.local_addr().map_err(|e| bind_err(bind, e))?;
                let link = Link::new(
                    cfg.flavour,
                    rx_signing.clone(),
                    LinkIo::Udp {
                        partner: remote,
                        locked: false,
                    },
                );
                (
                    Endpoint::Udp {
                        bind: local,
                        remote,
                    },
                    Some(s),
                    None,
                    vec![link],
                )
            }
            Endpoint::TcpServer { bind } => {
                let l = TcpListener::bind(bind).map_err(|e| bind_err(bind, e))?;
                l.set_nonblocking(true).map_err(|e| bind_err(bind, e))?;
                let local = l.local_addr().map_err(|e| bind_err(bind, e))?;
                (
                    Endpoint::TcpServer { bind: local },
                    None,
                    Some(l),
                    Vec::new(),
                )
            }
        };
        let tx_signing = cfg
            .signing_key
            .map(|k| SigningData::from_config(SigningConfig::new(k, 0, true, false)));
        Ok(DroneIo {
            endpoint,
            udp,
            tcp,
            links,
            retired: LinkStats::default(),
            seq: 0,
            tx_signing,
            rx_signing,
        })
    }
}
