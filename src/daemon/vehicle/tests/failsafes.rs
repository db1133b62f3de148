//! What goes wrong: link loss and recovery, a pilot taking over, NaN telemetry, crashes,
//! stale vehicles, a bad local sample.

use super::*;

#[tokio::test(start_paused = true)]
async fn link_loss_stops_commands_and_recovery_takes_control_again() {
    let mut v = vehicle();
    let mut f = Fake::px4();
    to_flying(&mut v, &mut f).await;
    // Telemetry stops: within the telemetry timeout nothing is commanded any more...
    let mut last = Intent::Policy;
    let mut elapsed = 0;
    while last != Intent::None {
        advance(Duration::from_millis(100)).await;
        elapsed += 100;
        last = v.tick(&ctx(true));
    }
    assert!(
        elapsed <= 600,
        "still commanded {elapsed} ms after the last telemetry"
    );
    // ...and after the link timeout the link counts as lost.
    for _ in 0..6 {
        advance(Duration::from_millis(100)).await;
        v.tick(&ctx(true));
    }
    assert_eq!(v.phase, Phase::LinkLost);
    // The failsafe put it in Hold; when telemetry returns, the daemon takes control again.
    f.mode = px4::custom_mode(px4::AUTO, px4::AUTO_LOITER);
    step(&mut v, &f, true).await;
    assert_eq!(v.phase, Phase::PreStreaming);
    assert_eq!(v.recoveries, 1);
    for _ in 0..13 {
        step(&mut v, &f, true).await;
    }
    let (cmd, _) = sent_command(&mut v).unwrap();
    assert_eq!(cmd, MavCmd::MAV_CMD_DO_SET_MODE);
    ack(&mut v, cmd, MavResult::MAV_RESULT_ACCEPTED, &f.frame);
    f.mode = px4::custom_mode(px4::OFFBOARD, 0);
    assert_eq!(
        step(&mut v, &f, true).await,
        Intent::Policy,
        "armed and airborne: straight back to flying"
    );
}

#[tokio::test(start_paused = true)]
async fn a_pilot_taking_over_wins() {
    let mut v = vehicle();
    let mut f = Fake::px4();
    to_flying(&mut v, &mut f).await;
    f.mode = px4::custom_mode(px4::POSCTL, 0);
    assert_eq!(step(&mut v, &f, true).await, Intent::None);
    assert!(
        matches!(&v.phase, Phase::Aborted(w) if w.contains("left our mode")),
        "{:?}",
        v.phase
    );
}

#[tokio::test(start_paused = true)]
async fn nan_telemetry_quarantines_for_good() {
    let mut v = vehicle();
    let mut f = Fake::px4();
    to_flying(&mut v, &mut f).await;
    let bad = MavMessage::LOCAL_POSITION_NED(LOCAL_POSITION_NED_DATA {
        z: f32::NAN,
        ..Default::default()
    });
    v.on_message(&bad, Instant::now(), &f.frame);
    assert!(matches!(&v.phase, Phase::Quarantined(w) if w.contains("not finite")));
    assert_eq!(step(&mut v, &f, true).await, Intent::None);
    assert!(v.outbox.is_empty());
}

#[tokio::test(start_paused = true)]
async fn a_crash_that_disarms_it_ends_the_flight_with_the_reason() {
    let mut v = vehicle();
    let mut f = Fake::px4();
    to_flying(&mut v, &mut f).await;
    step(&mut v, &f, true).await;
    let text = swarmpilot_sitl::autopilot::drone::statustext(
        mavlink::dialects::common::MavSeverity::MAV_SEVERITY_CRITICAL,
        "Crash detected: motors off",
    );
    v.on_message(&text, Instant::now(), &f.frame);
    f.armed = false;
    assert_eq!(step(&mut v, &f, true).await, Intent::None);
    assert!(
        matches!(&v.phase, Phase::Aborted(w) if w.contains("disarmed in flight") && w.contains("Crash detected")),
        "{:?}",
        v.phase
    );
}

