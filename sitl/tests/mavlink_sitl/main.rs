//! The MAVLink SITL over real sockets on 127.0.0.1 (OS-chosen ports), flown with the
//! `mavlink` crate as the client: identity, streams, arming, takeoff, offboard, failsafes,
//! landing, several drones, the ArduPilot flavour over TCP, signing, and bad input.

#![allow(clippy::unwrap_used)]

use std::net::{SocketAddr, UdpSocket};
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{Arc, Mutex, mpsc};
use std::time::{Duration, Instant};

use mavlink::dialects::common::*;
use mavlink::{MavConnection, MavHeader};
use swarmpilot_sitl::autopilot::flavour::px4;
use swarmpilot_sitl::autopilot::server::DroneReport;
use swarmpilot_sitl::autopilot::{
    AutopilotConfig, Endpoint, Flavour, Sitl, SitlConfig, SitlHandle,
};
use swarmpilot_sitl::dynamics::{ParamRanges, VehicleParams};
use swarmpilot_sitl::scene::{SceneKind, SceneSpec, generate};

type Conn = mavlink::Connection<MavMessage>;

fn sitl(
    flavour: Flavour,
    drones: usize,
    speed: f64,
    key: Option<[u8; 32]>,
    tweak: impl FnOnce(&mut SitlConfig),
) -> SitlHandle {
    let scene = generate(&SceneSpec::new(SceneKind::Empty, 0.0, drones.max(2), 3)).unwrap();
    let lo: SocketAddr = "127.0.0.1:0".parse().unwrap();
    // PX4 telemetry goes to a port nobody listens on until a client speaks (udpout).
    let sink: SocketAddr = "127.0.0.1:9".parse().unwrap();
    let endpoints = (0..drones)
        .map(|_| match flavour {
            Flavour::Px4 => Endpoint::Udp {
                bind: lo,
                remote: sink,
            },
            Flavour::ArduPilot => Endpoint::TcpServer { bind: lo },
        })
        .collect();
    let quiet = VehicleParams {
        noise_accel: 0.05,
        ..VehicleParams::default()
    };
    let mut cfg = SitlConfig {
        flavour,
        scene,
        endpoints,
        speed,
        sysid_base: 1,
        signing_key: key,
        tlog: None,
        autopilot: AutopilotConfig::default(),
        dynamics: ParamRanges::fixed(quiet),
        seed: 1,
    };
    tweak(&mut cfg);
    Sitl::bind(cfg).unwrap().spawn()
}

struct Gcs {
    conn: Arc<Conn>,
    rx: mpsc::Receiver<(MavHeader, MavMessage)>,
    seq: std::cell::Cell<u8>,
}

impl Gcs {
    fn connect(ep: &Endpoint, key: Option<[u8; 32]>) -> Self {
        let addr = match ep {
            Endpoint::Udp { bind, .. } => format!("udpout:{bind}"),
            Endpoint::TcpServer { bind } => format!("tcpout:{bind}"),
        };
        let mut conn: Conn = mavlink::connect(&addr).unwrap();
        conn.set_protocol_version(mavlink::MavlinkVersion::V2);
        if let Some(k) = key {
            conn.setup_signing(Some(mavlink::SigningConfig::new(k, 0, true, false)));
        }
        let conn = Arc::new(conn);
        let (tx, rx) = mpsc::channel();
        let c = conn.clone();
        std::thread::spawn(move || {
            loop {
                match c.recv() {
                    Ok(m) => {
                        if tx.send(m).is_err() {
                            return;
                        }
                    }
                    Err(mavlink::error::MessageReadError::Io(e))
                        if e.kind() != std::io::ErrorKind::WouldBlock
                            && e.kind() != std::io::ErrorKind::TimedOut =>
                    {
                        return;
                    }
                    Err(_) => {}
                }
            }
        });
        let g = Self {
            conn,
            rx,
            seq: 0.into(),
        };
        g.heartbeat();
        g
    }

    fn header(&self) -> MavHeader {
        let s = self.seq.get();
        self.seq.set(s.wrapping_add(1));
        MavHeader {
            system_id: 255,
            component_id: 190,
            sequence: s,
        }
    }

