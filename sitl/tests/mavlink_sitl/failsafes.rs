//! Failsafes and take-off quirks as the autopilots have them: offboard loss, a take-off
//! commanded while disarmed, no RC, ArduPilot's GCS failsafe and GUIDED timeout, and
//! auto-disarm timers switched off.

use super::*;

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
    assert_eq!(
        g.offboard_when_streaming(1, 10.0),
        Some(MavResult::MAV_RESULT_ACCEPTED)
    );
    on.store(false, Ordering::Relaxed);
    assert!(g.statustext(10.0, "landing").is_some());
    assert_eq!(
        g.heartbeat_of(1).custom_mode >> 24,
        u32::from(px4::AUTO_LAND)
    );
    assert!(g.wait(15.0, |_, m| matches!(m, MavMessage::EXTENDED_SYS_STATE(e) if e.landed_state == MavLandedState::MAV_LANDED_STATE_ON_GROUND).then_some(())).is_some());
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

#[test]
fn px4_without_rc_degrades_to_a_descent_on_its_default_offboard_loss_action() {
    // COM_OBL_RC_ACT = 0 (Position), PX4's default: without RC the flight task cannot run.
    let s = sitl(Flavour::Px4, 1, 2.0, None, |_| {});
    let g = Gcs::connect(&s.endpoints()[0], None);
    assert_eq!(g.arm(1, true), Some(MavResult::MAV_RESULT_ACCEPTED));
    let amsl = home_amsl(&g, 1);
    g.command(
        1,
        MavCmd::MAV_CMD_NAV_TAKEOFF,
        [0.0, 0.0, 0.0, f32::NAN, f32::NAN, f32::NAN, amsl + 4.0],
    );
    g.wait_altitude(1, 3.9, 10.0);
    let on = stream(g.conn.clone(), 1, [0.0, 0.0, 0.0]);
    assert_eq!(
        g.offboard_when_streaming(1, 10.0),
        Some(MavResult::MAV_RESULT_ACCEPTED)
    );
    on.store(false, Ordering::Relaxed);
    assert!(g.statustext(10.0, "Matching flight task").is_some());
    assert_eq!(
        (g.heartbeat_of(1).custom_mode >> 16) & 0xFF,
        u32::from(px4::POSCTL)
    );
    // It sinks at 0.7 m/s (over 2 s of the autopilot's clock), to the ground.
    let a = g.global(1);
    let b = g.global_at(1, a.time_boot_ms + 2000);
    let (top, alt) = (a.relative_alt as f32 / 1e3, b.relative_alt as f32 / 1e3);
    let secs = f64::from(b.time_boot_ms - a.time_boot_ms) / 1e3;
    assert!(
        alt < top - 0.8 && alt > top - 2.2,
        "{top} m -> {alt} m in {secs} s"
    );
    assert!(g.wait(15.0, |_, m| matches!(m, MavMessage::EXTENDED_SYS_STATE(e) if e.landed_state == MavLandedState::MAV_LANDED_STATE_ON_GROUND).then_some(())).is_some());
}

#[test]
fn ardupilot_gcs_failsafe_lands_when_its_gcs_goes_silent_and_is_off_by_default() {
    for (enable, lands) in [(5u8, true), (0, false)] {
        let s = sitl(Flavour::ArduPilot, 1, 4.0, None, |c| {
            c.autopilot.gcs_failsafe = enable;
            c.autopilot.gcs_timeout = 10.0;
        });
        let g = Gcs::connect(&s.endpoints()[0], None);
        assert_eq!(
            g.set_mode(1, 4.0, 0.0),
            Some(MavResult::MAV_RESULT_ACCEPTED)
        );
        assert_eq!(g.arm(1, true), Some(MavResult::MAV_RESULT_ACCEPTED));
        g.command(
            1,
            MavCmd::MAV_CMD_NAV_TAKEOFF,
            [0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 4.0],
        );
        g.wait_altitude(1, 3.9, 10.0);
        // The GCS (sysid 255, SYSID_MYGCS's default) speaks once more, then goes silent.
        g.heartbeat();
        if lands {
            assert!(g.statustext(30.0, "GCS Failsafe").is_some());
            assert_eq!(g.heartbeat_of(1).custom_mode, 9, "LAND");
        } else {
            // No failsafe in 12 s of the autopilot's clock (FS_GCS_TIMEOUT is 10 s).
            let quiet_until = g.global(1).time_boot_ms + 12_000;
            let failsafe = g.wait(60.0, |_, m| {
                if text_of(m).is_some_and(|t| t.contains("GCS Failsafe")) {
                    return Some(true);
                }
                boot_ms_of(m).filter(|&t| t >= quiet_until).map(|_| false)
            });
            assert_eq!(failsafe, Some(false), "a GCS failsafe while it is off");
            assert_eq!(g.heartbeat_of(1).custom_mode, 4, "still GUIDED, hovering");
        }
    }
}

