//! Setpoints beyond plain velocity: PX4's per-axis reading (velocity with a held
//! altitude, acceleration alone, an axis left without a target), ArduPilot's groups, and
//! position targets from COMMAND_INT against the geodetic frame, flown over UDP and TCP.

use super::*;

/// yaw and yaw rate ignored.
const YAW: u16 = 0b1100_0000_0000;
/// Acceleration ignored.
const NO_ACC: u16 = 0b1_1100_0000;

/// A LOCAL_NED setpoint to `sysid` with `mask` and position, velocity, acceleration.
fn setpoint(sysid: u8, mask: u16, p: [f32; 3], v: [f32; 3], a: [f32; 3]) -> MavMessage {
    MavMessage::SET_POSITION_TARGET_LOCAL_NED(SET_POSITION_TARGET_LOCAL_NED_DATA {
        x: p[0],
        y: p[1],
        z: p[2],
        vx: v[0],
        vy: v[1],
        vz: v[2],
        afx: a[0],
        afy: a[1],
        afz: a[2],
        type_mask: PositionTargetTypemask::from_bits_truncate(mask),
        target_system: sysid,
        target_component: 1,
        coordinate_frame: MavFrame::MAV_FRAME_LOCAL_NED,
        ..Default::default()
    })
}

/// The autopilot's clock (ms) at its latest LOCAL_POSITION_NED.
fn clock(g: &Gcs) -> u32 {
    g.local(1).time_boot_ms
}

#[test]
fn px4_flies_each_axis_its_mask_keeps() {
    let s = sitl(Flavour::Px4, 1, 2.0, None, |_| {});
    let g = Gcs::connect(&s.endpoints()[0], None);
    assert_eq!(g.arm(1, true), Some(MavResult::MAV_RESULT_ACCEPTED));
    let amsl = home_amsl(&g, 1);
    let takeoff = [0.0, 0.0, 0.0, f32::NAN, f32::NAN, f32::NAN, amsl + 5.0];
    assert_eq!(
        g.command(1, MavCmd::MAV_CMD_NAV_TAKEOFF, takeoff),
        Some(MavResult::MAV_RESULT_ACCEPTED)
    );
    g.wait_altitude(1, 4.9, 10.0);
    // North at 2 m/s in x and y, 8 m up by position in z.
    let mixed = 0b11 | 0b10_0000 | NO_ACC | YAW;
    let msg = Arc::new(Mutex::new(setpoint(
        1,
        mixed,
        [0.0, 0.0, -8.0],
        [2.0, 0.0, 0.0],
        [0.0; 3],
    )));
    let on = stream_of(g.conn.clone(), msg.clone());
    assert_eq!(
        g.offboard_when_streaming(1, 10.0),
        Some(MavResult::MAV_RESULT_ACCEPTED)
    );
    let l = g.local_at(1, clock(&g) + 5000);
    assert!(
        (l.vx - 2.0).abs() < 0.3 && (l.z + 8.0).abs() < 0.5,
        "north at 8 m: {l:?}"
    );
    let echoed = g.wait(10.0, |_, m| match m {
        MavMessage::POSITION_TARGET_LOCAL_NED(p) => Some((p.type_mask.bits(), p.vx, p.z)),
        _ => None,
    });
    assert_eq!(
        echoed,
        Some((mixed, 2.0, -8.0)),
        "the target echoed as taken"
    );
    // Acceleration alone: -1 m/s^2 north slows it, then flies it south.
    *msg.lock().unwrap() = setpoint(1, 0b11_1111 | YAW, [0.0; 3], [0.0; 3], [-1.0, 0.0, 0.0]);
    let t = clock(&g);
    let l = g.local_at(1, t + 2000);
    assert!(l.vx < 0.8, "slowed by the acceleration: {l:?}");
    let l = g.local_at(1, t + 3500);
    assert!(l.vx < -0.4, "an acceleration, not a stop: {l:?}");
    // An acceleration no multirotor flies is refused, as a speed past 30 m/s is.
    let absurd = s.report()[0].counters.absurd_setpoints;
    g.send(&setpoint(
        1,
        0b11_1111 | YAW,
        [0.0; 3],
        [0.0; 3],
        [1e20, 0.0, 0.0],
    ));
    let r = report_when(&s, 10.0, |r| r[0].counters.absurd_setpoints > absurd);
    assert!(
        r[0].counters.absurd_setpoints > absurd,
        "{:?}",
        r[0].counters
    );
    // x without y: the position controller cannot fly it and stops the drone.
    let before = s.report()[0].counters.unsupported_setpoints;
    *msg.lock().unwrap() = setpoint(
        1,
        0b11_0111 | NO_ACC | YAW,
        [0.0; 3],
        [2.0, 0.0, 0.0],
        [0.0; 3],
    );
    let l = g.local_at(1, clock(&g) + 2500);
    let speed = (l.vx * l.vx + l.vy * l.vy + l.vz * l.vz).sqrt();
    assert!(speed < 0.3, "stopped: {l:?}");
    assert!(s.report()[0].counters.unsupported_setpoints > before);
    on.store(false, Ordering::Relaxed);
}