    fn send(&self, m: &MavMessage) {
        self.conn.send(&self.header(), m).unwrap();
    }

    fn heartbeat(&self) {
        self.send(&MavMessage::HEARTBEAT(HEARTBEAT_DATA {
            custom_mode: 0,
            mavtype: MavType::MAV_TYPE_GCS,
            autopilot: MavAutopilot::MAV_AUTOPILOT_INVALID,
            base_mode: MavModeFlag::empty(),
            system_status: MavState::MAV_STATE_ACTIVE,
            mavlink_version: 3,
        }));
    }

    fn wait<T>(
        &self,
        secs: f64,
        mut f: impl FnMut(&MavHeader, &MavMessage) -> Option<T>,
    ) -> Option<T> {
        let end = Instant::now() + Duration::from_secs_f64(secs);
        while let Some(left) = end.checked_duration_since(Instant::now()) {
            if let Ok((h, m)) = self.rx.recv_timeout(left)
                && let Some(t) = f(&h, &m)
            {
                return Some(t);
            }
        }
        None
    }

    fn drain(&self) {
        while self.rx.try_recv().is_ok() {}
    }

    /// Sends `cmd` as a COMMAND_LONG to `target` (system, component), reading nothing.
    fn send_command(&self, target: (u8, u8), cmd: MavCmd, p: [f32; 7]) {
        self.send(&MavMessage::COMMAND_LONG(COMMAND_LONG_DATA {
            param1: p[0],
            param2: p[1],
            param3: p[2],
            param4: p[3],
            param5: p[4],
            param6: p[5],
            param7: p[6],
            command: cmd,
            target_system: target.0,
            target_component: target.1,
            confirmation: 0,
        }));
    }

    fn command(&self, sysid: u8, cmd: MavCmd, p: [f32; 7]) -> Option<MavResult> {
        self.drain();
        self.send_command((sysid, 1), cmd, p);
        // The ack comes from the SITL's next loop; the signing tests read none in 3 s as
        // "ignored".
        self.wait(3.0, |h, m| match m {
            MavMessage::COMMAND_ACK(a) if h.system_id == u32::from(sysid) && a.command == cmd => {
                Some(a.result)
            }
            _ => None,
        })
    }

    fn heartbeat_of(&self, sysid: u8) -> HEARTBEAT_DATA {
        // The freshest one: drop what queued up while the test slept.
        self.drain();
        self.wait(10.0, |h, m| match m {
            MavMessage::HEARTBEAT(hb) if h.system_id == u32::from(sysid) => Some(hb.clone()),
            _ => None,
        })
        .expect("heartbeat")
    }

    fn global(&self, sysid: u8) -> GLOBAL_POSITION_INT_DATA {
        // The freshest one: drop what queued up while the test slept.
        self.drain();
        self.wait(10.0, |h, m| match m {
            MavMessage::GLOBAL_POSITION_INT(g) if h.system_id == u32::from(sysid) => {
                Some(g.clone())
            }
            _ => None,
        })
        .expect("position")
    }

    fn local(&self, sysid: u8) -> LOCAL_POSITION_NED_DATA {
        // The freshest one: drop what queued up while the test slept.
        self.drain();
        self.wait(10.0, |h, m| match m {
            MavMessage::LOCAL_POSITION_NED(g) if h.system_id == u32::from(sysid) => Some(g.clone()),
            _ => None,
        })
        .expect("local position")
    }

    /// Waits until the drone's relative altitude passes `alt` metres (or times out).
    fn wait_altitude(&self, sysid: u8, alt: f32, secs: f64) -> f32 {
        self.wait(secs, |h, m| match m {
            MavMessage::GLOBAL_POSITION_INT(g)
                if h.system_id == u32::from(sysid) && g.relative_alt as f32 / 1000.0 >= alt =>
            {
                Some(g.relative_alt as f32 / 1000.0)
            }
            _ => None,
        })
        .unwrap_or_else(|| self.global(sysid).relative_alt as f32 / 1000.0)
    }

