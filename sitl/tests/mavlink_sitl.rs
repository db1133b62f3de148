//! The MAVLink SITL over real sockets on 127.0.0.1 (OS-chosen ports), flown with the
//! `mavlink` crate as the client: identity, streams, arming, takeoff, offboard, failsafes,
//! landing, several drones, the ArduPilot flavour over TCP, signing, and bad input.

#![allow(clippy::unwrap_used)]

use std::net::{SocketAddr, UdpSocket};
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{Arc, mpsc};
use std::time::{Duration, Instant};

use mavlink::dialects::common::*;
use mavlink::{MavConnection, MavHeader};
use swarmpilot_sitl::autopilot::flavour::px4;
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

    fn command(&self, sysid: u8, cmd: MavCmd, p: [f32; 7]) -> Option<MavResult> {
        self.drain();
        self.send(&MavMessage::COMMAND_LONG(COMMAND_LONG_DATA {
            param1: p[0],
            param2: p[1],
            param3: p[2],
            param4: p[3],
            param5: p[4],
            param6: p[5],
            param7: p[6],
            command: cmd,
            target_system: sysid,
            target_component: 1,
            confirmation: 0,
        }));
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
        self.wait(3.0, |h, m| match m {
            MavMessage::HEARTBEAT(hb) if h.system_id == u32::from(sysid) => Some(hb.clone()),
            _ => None,
        })
        .expect("heartbeat")
    }

    fn global(&self, sysid: u8) -> GLOBAL_POSITION_INT_DATA {
        // The freshest one: drop what queued up while the test slept.
        self.drain();
        self.wait(3.0, |h, m| match m {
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
        self.wait(3.0, |h, m| match m {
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

    fn set_mode(&self, sysid: u8, main: f32, sub: f32) -> Option<MavResult> {
        self.command(
            sysid,
            MavCmd::MAV_CMD_DO_SET_MODE,
            [1.0, main, sub, 0.0, 0.0, 0.0, 0.0],
        )
    }

    fn arm(&self, sysid: u8, arm: bool) -> Option<MavResult> {
        self.command(
            sysid,
            MavCmd::MAV_CMD_COMPONENT_ARM_DISARM,
            [f32::from(u8::from(arm)), 0.0, 0.0, 0.0, 0.0, 0.0, 0.0],
        )
    }

    fn statustext(&self, secs: f64, needle: &str) -> Option<String> {
        self.wait(secs, |_, m| match m {
            MavMessage::STATUSTEXT(t) => {
                let s = t
                    .text
                    .to_str()
                    .unwrap_or("")
                    .trim_end_matches('\0')
                    .to_string();
                s.contains(needle).then_some(s)
            }
            _ => None,
        })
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
    let on = Arc::new(AtomicBool::new(true));
    let flag = on.clone();
    std::thread::spawn(move || {
        let mut seq = 100u8;
        while flag.load(Ordering::Relaxed) {
            let _ = conn.send(
                &MavHeader {
                    system_id: 255,
                    component_id: 190,
                    sequence: seq,
                },
                &velocity_setpoint(sysid, v),
            );
            seq = seq.wrapping_add(1);
            std::thread::sleep(Duration::from_millis(40));
        }
    });
    on
}

fn home_amsl(g: &Gcs, sysid: u8) -> f32 {
    g.global(sysid).alt as f32 / 1000.0
}

#[test]
fn heartbeat_identity_and_px4_mode_encoding() {
    let s = sitl(Flavour::Px4, 2, 1.0, None, |_| {});
    for (i, ep) in s.endpoints().iter().enumerate() {
        let g = Gcs::connect(ep, None);
        let hb = g.heartbeat_of(i as u8 + 1);
        assert_eq!(hb.autopilot, MavAutopilot::MAV_AUTOPILOT_PX4);
        assert_eq!(hb.mavtype, MavType::MAV_TYPE_QUADROTOR);
        assert!(
            hb.base_mode
                .contains(MavModeFlag::MAV_MODE_FLAG_CUSTOM_MODE_ENABLED)
        );
        assert!(
            !hb.base_mode
                .contains(MavModeFlag::MAV_MODE_FLAG_SAFETY_ARMED)
        );
        assert_eq!((hb.custom_mode >> 16) & 0xff, u32::from(px4::POSCTL));
        assert_eq!(hb.system_status, MavState::MAV_STATE_STANDBY);
        // Different drones, different EKF origins: both read (0, 0) locally, but not globally.
        let l = g.local(i as u8 + 1);
        assert!(l.x.abs() < 0.01 && l.y.abs() < 0.01);
        assert_eq!(
            g.command(i as u8 + 1, MavCmd::MAV_CMD_DO_SET_SERVO, [0.0; 7]),
            Some(MavResult::MAV_RESULT_UNSUPPORTED)
        );
    }
    let g0 = Gcs::connect(&s.endpoints()[0], None);
    let g1 = Gcs::connect(&s.endpoints()[1], None);
    let (a, b) = (g0.global(1), g1.global(2));
    assert_ne!(
        (a.lat, a.lon),
        (b.lat, b.lon),
        "each drone starts at its own position"
    );
}

#[test]
fn stream_rates_and_set_message_interval() {
    let s = sitl(Flavour::Px4, 1, 1.0, None, |_| {});
    let g = Gcs::connect(&s.endpoints()[0], None);
    let count = |id: u32, secs: f64| {
        g.drain();
        let mut n = 0;
        g.wait(secs, |_, m| {
            if mavlink::Message::message_id(m) == id {
                n += 1;
            }
            None::<()>
        });
        n as f64 / secs
    };
    let att = count(30, 1.5);
    assert!(
        att > 60.0 && att < 130.0,
        "ATTITUDE at PX4's 100 Hz default: {att}"
    );
    let hb = count(0, 3.0);
    assert!(hb > 0.6 && hb < 1.5, "HEARTBEAT at 1 Hz: {hb}");
    assert_eq!(
        g.command(
            1,
            MavCmd::MAV_CMD_SET_MESSAGE_INTERVAL,
            [30.0, 100_000.0, 0.0, 0.0, 0.0, 0.0, 0.0]
        ),
        Some(MavResult::MAV_RESULT_ACCEPTED)
    );
    let att = count(30, 2.0);
    assert!(att > 7.0 && att < 13.0, "ATTITUDE set to 10 Hz: {att}");
    assert_eq!(
        g.command(
            1,
            MavCmd::MAV_CMD_SET_MESSAGE_INTERVAL,
            [30.0, -1.0, 0.0, 0.0, 0.0, 0.0, 0.0]
        ),
        Some(MavResult::MAV_RESULT_ACCEPTED)
    );
    assert_eq!(count(30, 1.0), 0.0, "disabled");
    // A one-off request: the message, then the ack.
    g.drain();
    g.send(&MavMessage::COMMAND_LONG(COMMAND_LONG_DATA {
        param1: 148.0,
        command: MavCmd::MAV_CMD_REQUEST_MESSAGE,
        target_system: 1,
        target_component: 1,
        ..Default::default()
    }));
    let order: Vec<&str> = g
        .wait(2.0, {
            let mut seen = Vec::new();
            move |_, m| {
                match m {
                    MavMessage::AUTOPILOT_VERSION(_) => seen.push("version"),
                    MavMessage::COMMAND_ACK(a) if a.command == MavCmd::MAV_CMD_REQUEST_MESSAGE => {
                        seen.push("ack");
                        return Some(seen.clone());
                    }
                    _ => {}
                }
                None
            }
        })
        .unwrap();
    assert_eq!(order, vec!["version", "ack"]);
}

#[test]
fn px4_arming_takeoff_offboard_failsafe_and_landing() {
    let s = sitl(Flavour::Px4, 1, 2.0, None, |_| {});
    let g = Gcs::connect(&s.endpoints()[0], None);
    // OFFBOARD while disarmed is accepted, arming in it without setpoints is refused.
    assert_eq!(
        g.set_mode(1, px4::OFFBOARD.into(), 0.0),
        Some(MavResult::MAV_RESULT_ACCEPTED)
    );
    assert_eq!(
        g.arm(1, true),
        Some(MavResult::MAV_RESULT_TEMPORARILY_REJECTED)
    );
    assert!(g.statustext(2.0, "Arming denied").is_some());
    // Back to POSCTL: arm, take off to 5 m above home (param7 is AMSL on PX4).
    assert_eq!(
        g.set_mode(1, px4::POSCTL.into(), 0.0),
        Some(MavResult::MAV_RESULT_ACCEPTED)
    );
    assert_eq!(g.arm(1, true), Some(MavResult::MAV_RESULT_ACCEPTED));
    assert!(
        g.heartbeat_of(1)
            .base_mode
            .contains(MavModeFlag::MAV_MODE_FLAG_SAFETY_ARMED)
    );
    let amsl = home_amsl(&g, 1);
    assert_eq!(
        g.command(
            1,
            MavCmd::MAV_CMD_NAV_TAKEOFF,
            [0.0, 0.0, 0.0, f32::NAN, f32::NAN, f32::NAN, amsl + 5.0]
        ),
        Some(MavResult::MAV_RESULT_ACCEPTED)
    );
    let alt = g.wait_altitude(1, 4.9, 10.0);
    assert!((alt - 5.0).abs() < 0.3, "took off to {alt} m");
    assert!(g.wait(4.0, |_, m| matches!(m, MavMessage::HEARTBEAT(h) if (h.custom_mode >> 24) == u32::from(px4::AUTO_LOITER)).then_some(())).is_some(), "holds after takeoff");
    // Airborne, OFFBOARD without a setpoint stream is refused.
    assert_eq!(
        g.set_mode(1, px4::OFFBOARD.into(), 0.0),
        Some(MavResult::MAV_RESULT_TEMPORARILY_REJECTED)
    );
    // Stream 2 m/s north, then switch: the drone flies north.
    let x0 = g.local(1).x;
    let on = stream(g.conn.clone(), 1, [2.0, 0.0, 0.0]);
    std::thread::sleep(Duration::from_millis(700));
    assert_eq!(
        g.set_mode(1, px4::OFFBOARD.into(), 0.0),
        Some(MavResult::MAV_RESULT_ACCEPTED)
    );
    std::thread::sleep(Duration::from_millis(2000));
    let l = g.local(1);
    assert!(
        l.x - x0 > 4.0 && (l.vx - 2.0).abs() < 0.4,
        "flew north: dx {} vx {}",
        l.x - x0,
        l.vx
    );
    // The setpoint in force is echoed.
    let echoed = g.wait(2.0, |_, m| match m {
        MavMessage::POSITION_TARGET_LOCAL_NED(p) => Some(p.vx),
        _ => None,
    });
    assert_eq!(echoed, Some(2.0));
    // Stop streaming: after COM_OF_LOSS_T the failsafe holds and says so.
    on.store(false, Ordering::Relaxed);
    assert!(g.statustext(3.0, "Failsafe").is_some());
    let hb = g.heartbeat_of(1);
    assert_eq!((hb.custom_mode >> 16) & 0xff, u32::from(px4::AUTO));
    assert_eq!(hb.custom_mode >> 24, u32::from(px4::AUTO_LOITER));
    let v = g.local(1);
    std::thread::sleep(Duration::from_millis(1500));
    assert!(g.local(1).vx.abs() < 0.3 && v.x > x0, "holding position");
    // Land: on the ground, then auto-disarmed.
    assert_eq!(
        g.command(1, MavCmd::MAV_CMD_NAV_LAND, [0.0; 7]),
        Some(MavResult::MAV_RESULT_ACCEPTED)
    );
    let landed = g.wait(15.0, |_, m| match m {
        MavMessage::EXTENDED_SYS_STATE(e)
            if e.landed_state == MavLandedState::MAV_LANDED_STATE_ON_GROUND =>
        {
            Some(())
        }
        _ => None,
    });
    assert!(landed.is_some(), "landed");
    assert!(g.statustext(4.0, "auto disarm").is_some());
    assert!(
        !g.heartbeat_of(1)
            .base_mode
            .contains(MavModeFlag::MAV_MODE_FLAG_SAFETY_ARMED)
    );
}

#[test]
fn several_drones_fly_independently() {
    let s = sitl(Flavour::Px4, 3, 2.0, None, |_| {});
    let gs: Vec<Gcs> = s
        .endpoints()
        .iter()
        .map(|e| Gcs::connect(e, None))
        .collect();
    for (i, g) in gs.iter().enumerate().take(2) {
        let id = i as u8 + 1;
        assert_eq!(g.arm(id, true), Some(MavResult::MAV_RESULT_ACCEPTED));
        let amsl = home_amsl(g, id);
        assert_eq!(
            g.command(
                id,
                MavCmd::MAV_CMD_NAV_TAKEOFF,
                [
                    0.0,
                    0.0,
                    0.0,
                    f32::NAN,
                    f32::NAN,
                    f32::NAN,
                    amsl + 3.0 + i as f32 * 2.0
                ]
            ),
            Some(MavResult::MAV_RESULT_ACCEPTED)
        );
    }
    let a = gs[0].wait_altitude(1, 2.9, 10.0);
    let b = gs[1].wait_altitude(2, 4.9, 10.0);
    assert!((a - 3.0).abs() < 0.3 && (b - 5.0).abs() < 0.3, "{a} {b}");
    assert!(
        gs[2].global(3).relative_alt.abs() < 50,
        "drone 3 stayed on the ground"
    );
    // A command for drone 2 sent to drone 1's endpoint is not drone 1's business.
    gs[0].drain();
    gs[0].send(&MavMessage::COMMAND_LONG(COMMAND_LONG_DATA {
        command: MavCmd::MAV_CMD_NAV_LAND,
        target_system: 2,
        target_component: 1,
        ..Default::default()
    }));
    assert!(
        gs[0]
            .wait(1.0, |_, m| matches!(m, MavMessage::COMMAND_ACK(_))
                .then_some(()))
            .is_none()
    );
    let r = s.report();
    assert!(r[0].counters.foreign >= 1, "{:?}", r[0].counters);
}

#[test]
fn ardupilot_over_tcp_guided_takeoff_and_velocity_timeout() {
    let s = sitl(Flavour::ArduPilot, 1, 2.0, None, |c| {
        c.autopilot.guided_timeout = 1.0
    });
    let g = Gcs::connect(&s.endpoints()[0], None);
    let hb = g.heartbeat_of(1);
    assert_eq!(hb.autopilot, MavAutopilot::MAV_AUTOPILOT_ARDUPILOTMEGA);
    assert_eq!(hb.custom_mode, 0, "boots in STABILIZE");
    // Takeoff outside GUIDED is refused.
    assert_eq!(
        g.command(
            1,
            MavCmd::MAV_CMD_NAV_TAKEOFF,
            [0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 4.0]
        ),
        Some(MavResult::MAV_RESULT_DENIED)
    );
    assert_eq!(
        g.set_mode(1, 4.0, 0.0),
        Some(MavResult::MAV_RESULT_ACCEPTED)
    );
    assert_eq!(g.heartbeat_of(1).custom_mode, 4);
    assert_eq!(g.arm(1, true), Some(MavResult::MAV_RESULT_ACCEPTED));
    // ArduPilot's param7 is metres above home.
    assert_eq!(
        g.command(
            1,
            MavCmd::MAV_CMD_NAV_TAKEOFF,
            [0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 4.0]
        ),
        Some(MavResult::MAV_RESULT_ACCEPTED)
    );
    let alt = g.wait_altitude(1, 3.9, 10.0);
    assert!((alt - 4.0).abs() < 0.3, "{alt}");
    assert_eq!(
        g.heartbeat_of(1).custom_mode,
        4,
        "stays in GUIDED after takeoff"
    );
    // One velocity target, then silence: it moves, then stops after GUID_TIMEOUT.
    g.send(&velocity_setpoint(1, [0.0, 2.0, 0.0]));
    std::thread::sleep(Duration::from_millis(300));
    assert!(g.local(1).vy > 0.5);
    assert!(g.statustext(3.0, "timed out").is_some());
    std::thread::sleep(Duration::from_millis(1500));
    let l = g.local(1);
    assert!(
        l.vy.abs() < 0.3 && l.y > 0.5,
        "stopped after the timeout: {l:?}"
    );
    assert_eq!(g.heartbeat_of(1).custom_mode, 4);
    // RTL brings it home and lands.
    assert_eq!(
        g.set_mode(1, 6.0, 0.0),
        Some(MavResult::MAV_RESULT_ACCEPTED)
    );
    let home = g.wait(25.0, |_, m| match m {
        MavMessage::GLOBAL_POSITION_INT(p) if p.relative_alt < 100 => Some(()),
        _ => None,
    });
    assert!(home.is_some(), "landed after RTL");
    let l = g.local(1);
    assert!(l.x.abs() < 1.0 && l.y.abs() < 1.0, "at home: {l:?}");
}

#[test]
fn signing_accepts_signed_and_rejects_unsigned_and_foreign_keys() {
    let key = [42u8; 32];
    let s = sitl(Flavour::Px4, 1, 1.0, Some(key), |_| {});
    let signed = Gcs::connect(&s.endpoints()[0], Some(key));
    assert_eq!(signed.arm(1, true), Some(MavResult::MAV_RESULT_ACCEPTED));
    assert_eq!(signed.arm(1, false), Some(MavResult::MAV_RESULT_ACCEPTED));
    let unsigned = Gcs::connect(&s.endpoints()[0], None);
    assert_eq!(unsigned.arm(1, true), None, "unsigned commands are ignored");
    let wrong = Gcs::connect(&s.endpoints()[0], Some([1u8; 32]));
    assert_eq!(
        wrong.arm(1, true),
        None,
        "commands signed with another key are ignored"
    );
    let r = s.report();
    assert!(
        r[0].link.unsigned_rejected >= 2 && r[0].link.bad_signature >= 2,
        "{:?}",
        r[0].link
    );
    assert!(!r[0].armed);
}

#[test]
fn malformed_and_absurd_input_is_counted_and_survived() {
    let s = sitl(Flavour::Px4, 1, 1.0, None, |_| {});
    let Endpoint::Udp { bind, .. } = s.endpoints()[0] else {
        unreachable!()
    };
    let raw = UdpSocket::bind("127.0.0.1:0").unwrap();
    let mut good = Vec::new();
    let hdr = MavHeader {
        system_id: 255,
        component_id: 190,
        sequence: 0,
    };
    let cmd = MavMessage::COMMAND_LONG(COMMAND_LONG_DATA {
        command: MavCmd::MAV_CMD_COMPONENT_ARM_DISARM,
        param1: 1.0,
        target_system: 1,
        target_component: 1,
        ..Default::default()
    });
    mavlink::write_v2_msg(&mut good, hdr, &cmd).unwrap();
    let mut bad_crc = good.clone();
    let last = bad_crc.len() - 1;
    bad_crc[last] ^= 0x55;
    let mut unknown = good.clone();
    unknown[7] = 0x77;
    unknown[8] = 0x77;
    for d in [
        vec![0u8; 300],
        b"garbage \xfd\xfd\xfe!".to_vec(),
        good[..good.len() - 4].to_vec(),
        bad_crc,
        unknown,
    ] {
        raw.send_to(&d, bind).unwrap();
    }
    // NaN, huge, and unsupported setpoints over a proper client.
    let g = Gcs::connect(&s.endpoints()[0], None);
    g.send(&velocity_setpoint(1, [f32::NAN, 0.0, 0.0]));
    g.send(&velocity_setpoint(1, [900.0, 0.0, 0.0]));
    let mut accel_only = velocity_setpoint(1, [0.0; 3]);
    if let MavMessage::SET_POSITION_TARGET_LOCAL_NED(d) = &mut accel_only {
        d.type_mask = PositionTargetTypemask::from_bits_truncate(0b110_0011_1111);
    }
    g.send(&accel_only);
    let mut bad_frame = velocity_setpoint(1, [1.0, 0.0, 0.0]);
    if let MavMessage::SET_POSITION_TARGET_LOCAL_NED(d) = &mut bad_frame {
        d.coordinate_frame = MavFrame::MAV_FRAME_GLOBAL;
    }
    g.send(&bad_frame);
    std::thread::sleep(Duration::from_millis(300));
    // Still alive and answering.
    assert_eq!(g.arm(1, true), Some(MavResult::MAV_RESULT_ACCEPTED));
    let r = &s.report()[0];
    assert!(r.link.bad_crc >= 1, "{:?}", r.link);
    assert!(r.link.truncated >= 1, "{:?}", r.link);
    assert!(r.link.unknown_id >= 1, "{:?}", r.link);
    assert!(r.link.garbage_bytes >= 300, "{:?}", r.link);
    assert_eq!(r.counters.absurd_setpoints, 2, "{:?}", r.counters);
    assert_eq!(r.counters.unsupported_setpoints, 2, "{:?}", r.counters);
    assert_eq!(r.counters.setpoints, 0, "nothing bad became a setpoint");
    let p = r.position;
    assert!(p.iter().all(|x| x.is_finite()));
}

#[test]
fn collisions_crash_the_drone_or_are_only_counted() {
    use swarmpilot_sitl::geometry::Obstacle;
    for crash in [true, false] {
        let s = sitl(Flavour::Px4, 1, 2.0, None, |c| {
            c.autopilot.crash_on_collision = crash;
            let st = c.scene.starts[0];
            // A wall 4 m north of the drone.
            c.scene.obstacles = vec![Obstacle::Box {
                x: st.x + 4.0,
                y: st.y,
                half_x: 0.3,
                half_y: 10.0,
                yaw: 0.0,
                height: 30.0,
            }];
        });
        let g = Gcs::connect(&s.endpoints()[0], None);
        assert_eq!(g.arm(1, true), Some(MavResult::MAV_RESULT_ACCEPTED));
        let amsl = home_amsl(&g, 1);
        g.command(
            1,
            MavCmd::MAV_CMD_NAV_TAKEOFF,
            [0.0, 0.0, 0.0, f32::NAN, f32::NAN, f32::NAN, amsl + 3.0],
        );
        g.wait_altitude(1, 2.9, 10.0);
        let on = stream(g.conn.clone(), 1, [3.0, 0.0, 0.0]);
        std::thread::sleep(Duration::from_millis(600));
        g.set_mode(1, px4::OFFBOARD.into(), 0.0);
        let said = g.statustext(4.0, "Crash detected");
        std::thread::sleep(Duration::from_millis(500));
        on.store(false, Ordering::Relaxed);
        let r = &s.report()[0];
        assert!(r.counters.obstacle_collisions >= 1, "{:?}", r.counters);
        assert_eq!(said.is_some(), crash);
        assert_eq!(r.crashed, crash);
        assert!(
            r.position[0] < s_start_x(&s) + 4.0,
            "never through the wall"
        );
    }
}

fn s_start_x(_s: &SitlHandle) -> f32 {
    // The scene is the same seeded empty scene every helper builds.
    generate(&SceneSpec::new(SceneKind::Empty, 0.0, 2, 3))
        .unwrap()
        .starts[0]
        .x
}

#[test]
fn tlog_records_traffic_in_both_directions() {
    let path = std::env::temp_dir().join(format!("sitl-{}.tlog", std::process::id()));
    let p2 = path.clone();
    let s = sitl(Flavour::Px4, 1, 1.0, None, move |c| c.tlog = Some(p2));
    let g = Gcs::connect(&s.endpoints()[0], None);
    assert_eq!(g.arm(1, true), Some(MavResult::MAV_RESULT_ACCEPTED));
    std::thread::sleep(Duration::from_millis(300));
    drop(s);
    let bytes = std::fs::read(&path).unwrap();
    // tlog: [u64 big-endian microseconds][one MAVLink frame], repeated.
    let mut at = 0;
    let (mut frames, mut from_gcs) = (0, 0);
    let mut last_ts = 0u64;
    while at + 8 < bytes.len() {
        let ts = u64::from_be_bytes(bytes[at..at + 8].try_into().unwrap());
        assert!(
            ts >= last_ts && ts > 1_600_000_000_000_000,
            "timestamps are unix microseconds, in order"
        );
        last_ts = ts;
        at += 8;
        assert_eq!(bytes[at], 0xFD);
        let len = 12 + usize::from(bytes[at + 1]);
        if bytes[at + 5] == 255 {
            from_gcs += 1;
        }
        at += len;
        frames += 1;
    }
    assert_eq!(at, bytes.len());
    assert!(
        frames > 20 && from_gcs >= 2,
        "{frames} frames, {from_gcs} from the GCS"
    );
    std::fs::remove_file(&path).unwrap();
}

#[test]
fn a_port_in_use_is_a_clear_error_naming_drone_and_port() {
    let taken = UdpSocket::bind("127.0.0.1:0").unwrap();
    let port = taken.local_addr().unwrap();
    let scene = generate(&SceneSpec::new(SceneKind::Empty, 0.0, 2, 3)).unwrap();
    let lo: SocketAddr = "127.0.0.1:0".parse().unwrap();
    let cfg = SitlConfig {
        flavour: Flavour::Px4,
        scene,
        endpoints: vec![
            Endpoint::Udp {
                bind: lo,
                remote: lo,
            },
            Endpoint::Udp {
                bind: port,
                remote: lo,
            },
        ],
        speed: 1.0,
        sysid_base: 1,
        signing_key: None,
        tlog: None,
        autopilot: AutopilotConfig::default(),
        dynamics: ParamRanges::default(),
        seed: 1,
    };
    let e = Sitl::bind(cfg)
        .err()
        .expect("binding a taken port fails")
        .to_string();
    assert!(
        e.contains("drone 1") && e.contains("sysid 2") && e.contains(&port.to_string()),
        "{e}"
    );
}

#[test]
fn command_int_position_setpoints_and_geodetic_consistency() {
    use swarmpilot_sitl::autopilot::geo::LocalFrame;
    let s = sitl(Flavour::Px4, 1, 2.0, None, |_| {});
    let g = Gcs::connect(&s.endpoints()[0], None);
    // GLOBAL_POSITION_INT is the start position in the scene's geodetic frame.
    let scene = generate(&SceneSpec::new(SceneKind::Empty, 0.0, 2, 3)).unwrap();
    let frame = LocalFrame::new(scene.origin);
    let st = scene.starts[0];
    let (lat, lon, alt) = frame.to_geodetic(swarmpilot_sitl::Vec3::new(st.x, st.y, 0.0));
    let gp = g.global(1);
    assert!(
        (f64::from(gp.lat) / 1e7 - lat).abs() < 2e-7
            && (f64::from(gp.lon) / 1e7 - lon).abs() < 2e-7,
        "{gp:?} vs {lat} {lon}"
    );
    assert!((f64::from(gp.alt) / 1000.0 - alt).abs() < 0.05);
    // Arm and take off through COMMAND_INT.
    let send_int = |cmd: MavCmd, p: [f32; 4], z: f32| {
        g.drain();
        g.send(&MavMessage::COMMAND_INT(COMMAND_INT_DATA {
            param1: p[0],
            param2: p[1],
            param3: p[2],
            param4: p[3],
            z,
            command: cmd,
            target_system: 1,
            target_component: 1,
            frame: MavFrame::MAV_FRAME_GLOBAL,
            ..Default::default()
        }));
        g.wait(3.0, |_, m| match m {
            MavMessage::COMMAND_ACK(a) if a.command == cmd => Some(a.result),
            _ => None,
        })
    };
    assert_eq!(
        send_int(
            MavCmd::MAV_CMD_COMPONENT_ARM_DISARM,
            [1.0, 0.0, 0.0, 0.0],
            0.0
        ),
        Some(MavResult::MAV_RESULT_ACCEPTED)
    );
    assert_eq!(
        send_int(
            MavCmd::MAV_CMD_NAV_TAKEOFF,
            [0.0, 0.0, 0.0, f32::NAN],
            gp.alt as f32 / 1000.0 + 3.0
        ),
        Some(MavResult::MAV_RESULT_ACCEPTED)
    );
    assert!((g.wait_altitude(1, 2.9, 10.0) - 3.0).abs() < 0.3);
    // Offboard position setpoints (local frame of this drone's EKF origin): fly there.
    let target = [6.0f32, -4.0, -5.0];
    let conn = g.conn.clone();
    let on = Arc::new(AtomicBool::new(true));
    let flag = on.clone();
    std::thread::spawn(move || {
        let mut seq = 0u8;
        while flag.load(Ordering::Relaxed) {
            let sp =
                MavMessage::SET_POSITION_TARGET_LOCAL_NED(SET_POSITION_TARGET_LOCAL_NED_DATA {
                    x: target[0],
                    y: target[1],
                    z: target[2],
                    type_mask: PositionTargetTypemask::from_bits_truncate(3576),
                    target_system: 1,
                    target_component: 1,
                    coordinate_frame: MavFrame::MAV_FRAME_LOCAL_NED,
                    ..Default::default()
                });
            let _ = conn.send(
                &MavHeader {
                    system_id: 255,
                    component_id: 190,
                    sequence: seq,
                },
                &sp,
            );
            seq = seq.wrapping_add(1);
            std::thread::sleep(Duration::from_millis(40));
        }
    });
    std::thread::sleep(Duration::from_millis(300));
    assert_eq!(
        g.set_mode(1, px4::OFFBOARD.into(), 0.0),
        Some(MavResult::MAV_RESULT_ACCEPTED)
    );
    let arrived = g.wait(20.0, |_, m| match m {
        MavMessage::LOCAL_POSITION_NED(l)
            if (l.x - target[0]).abs() < 0.3
                && (l.y - target[1]).abs() < 0.3
                && (l.z - target[2]).abs() < 0.3 =>
        {
            Some(())
        }
        _ => None,
    });
    on.store(false, Ordering::Relaxed);
    assert!(
        arrived.is_some(),
        "reached the position setpoint: {:?}",
        g.local(1)
    );
}

#[test]
fn obstacle_distance_sees_the_wall_in_the_right_bin() {
    use swarmpilot_sitl::geometry::Obstacle;
    let s = sitl(Flavour::Px4, 1, 2.0, None, |c| {
        let st = c.scene.starts[0];
        // A wall 6 m east of the drone (bin 18 of 72 at 5 degrees: 90 degrees, east).
        c.scene.obstacles = vec![Obstacle::Box {
            x: st.x,
            y: st.y + 6.0,
            half_x: 10.0,
            half_y: 0.25,
            yaw: 0.0,
            height: 30.0,
        }];
    });
    let g = Gcs::connect(&s.endpoints()[0], None);
    assert_eq!(g.arm(1, true), Some(MavResult::MAV_RESULT_ACCEPTED));
    let amsl = home_amsl(&g, 1);
    g.command(
        1,
        MavCmd::MAV_CMD_NAV_TAKEOFF,
        [0.0, 0.0, 0.0, f32::NAN, f32::NAN, f32::NAN, amsl + 3.0],
    );
    g.wait_altitude(1, 2.9, 10.0);
    g.drain();
    let od = g
        .wait(3.0, |_, m| match m {
            MavMessage::OBSTACLE_DISTANCE(o) => Some(o.clone()),
            _ => None,
        })
        .unwrap();
    assert_eq!(od.increment, 5);
    let east = f32::from(od.distances[18]) / 100.0;
    assert!((east - 5.75).abs() < 0.1, "east bin {east} m");
    let west = od.distances[54];
    assert_eq!(west, od.max_distance + 1, "nothing to the west");
}

#[test]
fn replayed_signed_frames_are_rejected() {
    let key = [9u8; 32];
    let s = sitl(Flavour::Px4, 1, 1.0, Some(key), |_| {});
    let Endpoint::Udp { bind, .. } = s.endpoints()[0] else {
        unreachable!()
    };
    let signer =
        mavlink::SigningData::from_config(mavlink::SigningConfig::new(key, 0, true, false));
    let arm = MavMessage::COMMAND_LONG(COMMAND_LONG_DATA {
        command: MavCmd::MAV_CMD_COMPONENT_ARM_DISARM,
        param1: 1.0,
        target_system: 1,
        target_component: 1,
        ..Default::default()
    });
    let mut frame = Vec::new();
    mavlink::write_v2_msg_signed(
        &mut frame,
        MavHeader {
            system_id: 255,
            component_id: 190,
            sequence: 1,
        },
        &arm,
        Some(&signer),
    )
    .unwrap();
    let raw = UdpSocket::bind("127.0.0.1:0").unwrap();
    raw.send_to(&frame, bind).unwrap();
    std::thread::sleep(Duration::from_millis(200));
    raw.send_to(&frame, bind).unwrap();
    std::thread::sleep(Duration::from_millis(200));
    let r = &s.report()[0];
    assert!(r.armed, "the first copy armed");
    assert_eq!(r.link.replayed, 1, "{:?}", r.link);
}

#[test]
fn offboard_loss_can_land_instead_of_holding() {
    use swarmpilot_sitl::autopilot::FailsafeAction;
    let s = sitl(Flavour::Px4, 1, 2.0, None, |c| {
        c.autopilot.offboard_loss_action = FailsafeAction::Land
    });
    let g = Gcs::connect(&s.endpoints()[0], None);
    assert_eq!(g.arm(1, true), Some(MavResult::MAV_RESULT_ACCEPTED));
    let amsl = home_amsl(&g, 1);
    g.command(
        1,
        MavCmd::MAV_CMD_NAV_TAKEOFF,
        [0.0, 0.0, 0.0, f32::NAN, f32::NAN, f32::NAN, amsl + 3.0],
    );
    g.wait_altitude(1, 2.9, 10.0);
    let on = stream(g.conn.clone(), 1, [0.0, 0.0, 0.0]);
    std::thread::sleep(Duration::from_millis(300));
    assert_eq!(
        g.set_mode(1, px4::OFFBOARD.into(), 0.0),
        Some(MavResult::MAV_RESULT_ACCEPTED)
    );
    on.store(false, Ordering::Relaxed);
    assert!(g.statustext(3.0, "landing").is_some());
    assert_eq!(
        g.heartbeat_of(1).custom_mode >> 24,
        u32::from(px4::AUTO_LAND)
    );
    assert!(g.wait(15.0, |_, m| matches!(m, MavMessage::EXTENDED_SYS_STATE(e) if e.landed_state == MavLandedState::MAV_LANDED_STATE_ON_GROUND).then_some(())).is_some());
}

#[test]
fn a_signed_frame_replayed_on_a_new_connection_is_still_a_replay() {
    use std::io::Write;
    let key = [5u8; 32];
    let s = sitl(Flavour::ArduPilot, 1, 1.0, Some(key), |_| {});
    let Endpoint::TcpServer { bind } = s.endpoints()[0] else {
        unreachable!()
    };
    let signer =
        mavlink::SigningData::from_config(mavlink::SigningConfig::new(key, 0, true, false));
    let mode = MavMessage::COMMAND_LONG(COMMAND_LONG_DATA {
        command: MavCmd::MAV_CMD_DO_SET_MODE,
        param1: 1.0,
        param2: 4.0,
        target_system: 1,
        target_component: 1,
        ..Default::default()
    });
    let mut frame = Vec::new();
    mavlink::write_v2_msg_signed(
        &mut frame,
        MavHeader {
            system_id: 255,
            component_id: 190,
            sequence: 1,
        },
        &mode,
        Some(&signer),
    )
    .unwrap();
    let mut first = std::net::TcpStream::connect(bind).unwrap();
    first.write_all(&frame).unwrap();
    std::thread::sleep(Duration::from_millis(300));
    let mut second = std::net::TcpStream::connect(bind).unwrap();
    second.write_all(&frame).unwrap();
    std::thread::sleep(Duration::from_millis(300));
    let r = &s.report()[0];
    assert_eq!(r.mode, "GUIDED", "the first copy was accepted");
    assert_eq!(r.link.replayed, 1, "{:?}", r.link);
}

#[test]
fn garbage_from_a_stranger_does_not_steal_telemetry() {
    let s = sitl(Flavour::Px4, 1, 1.0, None, |_| {});
    let g = Gcs::connect(&s.endpoints()[0], None);
    g.heartbeat_of(1);
    let Endpoint::Udp { bind, .. } = s.endpoints()[0] else {
        unreachable!()
    };
    let stranger = UdpSocket::bind("127.0.0.1:0").unwrap();
    for _ in 0..5 {
        stranger
            .send_to(
                b"\xfd\x09\x00\x00\x00\x01\x01\x00\x00\x00 not mavlink",
                bind,
            )
            .unwrap();
    }
    std::thread::sleep(Duration::from_millis(200));
    g.heartbeat_of(1);
    assert!(
        g.wait(1.0, |_, m| matches!(m, MavMessage::ATTITUDE(_))
            .then_some(()))
            .is_some(),
        "telemetry still comes to the client"
    );
}

#[test]
fn px4_takeoff_commanded_while_disarmed_keeps_its_altitude_when_armed() {
    let s = sitl(Flavour::Px4, 1, 2.0, None, |_| {});
    let g = Gcs::connect(&s.endpoints()[0], None);
    let amsl = home_amsl(&g, 1);
    assert_eq!(
        g.command(
            1,
            MavCmd::MAV_CMD_NAV_TAKEOFF,
            [0.0, 0.0, 0.0, f32::NAN, f32::NAN, f32::NAN, amsl + 4.0]
        ),
        Some(MavResult::MAV_RESULT_ACCEPTED)
    );
    assert_eq!(
        g.heartbeat_of(1).custom_mode >> 24,
        u32::from(px4::AUTO_TAKEOFF)
    );
    assert_eq!(g.arm(1, true), Some(MavResult::MAV_RESULT_ACCEPTED));
    let alt = g.wait_altitude(1, 3.9, 10.0);
    assert!((alt - 4.0).abs() < 0.3, "{alt}");
}