#[tokio::test(start_paused = true)]
async fn a_crash_during_take_off_is_noticed() {
    let (mut v, mut f) = configured().await;
    for _ in 0..40 {
        step(&mut v, &f, true).await;
        if let Some((c, _)) = sent_command(&mut v) {
            ack(&mut v, c, MavResult::MAV_RESULT_ACCEPTED, &f.frame);
            f.mode = px4::custom_mode(px4::OFFBOARD, 0);
        }
        if v.phase == Phase::TakingOff {
            break;
        }
    }
    assert_eq!(v.phase, Phase::TakingOff);
    // The first heartbeat after the arm ack already says disarmed: it crashed at once.
    assert_eq!(step(&mut v, &f, true).await, Intent::None);
    assert!(
        matches!(&v.phase, Phase::Aborted(w) if w.contains("disarmed in flight")),
        "{:?}",
        v.phase
    );
}

#[tokio::test(start_paused = true)]
async fn stale_or_lost_vehicles_are_inflated_static_obstacles() {
    use crate::daemon::config::SafetyConfig;
    let safety = SafetyConfig::default();
    let (mut v, mut f) = configured().await;
    assert_eq!(v.phase, Phase::Ready);
    assert_eq!(
        v.as_neighbour(Instant::now(), &safety),
        None,
        "on the ground it is no obstacle"
    );
    // Airborne and fresh: a moving neighbour at min_separation, not cooperative (not flying
    // under the policy).
    f.armed = true;
    f.landed = MavLandedState::MAV_LANDED_STATE_IN_AIR;
    f.pos = Vec3::new(11.0, 10.0, -3.0);
    f.telemetry(&mut v);
    let n = v.as_neighbour(Instant::now(), &safety).unwrap();
    assert_eq!(n.keep_out, safety.min_separation);
    assert!(!n.cooperative);
    assert!((n.pos - f.pos).length() < 0.05, "{}", n.pos);
    // Silent past the telemetry timeout: a static ball of the stale radius where it was.
    advance(Duration::from_secs_f32(safety.telemetry_timeout_s + 0.1)).await;
    let n = v.as_neighbour(Instant::now(), &safety).unwrap();
    assert_eq!(n.keep_out, safety.stale_radius);
    assert_eq!(n.vel, Vec3::ZERO);
    assert!((n.pos - f.pos).length() < 0.05);
    // Fresh again but its link was declared lost: still not trusted.
    v.phase = Phase::LinkLost;
    f.telemetry(&mut v);
    assert_eq!(
        v.as_neighbour(Instant::now(), &safety).unwrap().keep_out,
        safety.stale_radius
    );
    // A land detector's false "on the ground" at 3 m up, armed or not, hides nothing.
    v.phase = Phase::Flying;
    f.landed = MavLandedState::MAV_LANDED_STATE_ON_GROUND;
    f.telemetry(&mut v);
    assert!(v.as_neighbour(Instant::now(), &safety).is_some(), "armed");
    f.armed = false;
    f.telemetry(&mut v);
    assert!(v.as_neighbour(Instant::now(), &safety).is_some(), "3 m up");
    f.pos.z = -0.3;
    f.telemetry(&mut v);
    assert_eq!(v.as_neighbour(Instant::now(), &safety), None, "landed");
}

#[tokio::test(start_paused = true)]
async fn a_link_back_after_the_failsafe_landed_it_ends_landed_not_flown_again() {
    let mut v = vehicle();
    let mut f = Fake::px4();
    to_flying(&mut v, &mut f).await;
    for _ in 0..12 {
        advance(Duration::from_millis(100)).await;
        v.tick(&ctx(true));
    }
    assert_eq!(v.phase, Phase::LinkLost);
    // While the link was down the failsafe landed and disarmed it.
    f.pos.z = 0.0;
    f.armed = false;
    f.landed = MavLandedState::MAV_LANDED_STATE_ON_GROUND;
    f.mode = px4::custom_mode(px4::AUTO, px4::AUTO_LAND);
    assert_eq!(step(&mut v, &f, true).await, Intent::None);
    assert_eq!(v.phase, Phase::Landed);
    for _ in 0..20 {
        assert_eq!(step(&mut v, &f, true).await, Intent::None);
    }
    assert!(sent_command(&mut v).is_none(), "not armed again");
}