    /// The first LOCAL_POSITION_NED of `sysid` (from here on, nothing drained) for which `f`
    /// holds, or the freshest one once `secs` pass, for the caller's assertion to show.
    fn local_when(
        &self,
        sysid: u8,
        secs: f64,
        mut f: impl FnMut(&LOCAL_POSITION_NED_DATA) -> bool,
    ) -> LOCAL_POSITION_NED_DATA {
        self.wait(secs, |h, m| match m {
            MavMessage::LOCAL_POSITION_NED(l) if h.system_id == u32::from(sysid) && f(l) => {
                Some(l.clone())
            }
            _ => None,
        })
        .unwrap_or_else(|| self.local(sysid))
    }

    /// The first LOCAL_POSITION_NED of `sysid` stamped `boot_ms` or later on the autopilot's
    /// own clock: "so long after" measured in simulated time, whatever the machine's load.
    fn local_at(&self, sysid: u8, boot_ms: u32) -> LOCAL_POSITION_NED_DATA {
        self.wait(60.0, |h, m| match m {
            MavMessage::LOCAL_POSITION_NED(l)
                if h.system_id == u32::from(sysid) && l.time_boot_ms >= boot_ms =>
            {
                Some(l.clone())
            }
            _ => None,
        })
        .unwrap_or_else(|| panic!("the autopilot's clock never reached {boot_ms} ms"))
    }

    /// The first GLOBAL_POSITION_INT of `sysid` stamped `boot_ms` or later (as `local_at`).
    fn global_at(&self, sysid: u8, boot_ms: u32) -> GLOBAL_POSITION_INT_DATA {
        self.wait(60.0, |h, m| match m {
            MavMessage::GLOBAL_POSITION_INT(g)
                if h.system_id == u32::from(sysid) && g.time_boot_ms >= boot_ms =>
            {
                Some(g.clone())
            }
            _ => None,
        })
        .unwrap_or_else(|| panic!("the autopilot's clock never reached {boot_ms} ms"))
    }

    fn set_mode(&self, sysid: u8, main: f32, sub: f32) -> Option<MavResult> {
        self.command(
            sysid,
            MavCmd::MAV_CMD_DO_SET_MODE,
            [1.0, main, sub, 0.0, 0.0, 0.0, 0.0],
        )
    }

    /// OFFBOARD once a setpoint stream runs: PX4 refuses it (TEMPORARILY_REJECTED) until a
    /// setpoint has arrived in the last 0.5 s, so it asks again until then or `secs` pass.
    fn offboard_when_streaming(&self, sysid: u8, secs: f64) -> Option<MavResult> {
        let end = Instant::now() + Duration::from_secs_f64(secs);
        loop {
            let r = self.set_mode(sysid, px4::OFFBOARD.into(), 0.0);
            if r != Some(MavResult::MAV_RESULT_TEMPORARILY_REJECTED) || Instant::now() >= end {
                return r;
            }
            // Poll, not a deadline: the stream's first setpoints are on their way.
            std::thread::sleep(Duration::from_millis(50));
        }
    }

    fn arm(&self, sysid: u8, arm: bool) -> Option<MavResult> {
        self.command(
            sysid,
            MavCmd::MAV_CMD_COMPONENT_ARM_DISARM,
            [f32::from(u8::from(arm)), 0.0, 0.0, 0.0, 0.0, 0.0, 0.0],
        )
    }

    /// PARAM_SET of a REAL32 parameter; the value the PARAM_VALUE reply says is in force.
    fn param_set(&self, sysid: u8, name: &str, value: f32) -> Option<f32> {
        self.drain();
        self.send(&MavMessage::PARAM_SET(PARAM_SET_DATA {
            param_value: value,
            target_system: sysid,
            target_component: 1,
            param_id: name.into(),
            param_type: MavParamType::MAV_PARAM_TYPE_REAL32,
        }));
        self.wait(5.0, |h, m| match m {
            MavMessage::PARAM_VALUE(v)
                if h.system_id == u32::from(sysid)
                    && v.param_id.to_str().map(|s| s.trim_end_matches('\0')) == Ok(name) =>
            {
                Some(v.param_value)
            }
            _ => None,
        })
    }

