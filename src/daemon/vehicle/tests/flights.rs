//! A vehicle's flight from connecting to landed: take-off, arrival, a refused arm, the
//! shutdown, clearing a tight spot.

use super::*;

#[tokio::test(start_paused = true)]
async fn a_take_off_that_never_climbs_is_given_up_and_landed() {
    let mut v = vehicle();
    let mut f = Fake::px4();
    to_taking_off(&mut v, &mut f).await;
    f.pos.z = -1.0;
    let steps = (TAKEOFF_TIMEOUT.as_millis() / 100) as usize;
    for _ in 0..steps - 2 {
        step(&mut v, &f, true).await;
    }
    assert_eq!(v.phase, Phase::TakingOff, "not before the timeout");
    for _ in 0..3 {
        step(&mut v, &f, true).await;
    }
    let Phase::Aborted(why) = &v.phase else {
        panic!("{:?}", v.phase)
    };
    assert!(why.contains("take-off not done after 45 s"), "{why}");
    let (cmd, _) = sent_command(&mut v).expect("told to land");
    assert_eq!(cmd, MavCmd::MAV_CMD_NAV_LAND);
    // Unanswered, the land command is sent again though the vehicle is done.
    advance(Duration::from_secs(2)).await;
    f.telemetry(&mut v);
    assert_eq!(v.tick(&ctx(true)), Intent::None);
    assert_eq!(
        sent_command(&mut v).map(|c| c.0),
        Some(MavCmd::MAV_CMD_NAV_LAND)
    );
}

#[tokio::test(start_paused = true)]
async fn on_arrival_hold_keeps_it_at_the_goal_and_never_lands() {
    let mut v = vehicle();
    let mut f = Fake::px4();
    to_flying(&mut v, &mut f).await;
    while f.pos.distance(v.cfg.goal) > 2.0 {
        f.pos += (v.cfg.goal - f.pos).clamp_length_max(0.5);
        step(&mut v, &f, true).await;
    }
    f.pos = v.cfg.goal;
    let hold = Ctx {
        on_arrival: OnArrival::Hold,
        ..ctx(true)
    };
    advance(Duration::from_millis(100)).await;
    f.telemetry(&mut v);
    v.tick(&hold);
    assert_eq!(v.phase, Phase::Arrived);
    for _ in 0..300 {
        advance(Duration::from_millis(100)).await;
        f.telemetry(&mut v);
        let i = v.tick(&Ctx {
            now: Instant::now(),
            ..hold
        });
        assert_eq!(i, Intent::Hold(v.cfg.goal));
    }
    assert_eq!(v.phase, Phase::Arrived, "30 s on, still holding");
    assert!(sent_command(&mut v).is_none(), "no land command");
}

#[tokio::test(start_paused = true)]
async fn px4_from_connecting_to_landed() {
    let mut v = vehicle();
    let mut f = Fake::px4();
    to_flying(&mut v, &mut f).await;
    // Fly to the goal (5 m/s), then hold there, then land.
    let goal = v.cfg.goal + Vec3::new(0.5, 0.0, 0.0);
    while f.pos.distance(goal) > 0.5 {
        f.pos += (goal - f.pos).clamp_length_max(0.5);
        step(&mut v, &f, true).await;
    }
    f.pos = goal;
    let i = step(&mut v, &f, true).await;
    assert_eq!(v.phase, Phase::Arrived);
    assert_eq!(i, Intent::Hold(v.cfg.goal));
    for _ in 0..21 {
        step(&mut v, &f, true).await;
    }
    assert_eq!(v.phase, Phase::Landing);
    let (cmd, _) = sent_command(&mut v).unwrap();
    assert_eq!(cmd, MavCmd::MAV_CMD_NAV_LAND);
    ack(&mut v, cmd, MavResult::MAV_RESULT_ACCEPTED, &f.frame);
    f.mode = px4::custom_mode(px4::AUTO, px4::AUTO_LAND);
    assert_eq!(
        step(&mut v, &f, true).await,
        Intent::None,
        "no setpoints while the autopilot lands"
    );
    f.landed = MavLandedState::MAV_LANDED_STATE_ON_GROUND;
    f.armed = false;
    step(&mut v, &f, true).await;
    assert_eq!(v.phase, Phase::Landed);
    let names: Vec<&str> = v.transitions.iter().map(|t| t.to).collect();
    assert_eq!(
        names,
        [
            "configuring streams",
            "ready",
            "pre-streaming",
            "entering control",
            "arming",
            "taking off",
            "flying",
            "arrived",
            "landing",
            "landed"
        ]
    );
}

