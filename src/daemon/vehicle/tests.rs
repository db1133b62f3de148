//! State machine tests on paused tokio time: a scripted autopilot answers, the clock is
//! advanced by hand, and every transition is checked.

use mavlink::dialects::common::{
    COMMAND_ACK_DATA, EXTENDED_SYS_STATE_DATA, GLOBAL_POSITION_INT_DATA, HEARTBEAT_DATA,
    LOCAL_POSITION_NED_DATA, MavAutopilot, MavCmd, MavLandedState, MavMessage, MavModeFlag,
    MavResult,
};
use swarmpilot_sitl::Vec3;
use swarmpilot_sitl::autopilot::flavour::px4;
use swarmpilot_sitl::scene::GeoOrigin;
use tokio::time::{Duration, Instant, advance};

use super::*;
use crate::daemon::config::{OnArrival, VehicleConfig};
use crate::daemon::endpoint::Endpoint;
use crate::daemon::frame::GeoFrame;

struct Fake {
    frame: GeoFrame,
    pos: Vec3,
    armed: bool,
    mode: u32,
    landed: MavLandedState,
    autopilot: MavAutopilot,
}

impl Fake {
    fn px4() -> Self {
        Self {
            frame: GeoFrame::new(GeoOrigin::default()),
            pos: Vec3::new(10.0, 10.0, 0.0),
            armed: false,
            mode: px4::custom_mode(px4::POSCTL, 0),
            landed: MavLandedState::MAV_LANDED_STATE_ON_GROUND,
            autopilot: MavAutopilot::MAV_AUTOPILOT_PX4,
        }
    }

    /// One round of telemetry into the vehicle.
    fn telemetry(&self, v: &mut Vehicle) {
        let now = Instant::now();
        let (lat, lon, alt) = self.frame.to_geodetic(self.pos);
        let base = if self.armed {
            MavModeFlag::MAV_MODE_FLAG_SAFETY_ARMED | MavModeFlag::MAV_MODE_FLAG_CUSTOM_MODE_ENABLED
        } else {
            MavModeFlag::MAV_MODE_FLAG_CUSTOM_MODE_ENABLED
        };
        for m in [
            MavMessage::HEARTBEAT(HEARTBEAT_DATA {
                custom_mode: self.mode,
                autopilot: self.autopilot,
                base_mode: base,
                ..Default::default()
            }),
            MavMessage::GLOBAL_POSITION_INT(GLOBAL_POSITION_INT_DATA {
                lat: (lat * 1e7).round() as i32,
                lon: (lon * 1e7).round() as i32,
                alt: (alt * 1e3).round() as i32,
                ..Default::default()
            }),
            // The EKF origin is 10 m north of the shared origin.
            MavMessage::LOCAL_POSITION_NED(LOCAL_POSITION_NED_DATA {
                x: self.pos.x - 10.0,
                y: self.pos.y,
                z: self.pos.z,
                ..Default::default()
            }),
            MavMessage::EXTENDED_SYS_STATE(EXTENDED_SYS_STATE_DATA {
                landed_state: self.landed,
                ..Default::default()
            }),
        ] {
            v.on_message(&m, now, &self.frame);
        }
    }
}

fn ack(v: &mut Vehicle, cmd: MavCmd, result: MavResult, frame: &GeoFrame) {
    let m = MavMessage::COMMAND_ACK(COMMAND_ACK_DATA {
        command: cmd,
        result,
        ..Default::default()
    });
    v.on_message(&m, Instant::now(), frame);
}

/// The command the vehicle just sent, if any (drains the outbox).
fn sent_command(v: &mut Vehicle) -> Option<(MavCmd, [f32; 7])> {
    v.outbox.drain(..).rev().find_map(|m| match m {
        MavMessage::COMMAND_LONG(c) => Some((
            c.command,
            [
                c.param1, c.param2, c.param3, c.param4, c.param5, c.param6, c.param7,
            ],
        )),
        _ => None,
    })
}

fn ctx(go: bool) -> Ctx {
    Ctx {
        now: Instant::now(),
        go,
        shutdown: false,
        goal_radius: 1.0,
        on_arrival: OnArrival::Land,
        arrival_hold_s: 2.0,
        telemetry_timeout_s: 0.5,
        link_timeout_s: 1.0,
        position_hz: 20.0,
    }
}