#[test]
#[allow(deprecated)]
fn ardupilot_takes_groups_whole_and_stops_on_a_partial_one() {
    let s = sitl(Flavour::ArduPilot, 1, 2.0, None, |c| {
        c.autopilot.guided_timeout = 60.0
    });
    let g = Gcs::connect(&s.endpoints()[0], None);
    assert_eq!(
        g.set_mode(1, 4.0, 0.0),
        Some(MavResult::MAV_RESULT_ACCEPTED)
    );
    assert_eq!(g.arm(1, true), Some(MavResult::MAV_RESULT_ACCEPTED));
    assert_eq!(
        g.command(
            1,
            MavCmd::MAV_CMD_NAV_TAKEOFF,
            [0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 4.0]
        ),
        Some(MavResult::MAV_RESULT_ACCEPTED)
    );
    g.wait_altitude(1, 3.9, 10.0);
    // Acceleration alone: 1 m/s^2 east.
    let msg = Arc::new(Mutex::new(setpoint(
        1,
        0b11_1111 | YAW,
        [0.0; 3],
        [0.0; 3],
        [0.0, 1.0, 0.0],
    )));
    let on = stream_of(g.conn.clone(), msg.clone());
    let l = g.local_at(1, clock(&g) + 2500);
    assert!(l.vy > 1.0, "accelerated east: {l:?}");
    // A body frame's offset is turned by the heading the drone has (0: north), not by the
    // relative yaw the same message asks for.
    let mut body = setpoint(
        1,
        0b1_1111_1000 | 1 << 11,
        [10.0, 0.0, 0.0],
        [0.0; 3],
        [0.0; 3],
    );
    if let MavMessage::SET_POSITION_TARGET_LOCAL_NED(d) = &mut body {
        d.coordinate_frame = MavFrame::MAV_FRAME_BODY_OFFSET_NED;
        d.yaw = std::f32::consts::FRAC_PI_2;
    }
    on.store(false, Ordering::Relaxed);
    let here = g.local(1);
    g.send(&body);
    let target = g.wait(10.0, |_, m| match m {
        MavMessage::POSITION_TARGET_LOCAL_NED(p) if p.type_mask.bits() & 0b111 == 0 => {
            Some((p.x - here.x, p.y - here.y))
        }
        _ => None,
    });
    let (dx, dy) = target.expect("a position target echoed");
    assert!(
        (dx - 10.0).abs() < 1.5 && dy.abs() < 1.5,
        "10 m north of it: {dx} {dy}"
    );
    let on = stream_of(g.conn.clone(), msg.clone());
    // A velocity with vz ignored is no velocity to ArduPilot, and nothing else is left.
    *msg.lock().unwrap() = setpoint(
        1,
        0b111 | 0b10_0000 | NO_ACC | YAW,
        [0.0; 3],
        [0.0, 2.0, 0.0],
        [0.0; 3],
    );
    let l = g.local_at(1, clock(&g) + 3000);
    assert!(l.vy.abs() < 0.3, "stopped, long before GUID_TIMEOUT: {l:?}");
    assert!(s.report()[0].counters.unsupported_setpoints > 0);
    assert_eq!(g.heartbeat_of(1).custom_mode, 4, "still GUIDED");
    on.store(false, Ordering::Relaxed);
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
            // Paces the sender (25 Hz); nothing is read here.
            std::thread::sleep(Duration::from_millis(40));
        }
    });
    assert_eq!(
        g.offboard_when_streaming(1, 10.0),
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