/// Flies a flying PX4 vehicle in OFFBOARD to its goal; it is then landing, its NAV_LAND
/// sent.
async fn to_landing(v: &mut Vehicle, f: &mut Fake) {
    f.mode = px4::custom_mode(px4::OFFBOARD, 0);
    while f.pos.distance(v.cfg.goal) > 0.5 {
        f.pos += (v.cfg.goal - f.pos).clamp_length_max(0.5);
        step(v, f, true).await;
    }
    while v.phase != Phase::Landing {
        step(v, f, true).await;
    }
}

#[tokio::test(start_paused = true)]
async fn take_off_tries_do_not_count_against_the_landing() {
    let mut v = vehicle();
    let mut f = Fake::px4();
    to_taking_off(&mut v, &mut f).await;
    // As an ArduPilot take-off refused four times and then accepted leaves it.
    v.attempts = ATTEMPTS - 1;
    f.landed = MavLandedState::MAV_LANDED_STATE_IN_AIR;
    f.pos.z = -4.6;
    step(&mut v, &f, true).await;
    assert_eq!(v.phase, Phase::Flying);
    to_landing(&mut v, &mut f).await;
    let (cmd, _) = sent_command(&mut v).unwrap();
    ack(
        &mut v,
        cmd,
        MavResult::MAV_RESULT_TEMPORARILY_REJECTED,
        &f.frame,
    );
    step(&mut v, &f, true).await;
    assert_eq!(v.phase, Phase::Landing, "one refusal of five: retried");
}

#[tokio::test(start_paused = true)]
async fn a_landing_refused_to_the_end_hands_the_vehicle_to_its_failsafe() {
    let mut v = vehicle();
    let mut f = Fake::px4();
    to_flying(&mut v, &mut f).await;
    to_landing(&mut v, &mut f).await;
    for _ in 0..400 {
        if let Some((c, _)) = sent_command(&mut v) {
            assert_eq!(c, MavCmd::MAV_CMD_NAV_LAND);
            ack(&mut v, c, MavResult::MAV_RESULT_DENIED, &f.frame);
        }
        assert!(v.in_charge(), "ours while it retries ({:?})", v.phase);
        step(&mut v, &f, true).await;
        if v.phase.is_final() {
            break;
        }
    }
    assert!(
        matches!(&v.phase, Phase::Aborted(w) if w.contains("NAV_LAND")),
        "{:?}",
        v.phase
    );
    assert!(
        !v.in_charge(),
        "airborne in OFFBOARD and given up: no heartbeat"
    );
    // Once its failsafe (or anyone) takes it out of our mode, the heartbeat is back.
    f.mode = px4::custom_mode(px4::AUTO, px4::AUTO_LAND);
    step(&mut v, &f, true).await;
    assert!(v.in_charge());
}

#[tokio::test(start_paused = true)]
async fn refused_arming_is_retried_then_aborts_with_the_reason() {
    let (mut v, mut f) = configured().await;
    step(&mut v, &f, false).await;
    assert_eq!(v.phase, Phase::Ready);
    let mut refusals = 0;
    for _ in 0..400 {
        step(&mut v, &f, true).await;
        if let Some((c, _)) = sent_command(&mut v) {
            let r = if c == MavCmd::MAV_CMD_COMPONENT_ARM_DISARM {
                refusals += 1;
                MavResult::MAV_RESULT_TEMPORARILY_REJECTED
            } else {
                f.mode = px4::custom_mode(px4::OFFBOARD, 0);
                MavResult::MAV_RESULT_ACCEPTED
            };
            ack(&mut v, c, r, &f.frame);
        }
        if v.phase.is_final() {
            break;
        }
    }
    assert_eq!(refusals, ATTEMPTS);
    let Phase::Aborted(why) = &v.phase else {
        panic!("{:?}", v.phase)
    };
    assert!(
        why.contains("COMPONENT_ARM_DISARM") && why.contains("TEMPORARILY_REJECTED"),
        "{why}"
    );
}

#[tokio::test(start_paused = true)]
async fn shutdown_holds_then_lands() {
    let mut v = vehicle();
    let mut f = Fake::px4();
    to_flying(&mut v, &mut f).await;
    let mut c = ctx(true);
    advance(Duration::from_millis(100)).await;
    f.telemetry(&mut v);
    c.now = Instant::now();
    c.shutdown = true;
    v.tick(&c);
    assert_eq!(v.phase, Phase::Holding);
    let (cmd, p) = sent_command(&mut v).unwrap();
    assert_eq!(
        (cmd, p[1], p[2]),
        (
            MavCmd::MAV_CMD_DO_SET_MODE,
            f32::from(px4::AUTO),
            f32::from(px4::AUTO_LOITER)
        )
    );
    ack(&mut v, cmd, MavResult::MAV_RESULT_ACCEPTED, &f.frame);
    f.mode = px4::custom_mode(px4::AUTO, px4::AUTO_LOITER);
    advance(Duration::from_millis(100)).await;
    f.telemetry(&mut v);
    c.now = Instant::now();
    v.tick(&c);
    assert_eq!(v.phase, Phase::Landing);
    assert_eq!(sent_command(&mut v).unwrap().0, MavCmd::MAV_CMD_NAV_LAND);
}