/// One bad LOCAL_POSITION_NED does not move the local frame's offset (every position
/// setpoint would follow it); a jump that the next pairs confirm (an EKF reset) does.
#[tokio::test(start_paused = true)]
async fn one_bad_local_sample_does_not_move_the_offset_an_ekf_reset_does() {
    let (mut v, f) = configured().await;
    let kept = v
        .local_offset
        .expect("configured vehicles know their offset");
    let local = |x: f32| {
        MavMessage::LOCAL_POSITION_NED(LOCAL_POSITION_NED_DATA {
            x,
            y: f.pos.y,
            z: f.pos.z,
            ..Default::default()
        })
    };
    v.on_message(&local(9000.0), Instant::now(), &f.frame);
    assert_eq!(
        v.local_offset,
        Some(kept),
        "one bad sample moved the offset"
    );
    f.telemetry(&mut v);
    assert!((v.local_offset.unwrap() - kept).length() < 0.05);
    // The EKF origin moves 30 m south: the local x reads 30 m more, pair after pair.
    let (lat, lon, alt) = f.frame.to_geodetic(f.pos);
    let global = MavMessage::GLOBAL_POSITION_INT(GLOBAL_POSITION_INT_DATA {
        lat: (lat * 1e7).round() as i32,
        lon: (lon * 1e7).round() as i32,
        alt: (alt * 1e3).round() as i32,
        ..Default::default()
    });
    // A pair takes a new sample of each kind: 5 pairs, each a new global and local, to
    // confirm.
    for k in 0..5 {
        assert!(
            (v.local_offset.unwrap() - kept).length() < 0.05,
            "sample {k}"
        );
        advance(Duration::from_millis(20)).await;
        v.on_message(&global, Instant::now(), &f.frame);
        v.on_message(&local(f.pos.x - 10.0 + 30.0), Instant::now(), &f.frame);
    }
    let moved = v.local_offset.unwrap();
    assert!(
        (moved - (kept - Vec3::new(30.0, 0.0, 0.0))).length() < 0.05,
        "offset {moved}, was {kept}"
    );
}

/// PX4's position streams at 10 Hz each keep their own phase, here 50 ms apart (more than
/// arrival alone would pair): the pairs are made by `time_boot_ms`, the older sample
/// projected by its velocity, so the offset comes out right while the vehicle moves.
#[tokio::test(start_paused = true)]
async fn position_streams_out_of_phase_pair_by_the_autopilots_clock() {
    let mut v = vehicle();
    let f = Fake::px4();
    let vel = Vec3::new(2.0, 0.0, 0.0);
    for k in 0..8u32 {
        let pos = f.pos + vel * (k as f32 * 0.05);
        let time_boot_ms = 1000 + 50 * k;
        let msg = if k % 2 == 0 {
            let (lat, lon, alt) = f.frame.to_geodetic(pos);
            MavMessage::GLOBAL_POSITION_INT(GLOBAL_POSITION_INT_DATA {
                time_boot_ms,
                lat: (lat * 1e7).round() as i32,
                lon: (lon * 1e7).round() as i32,
                alt: (alt * 1e3).round() as i32,
                vx: 200,
                ..Default::default()
            })
        } else {
            MavMessage::LOCAL_POSITION_NED(LOCAL_POSITION_NED_DATA {
                time_boot_ms,
                x: pos.x - 10.0,
                y: pos.y,
                z: pos.z,
                vx: vel.x,
                ..Default::default()
            })
        };
        v.on_message(&msg, Instant::now(), &f.frame);
        advance(Duration::from_millis(50)).await;
    }
    let off = v.local_offset.expect("pairs 50 ms apart are paired");
    assert!((off - Vec3::new(10.0, 0.0, 0.0)).length() < 0.02, "{off}");
}
