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

mod failsafes;
mod flights;