/// Steps 100 ms on the way out: telemetry, then a shutdown tick.
async fn step_out(v: &mut Vehicle, f: &Fake) -> Intent {
    advance(Duration::from_millis(100)).await;
    f.telemetry(v);
    let mut c = ctx(true);
    c.shutdown = true;
    v.tick(&c)
}

fn near(a: Intent, b: Vec3) -> bool {
    matches!(a, Intent::Goto(p) if p.distance(b) < 1e-4)
}

#[tokio::test(start_paused = true)]
async fn a_tight_spot_is_cleared_under_our_control_before_the_autopilot_lands_it() {
    let mut v = vehicle();
    let mut f = Fake::px4();
    to_flying(&mut v, &mut f).await;
    assert!(v.wants_landing_plan());
    let (a, b) = (
        f.pos + Vec3::new(2.0, 0.0, 0.0),
        f.pos + Vec3::new(2.0, 3.0, 0.0),
    );
    v.set_landing_route(vec![a, b]);
    assert!(!v.wants_landing_plan(), "planned once");
    assert!(near(step_out(&mut v, &f).await, a));
    assert_eq!(v.phase, Phase::Clearing);
    assert!(
        sent_command(&mut v).is_none(),
        "still ours: no mode change yet"
    );
    // Half way: still heading for the first waypoint.
    f.pos += Vec3::new(1.0, 0.0, 0.0);
    assert!(near(step_out(&mut v, &f).await, a));
    f.pos = a;
    assert!(
        near(step_out(&mut v, &f).await, b),
        "on to the next waypoint"
    );
    assert_eq!(v.landing_route().len(), 1);
    f.pos = b + Vec3::new(0.1, 0.0, 0.0);
    assert_eq!(step_out(&mut v, &f).await, Intent::None);
    assert_eq!(v.phase, Phase::Holding);
    let (cmd, p) = sent_command(&mut v).unwrap();
    assert_eq!(
        (cmd, p[2]),
        (MavCmd::MAV_CMD_DO_SET_MODE, f32::from(px4::AUTO_LOITER))
    );
}

/// A flying vehicle, stopped, clearing to a spot 8 m north of it.
async fn clearing_8_m() -> (Vehicle, Fake) {
    let mut v = vehicle();
    let mut f = Fake::px4();
    to_flying(&mut v, &mut f).await;
    v.set_landing_route(vec![f.pos + Vec3::new(8.0, 0.0, 0.0)]);
    step_out(&mut v, &f).await;
    assert_eq!(v.phase, Phase::Clearing);
    (v, f)
}

#[tokio::test(start_paused = true)]
async fn a_clear_spot_holds_at_once_and_clearing_gives_up_in_time() {
    let mut v = vehicle();
    let mut f = Fake::px4();
    to_flying(&mut v, &mut f).await;
    v.set_landing_route(Vec::new());
    step_out(&mut v, &f).await;
    assert_eq!(v.phase, Phase::Holding, "room to land where it is");

    let (mut v, f) = clearing_8_m().await;
    // Stuck (the shield or a wall holds it): after the timeout it lands where it is.
    let ticks = (CLEARING_TIMEOUT.as_millis() / 100) as usize;
    for _ in 0..ticks - 2 {
        step_out(&mut v, &f).await;
    }
    assert_eq!(v.phase, Phase::Clearing);
    for _ in 0..4 {
        step_out(&mut v, &f).await;
    }
    assert_eq!(v.phase, Phase::Holding);
    assert!(
        v.transitions
            .iter()
            .any(|t| t.from == "clearing" && t.why.contains("timed out"))
    );
}

#[tokio::test(start_paused = true)]
async fn a_pilot_taking_over_while_clearing_wins() {
    let (mut v, mut f) = clearing_8_m().await;
    f.mode = px4::custom_mode(px4::POSCTL, 0);
    assert_eq!(step_out(&mut v, &f).await, Intent::None);
    assert!(matches!(&v.phase, Phase::Aborted(w) if w.contains("left our mode")));
    assert!(
        sent_command(&mut v).is_none(),
        "no hold or land over the pilot"
    );
}