fn vehicle() -> Vehicle {
    Vehicle::new(
        VehicleConfig {
            name: "uav1".into(),
            endpoint: Endpoint::UdpIn("127.0.0.1:14540".parse().unwrap()),
            sysid: 1,
            goal: Vec3::new(30.0, 10.0, -5.0),
            commanded: true,
            takeoff_alt: 5.0,
            cruise_ceiling: f32::INFINITY,
            signing_key: None,
            failsafe: None,
        },
        245,
        Instant::now(),
    )
}

/// Steps 100 ms: telemetry, then a tick.
async fn step(v: &mut Vehicle, f: &Fake, go: bool) -> Intent {
    advance(Duration::from_millis(100)).await;
    f.telemetry(v);
    v.tick(&ctx(go))
}

/// A PX4 vehicle whose stream requests were all accepted (it is then ready).
async fn configured() -> (Vehicle, Fake) {
    let mut v = vehicle();
    let f = Fake::px4();
    f.telemetry(&mut v);
    v.tick(&ctx(false));
    for _ in 0..STREAMS.len() + 1 {
        step(&mut v, &f, false).await;
        if let Some((c, _)) = sent_command(&mut v) {
            ack(&mut v, c, MavResult::MAV_RESULT_ACCEPTED, &f.frame);
        }
    }
    (v, f)
}

/// Drives a PX4 vehicle from connecting to flying.
async fn to_flying(v: &mut Vehicle, f: &mut Fake) {
    to_taking_off(v, f).await;
    f.landed = MavLandedState::MAV_LANDED_STATE_IN_AIR;
    f.pos.z = -4.6;
    assert_eq!(step(v, f, true).await, Intent::Policy);
    assert_eq!(v.phase, Phase::Flying);
}

/// Drives a PX4 vehicle from connecting to armed and taking off.
async fn to_taking_off(v: &mut Vehicle, f: &mut Fake) {
    f.telemetry(v);
    v.tick(&ctx(false));
    assert_eq!(v.phase, Phase::ConfiguringStreams(0));
    // Every stream request is answered.
    for _ in 0..STREAMS.len() {
        step(v, f, false).await;
        let (cmd, _) = sent_command(v).expect("a stream request");
        assert_eq!(cmd, MavCmd::MAV_CMD_SET_MESSAGE_INTERVAL);
        ack(v, cmd, MavResult::MAV_RESULT_ACCEPTED, &f.frame);
    }
    step(v, f, false).await;
    assert_eq!(v.phase, Phase::Ready);
    let offset = v.local_offset.unwrap();
    assert!(
        (offset - Vec3::new(10.0, 0.0, 0.0)).length() < 0.05,
        "local offset {offset}"
    );
    assert_eq!(
        step(v, f, false).await,
        Intent::None,
        "no setpoints before the swarm starts"
    );
    // Pre-streaming: hold setpoints for the proof of life, no mode request yet.
    let i = step(v, f, true).await;
    assert_eq!(v.phase, Phase::PreStreaming);
    assert!(matches!(i, Intent::Hold(p) if p.distance(f.pos) < 0.05));
    for _ in 0..10 {
        step(v, f, true).await;
        assert!(sent_command(v).is_none());
    }
    step(v, f, true).await;
    step(v, f, true).await;
    assert_eq!(v.phase, Phase::EnteringControl);
    let (cmd, p) = sent_command(v).unwrap();
    assert_eq!(
        (cmd, p[1]),
        (MavCmd::MAV_CMD_DO_SET_MODE, f32::from(px4::OFFBOARD))
    );
    ack(v, cmd, MavResult::MAV_RESULT_ACCEPTED, &f.frame);
    f.mode = px4::custom_mode(px4::OFFBOARD, 0);
    step(v, f, true).await;
    assert_eq!(v.phase, Phase::Arming);
    let (cmd, p) = sent_command(v).unwrap();
    assert_eq!((cmd, p[0]), (MavCmd::MAV_CMD_COMPONENT_ARM_DISARM, 1.0));
    ack(v, cmd, MavResult::MAV_RESULT_ACCEPTED, &f.frame);
    f.armed = true;
    let i = step(v, f, true).await;
    assert_eq!(v.phase, Phase::TakingOff);
    // PX4 climbs on a position setpoint 5 m above where it stood.
    assert!(
        matches!(i, Intent::Hold(p) if (p - (f.pos - Vec3::new(0.0, 0.0, 5.0))).length() < 0.05),
        "{i:?}"
    );
}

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
    // Each message makes a pair with the other kind's latest: 2 per sample, 5 to confirm.
    for k in 0..3 {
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
