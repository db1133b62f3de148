//! Flights: identity and modes, streams, arming, take-off, offboard and guided control,
//! landing, several drones.

use super::*;

#[test]
fn heartbeat_identity_and_px4_mode_encoding() {
    let s = sitl(Flavour::Px4, 2, 1.0, None, |_| {});
    // One client per drone for the whole test: PX4 keeps its first sender as partner.
    let gcs: Vec<Gcs> = s
        .endpoints()
        .iter()
        .map(|ep| Gcs::connect(ep, None))
        .collect();
    for (i, g) in gcs.iter().enumerate() {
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
    let (a, b) = (gcs[0].global(1), gcs[1].global(2));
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
    // Rates per second of the autopilot's own clock (time_boot_ms of the timestamped
    // streams), not of the wall clock: on a loaded machine the two part. Counts `id` over
    // `secs` of that clock, however long the wall clock takes to get there.
    let count = |id: u32, secs: f64| {
        g.drain();
        let span_ms = (secs * 1e3) as u32;
        let (mut n, mut first) = (0, None::<u32>);
        let span = g.wait(10.0 * secs + 10.0, |_, m| {
            let t = boot_ms_of(m);
            // The window opens at the first stamped message heard.
            first = first.or(t);
            let t0 = first?;
            if mavlink::Message::message_id(m) == id {
                n += 1;
            }
            t.filter(|&t| t >= t0 + span_ms)
                .map(|t| f64::from(t - t0) / 1e3)
        });
        let span = span.unwrap_or_else(|| panic!("the autopilot's clock did not move {secs} s"));
        n as f64 / span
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
    // No message has a NaN id; an interval of 1e-30 us runs at the 200 Hz ceiling (5 ms).
    let interval = |id: f32, us: f32| {
        let p = [id, us, 0.0, 0.0, 0.0, 0.0, 0.0];
        g.command(1, MavCmd::MAV_CMD_SET_MESSAGE_INTERVAL, p)
    };
    assert_eq!(interval(f32::NAN, 1e5), Some(MavResult::MAV_RESULT_FAILED));
    assert_eq!(interval(30.0, 1e-30), Some(MavResult::MAV_RESULT_ACCEPTED));
    // Deprecated for REQUEST_MESSAGE, but what ground stations still send (and PX4 answers).
    #[allow(deprecated)]
    let get = MavCmd::MAV_CMD_GET_MESSAGE_INTERVAL;
    g.send(&MavMessage::COMMAND_LONG(COMMAND_LONG_DATA {
        param1: 30.0,
        command: get,
        target_system: 1,
        target_component: 1,
        ..Default::default()
    }));
    let got = g.wait(10.0, |_, m| match m {
        MavMessage::MESSAGE_INTERVAL(r) if r.message_id == 30 => Some(r.interval_us),
        _ => None,
    });
    assert_eq!(got, Some(5000));
    assert_eq!(interval(30.0, -1.0), Some(MavResult::MAV_RESULT_ACCEPTED));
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
        .wait(10.0, {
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
    use swarmpilot_sitl::autopilot::FailsafeAction;
    let s = sitl(Flavour::Px4, 1, 2.0, None, |c| {
        c.autopilot.offboard_loss_action = FailsafeAction::Hold
    });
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
    assert!(g.statustext(10.0, "Arming denied").is_some());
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
    // A target below the ground would be "reached" where it stands: refused.
    assert_eq!(
        g.command(
            1,
            MavCmd::MAV_CMD_NAV_TAKEOFF,
            [0.0, 0.0, 0.0, f32::NAN, f32::NAN, f32::NAN, -1e30]
        ),
        Some(MavResult::MAV_RESULT_DENIED)
    );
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
    assert!(g.wait(10.0, |_, m| matches!(m, MavMessage::HEARTBEAT(h) if (h.custom_mode >> 24) == u32::from(px4::AUTO_LOITER)).then_some(())).is_some(), "holds after takeoff");
    // Airborne, OFFBOARD without a setpoint stream is refused.
    assert_eq!(
        g.set_mode(1, px4::OFFBOARD.into(), 0.0),
        Some(MavResult::MAV_RESULT_TEMPORARILY_REJECTED)
    );
    // Stream 2 m/s north, then switch: the drone flies north (for 4 s of its clock).
    let x0 = g.local(1).x;
    let on = stream(g.conn.clone(), 1, [2.0, 0.0, 0.0]);
    assert_eq!(
        g.offboard_when_streaming(1, 10.0),
        Some(MavResult::MAV_RESULT_ACCEPTED)
    );
    let switched = g.local(1).time_boot_ms;
    let l = g.local_at(1, switched + 4000);
    assert!(
        l.x - x0 > 4.0 && (l.vx - 2.0).abs() < 0.4,
        "flew north: dx {} vx {}",
        l.x - x0,
        l.vx
    );
    // The setpoint in force is echoed.
    let echoed = g.wait(10.0, |_, m| match m {
        MavMessage::POSITION_TARGET_LOCAL_NED(p) => Some(p.vx),
        _ => None,
    });
    assert_eq!(echoed, Some(2.0));
    // Stop streaming: after COM_OF_LOSS_T the failsafe holds and says so.
    on.store(false, Ordering::Relaxed);
    assert!(g.statustext(10.0, "Failsafe").is_some());
    let hb = g.heartbeat_of(1);
    assert_eq!((hb.custom_mode >> 16) & 0xff, u32::from(px4::AUTO));
    assert_eq!(hb.custom_mode >> 24, u32::from(px4::AUTO_LOITER));
    let v = g.local(1);
    let held = g.local_at(1, v.time_boot_ms + 3000);
    assert!(
        held.vx.abs() < 0.3 && v.x > x0,
        "holding position 3 s later: {held:?}"
    );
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
    assert!(g.statustext(10.0, "auto disarm").is_some());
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
    // A command for drone 2 sent to drone 1's endpoint is not drone 1's to execute: PX4
    // answers it FAILED from its own sysid (a sender matching acks by system ignores it).
    gs[0].drain();
    gs[0].send(&MavMessage::COMMAND_LONG(COMMAND_LONG_DATA {
        command: MavCmd::MAV_CMD_NAV_LAND,
        target_system: 2,
        target_component: 1,
        ..Default::default()
    }));
    let ack = gs[0].wait(5.0, |h, m| match m {
        MavMessage::COMMAND_ACK(a) => Some((h.system_id, a.result)),
        _ => None,
    });
    assert_eq!(ack, Some((1, MavResult::MAV_RESULT_FAILED)));
    let r = report_when(&s, 10.0, |r| r[0].counters.foreign >= 1);
    assert!(r[0].counters.foreign >= 1, "{:?}", r[0].counters);
    assert!(r.iter().take(2).all(|d| d.mode != "AUTO.LAND"), "{r:?}");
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
    // Takeoff outside GUIDED is refused: FAILED, as do_user_takeoff declining is answered.
    assert_eq!(
        g.command(
            1,
            MavCmd::MAV_CMD_NAV_TAKEOFF,
            [0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 4.0]
        ),
        Some(MavResult::MAV_RESULT_FAILED)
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
    let l = g.local_when(1, 10.0, |l| l.vy > 0.5);
    assert!(l.vy > 0.5, "moved: {l:?}");
    assert!(g.statustext(10.0, "timed out").is_some());
    let t = g.local(1).time_boot_ms;
    let l = g.local_at(1, t + 3000);
    assert!(
        l.vy.abs() < 0.3 && l.y > 0.5,
        "stopped 3 s after the timeout: {l:?}"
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