#[test]
fn px4_auto_disarm_timers_of_zero_or_below_never_disarm() {
    let s = sitl(Flavour::Px4, 1, 4.0, None, |_| {});
    let g = Gcs::connect(&s.endpoints()[0], None);
    // PX4 disables each timer at 0 or below; -1 is what its users set.
    assert_eq!(g.param_set(1, "COM_DISARM_PRFLT", -1.0), Some(-1.0));
    assert_eq!(g.param_set(1, "COM_DISARM_LAND", 0.0), Some(0.0));
    assert_eq!(g.arm(1, true), Some(MavResult::MAV_RESULT_ACCEPTED));
    // Past PX4's 10 s default, on the ground without a take-off.
    g.sleep_clock(1, 12_000);
    assert!(g.armed(1), "disarmed before taking off");
    let amsl = home_amsl(&g, 1);
    g.command(
        1,
        MavCmd::MAV_CMD_NAV_TAKEOFF,
        [0.0, 0.0, 0.0, f32::NAN, f32::NAN, f32::NAN, amsl + 2.0],
    );
    g.wait_altitude(1, 1.9, 20.0);
    assert_eq!(
        g.command(1, MavCmd::MAV_CMD_NAV_LAND, [0.0; 7]),
        Some(MavResult::MAV_RESULT_ACCEPTED)
    );
    let landed = g.wait(30.0, |_, m| match m {
        MavMessage::EXTENDED_SYS_STATE(e)
            if e.landed_state == MavLandedState::MAV_LANDED_STATE_ON_GROUND =>
        {
            Some(())
        }
        _ => None,
    });
    assert!(landed.is_some(), "landed");
    // Past the 2 s default after landing.
    g.sleep_clock(1, 5_000);
    assert!(g.armed(1), "disarmed after landing");
}

#[test]
fn ardupilot_disarm_delay_of_zero_keeps_it_armed_on_the_ground() {
    let s = sitl(Flavour::ArduPilot, 1, 4.0, None, |_| {});
    let g = Gcs::connect(&s.endpoints()[0], None);
    // DISARM_DELAY is ArduCopter's one timer, before a take-off and after a landing alike.
    assert_eq!(g.param_set(1, "DISARM_DELAY", 0.0), Some(0.0));
    assert_eq!(
        g.set_mode(1, 4.0, 0.0),
        Some(MavResult::MAV_RESULT_ACCEPTED)
    );
    assert_eq!(g.arm(1, true), Some(MavResult::MAV_RESULT_ACCEPTED));
    g.sleep_clock(1, 12_000);
    assert!(g.armed(1), "disarmed on the ground with DISARM_DELAY 0");
    // A delay again: it applies before a take-off too.
    assert_eq!(g.param_set(1, "DISARM_DELAY", 2.0), Some(2.0));
    g.sleep_clock(1, 4_000);
    assert!(!g.armed(1), "DISARM_DELAY 2 left it armed on the ground");
}

#[test]
fn ardupilot_guided_timeout_keeps_a_position_target_and_drops_its_velocity() {
    use swarmpilot_sitl::autopilot::protocol::mask;
    let s = sitl(Flavour::ArduPilot, 1, 2.0, None, |c| {
        c.autopilot.guided_timeout = 1.0
    });
    let g = Gcs::connect(&s.endpoints()[0], None);
    assert_eq!(
        g.set_mode(1, 4.0, 0.0),
        Some(MavResult::MAV_RESULT_ACCEPTED)
    );
    assert_eq!(g.arm(1, true), Some(MavResult::MAV_RESULT_ACCEPTED));
    g.command(
        1,
        MavCmd::MAV_CMD_NAV_TAKEOFF,
        [0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 4.0],
    );
    g.wait_altitude(1, 3.9, 10.0);
    // One position 6 m north with a 1 m/s feed-forward north, then silence.
    g.send(&MavMessage::SET_POSITION_TARGET_LOCAL_NED(
        SET_POSITION_TARGET_LOCAL_NED_DATA {
            x: 6.0,
            z: -4.0,
            vx: 1.0,
            type_mask: PositionTargetTypemask::from_bits_truncate(mask::POSITION_VELOCITY),
            target_system: 1,
            target_component: 1,
            coordinate_frame: MavFrame::MAV_FRAME_LOCAL_NED,
            ..Default::default()
        },
    ));
    let target = |bits: u16| {
        g.wait(10.0, |_, m| match m {
            MavMessage::POSITION_TARGET_LOCAL_NED(p) if p.type_mask.bits() == bits => {
                Some(p.clone())
            }
            _ => None,
        })
    };
    let fed = target(mask::POSITION_VELOCITY).expect("the pos+vel target in force");
    assert_eq!((fed.x, fed.vx), (6.0, 1.0));
    // After GUID_TIMEOUT: the same position, no velocity.
    let kept = target(mask::POSITION_ONLY).expect("a position target after the timeout");
    assert_eq!((kept.x, kept.y, kept.z, kept.vx), (6.0, 0.0, -4.0, 0.0));
    let at = g.local_when(1, 20.0, |l| {
        (l.x - 6.0).abs() < 0.3 && l.vx.abs() < 0.1 && (l.z + 4.0).abs() < 0.3
    });
    assert!(
        (at.x - 6.0).abs() < 0.3 && at.vx.abs() < 0.1,
        "holds the position: {at:?}"
    );
    assert_eq!(g.heartbeat_of(1).custom_mode, 4, "still GUIDED");
}
