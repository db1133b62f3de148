use mavlink::dialects::common::{PositionTargetTypemask, SET_POSITION_TARGET_LOCAL_NED_DATA};

use super::*;

/// A LOCAL_NED setpoint with every field set to a distinct number and `mask`.
#[allow(deprecated)]
fn msg(mask: u16, frame: MavFrame) -> SET_POSITION_TARGET_LOCAL_NED_DATA {
    SET_POSITION_TARGET_LOCAL_NED_DATA {
        x: 1.0,
        y: 2.0,
        z: -3.0,
        vx: 4.0,
        vy: 5.0,
        vz: -0.5,
        afx: 0.1,
        afy: 0.2,
        afz: 0.3,
        type_mask: PositionTargetTypemask::from_bits_truncate(mask),
        coordinate_frame: frame,
        ..Default::default()
    }
}

fn targets(r: Reading) -> Axes {
    match r {
        Reading::Targets(t) => t,
        Reading::Ignored => panic!("ignored"),
        Reading::Stop => panic!("stop"),
    }
}

const YAW: u16 = 0b1100_0000_0000;

#[test]
fn px4_takes_each_axis_its_mask_keeps() {
    // Velocity in x and y, position in z (a hold-altitude offboard stream).
    let t = targets(px4_reading(&msg(0b1_1110_0011 | YAW, MAV_FRAME_LOCAL_NED)));
    assert_eq!(t.pos, [None, None, Some(-3.0)]);
    assert_eq!(t.vel, [Some(4.0), Some(5.0), None]);
    assert_eq!(t.acc, [None; 3]);
    // Acceleration alone (MAVSDK's set_acceleration_ned).
    let t = targets(px4_reading(&msg(0b11_1111 | YAW, MAV_FRAME_LOCAL_NED)));
    assert_eq!(t.acc, [Some(0.1), Some(0.2), Some(0.3)]);
    assert_eq!((t.pos, t.vel), ([None; 3], [None; 3]));
}

#[test]
fn px4_stops_on_an_axis_it_cannot_fly_and_ignores_what_it_cannot_read() {
    // z has nothing, or x and y differ in kind: the position controller's failsafe.
    assert!(matches!(
        px4_reading(&msg(0b1_1110_0100 | YAW, MAV_FRAME_LOCAL_NED)),
        Reading::Stop
    ));
    assert!(matches!(
        px4_reading(&msg(0b1_1100_1110 | YAW, MAV_FRAME_LOCAL_NED)),
        Reading::Stop
    ));
    // Nothing used, a force, a frame it does not take.
    assert!(matches!(
        px4_reading(&msg(0b1_1111_1111 | YAW, MAV_FRAME_LOCAL_NED)),
        Reading::Ignored
    ));
    assert!(matches!(
        px4_reading(&msg(0b11_1111 | FORCE, MAV_FRAME_LOCAL_NED)),
        Reading::Ignored
    ));
    assert!(matches!(
        px4_reading(&msg(0b1_1100_0111, MAV_FRAME_LOCAL_OFFSET_NED)),
        Reading::Ignored
    ));
}

#[test]
#[allow(deprecated)]
fn px4_body_frame_drops_positions_and_partial_groups() {
    let t = targets(px4_reading(&msg(YAW, MAV_FRAME_BODY_NED)));
    assert_eq!(t.pos, [None; 3]);
    assert_eq!(t.vel, [Some(4.0), Some(5.0), Some(-0.5)]);
    // A position alone in BODY_NED is no field at all to PX4.
    assert!(matches!(
        px4_reading(&msg(0b1_1111_1000 | YAW, MAV_FRAME_BODY_NED)),
        Reading::Ignored
    ));
}

#[test]
#[allow(deprecated)]
fn ardupilot_takes_groups_whole_and_stops_on_other_combinations() {
    // One velocity bit set: the whole velocity group is ignored, leaving the position.
    let t = targets(ardupilot_reading(&msg(
        0b1_1100_1000 | YAW,
        MAV_FRAME_LOCAL_NED,
    )));
    assert_eq!(
        (t.pos, t.vel),
        ([Some(1.0), Some(2.0), Some(-3.0)], [None; 3])
    );
    let t = targets(ardupilot_reading(&msg(0b111 | YAW, MAV_FRAME_LOCAL_NED)));
    assert_eq!((t.vel[2], t.acc[2]), (Some(-0.5), Some(0.3)));
    let t = targets(ardupilot_reading(&msg(
        0b11_1111 | YAW,
        MAV_FRAME_BODY_OFFSET_NED,
    )));
    assert_eq!(t.acc[0], Some(0.1));
    // Position with acceleration, an acceleration that is a force, nothing at all, a global
    // frame: stop.
    for (mask, frame) in [
        (0b11_1000, MAV_FRAME_LOCAL_NED),
        (0b11_1111 | FORCE, MAV_FRAME_LOCAL_NED),
        (0b1_1111_1111, MAV_FRAME_LOCAL_NED),
        (0b1_1100_0111, MAV_FRAME_GLOBAL),
    ] {
        assert!(
            matches!(ardupilot_reading(&msg(mask | YAW, frame)), Reading::Stop),
            "{mask:b}"
        );
    }
}

#[test]
fn yaw_wraps_into_one_turn() {
    use std::f32::consts::PI;
    for (a, want) in [
        (0.0, 0.0),
        (PI, PI),
        (-PI, PI),
        (3.0 * PI, PI),
        (7.0, 7.0 - 2.0 * PI),
    ] {
        assert!((wrap_pi(a) - want).abs() < 1e-5, "{a} -> {}", wrap_pi(a));
    }
}