    /// Whether `sysid`'s heartbeat says it is armed.
    fn armed(&self, sysid: u8) -> bool {
        self.heartbeat_of(sysid)
            .base_mode
            .contains(MavModeFlag::MAV_MODE_FLAG_SAFETY_ARMED)
    }

    /// Waits until `sysid`'s clock has run `ms` further (its LOCAL_POSITION_NED stamps).
    fn sleep_clock(&self, sysid: u8, ms: u32) {
        let t = self.local(sysid).time_boot_ms;
        self.local_at(sysid, t + ms);
    }

    fn statustext(&self, secs: f64, needle: &str) -> Option<String> {
        self.wait(secs, |_, m| text_of(m).filter(|s| s.contains(needle)))
    }
}

/// A STATUSTEXT's text.
fn text_of(m: &MavMessage) -> Option<String> {
    match m {
        MavMessage::STATUSTEXT(t) => Some(
            t.text
                .to_str()
                .unwrap_or("")
                .trim_end_matches('\0')
                .to_string(),
        ),
        _ => None,
    }
}

/// The autopilot's clock (`time_boot_ms`) on the timestamped streams.
fn boot_ms_of(m: &MavMessage) -> Option<u32> {
    match m {
        MavMessage::ATTITUDE(d) => Some(d.time_boot_ms),
        MavMessage::GLOBAL_POSITION_INT(d) => Some(d.time_boot_ms),
        MavMessage::LOCAL_POSITION_NED(d) => Some(d.time_boot_ms),
        _ => None,
    }
}

/// Polls the SITL's report every 20 ms until `f` holds of it or `secs` pass; returns the
/// report it read last, for the caller to assert on.
fn report_when(
    s: &SitlHandle,
    secs: f64,
    mut f: impl FnMut(&[DroneReport]) -> bool,
) -> Vec<DroneReport> {
    let end = Instant::now() + Duration::from_secs_f64(secs);
    loop {
        let r = s.report();
        if f(&r) || Instant::now() >= end {
            return r;
        }
        std::thread::sleep(Duration::from_millis(20));
    }
}

fn velocity_setpoint(sysid: u8, v: [f32; 3]) -> MavMessage {
    MavMessage::SET_POSITION_TARGET_LOCAL_NED(SET_POSITION_TARGET_LOCAL_NED_DATA {
        vx: v[0],
        vy: v[1],
        vz: v[2],
        type_mask: PositionTargetTypemask::from_bits_truncate(3527),
        target_system: sysid,
        target_component: 1,
        coordinate_frame: MavFrame::MAV_FRAME_LOCAL_NED,
        ..Default::default()
    })
}

/// Streams a velocity setpoint at 25 Hz (wall clock) until the flag drops.
fn stream(conn: Arc<Conn>, sysid: u8, v: [f32; 3]) -> Arc<AtomicBool> {
    stream_of(conn, Arc::new(Mutex::new(velocity_setpoint(sysid, v))))
}

/// Streams whatever message `m` holds at the time at 25 Hz until the flag drops.
fn stream_of(conn: Arc<Conn>, m: Arc<Mutex<MavMessage>>) -> Arc<AtomicBool> {
    let on = Arc::new(AtomicBool::new(true));
    let flag = on.clone();
    std::thread::spawn(move || {
        let mut seq = 100u8;
        while flag.load(Ordering::Relaxed) {
            let msg = m.lock().unwrap().clone();
            let header = MavHeader {
                system_id: 255,
                component_id: 190,
                sequence: seq,
            };
            let _ = conn.send(&header, &msg);
            seq = seq.wrapping_add(1);
            // Paces the sender (25 Hz); nothing is read here.
            std::thread::sleep(Duration::from_millis(40));
        }
    });
    on
}

fn home_amsl(g: &Gcs, sysid: u8) -> f32 {
    g.global(sysid).alt as f32 / 1000.0
}

mod clients;
mod failsafes;
mod flight;
mod protocol;
mod setpoints;
mod wire;
mod world;
