//! Failsafes and take-off quirks as the autopilots have them: offboard loss, a take-off
//! commanded while disarmed, no RC, ArduPilot's GCS failsafe.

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
