//! The protocol as each autopilot speaks it: whom a message must name, the mission
//! protocol of a vehicle without missions, ARM_DISARM's param1, the heartbeat's interval,
//! a parameter's type.

use super::*;
use swarmpilot_sitl::autopilot::Behaviour;

/// Until the SITL has counted `n` messages as not for drone 0; then 1 s for an answer that
/// would already be on its way, which must not come.
fn ignored(s: &SitlHandle, g: &Gcs, n: u64, what: &str) {
    let r = report_when(s, 10.0, |r| r[0].counters.foreign >= n);
    assert!(r[0].counters.foreign >= n, "{what}: {:?}", r[0].counters);
    let answer = g.wait(1.0, |_, m| {
        matches!(m, MavMessage::COMMAND_ACK(_) | MavMessage::PARAM_VALUE(_)).then_some(())
    });
    assert!(answer.is_none(), "{what} was answered");
}

#[test]
fn px4_takes_only_what_names_its_sysid_but_answers_discovery_broadcast() {
    let s = sitl(Flavour::Px4, 1, 1.0, None, |_| {});
    let g = Gcs::connect(&s.endpoints()[0], None);
    g.heartbeat_of(1);
    g.drain();
    let arm = [1.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0];
    // Not executed, and answered FAILED (a ground station that forgot the target hears why).
    for (n, target) in [(1, (0, 1)), (2, (1, 5))] {
        g.send_command(target, MavCmd::MAV_CMD_COMPONENT_ARM_DISARM, arm);
        let ack = g.wait(5.0, |_, m| match m {
            MavMessage::COMMAND_ACK(a) if a.command == MavCmd::MAV_CMD_COMPONENT_ARM_DISARM => {
                Some(a.result)
            }
            _ => None,
        });
        assert_eq!(
            ack,
            Some(MavResult::MAV_RESULT_FAILED),
            "an arm for {target:?}"
        );
        let r = report_when(&s, 10.0, |r| r[0].counters.foreign >= n);
        assert!(r[0].counters.foreign >= n, "{:?}", r[0].counters);
    }
    assert!(!s.report()[0].armed);
    // PX4's parameter manager wants its own sysid too.
    g.send(&MavMessage::PARAM_REQUEST_READ(PARAM_REQUEST_READ_DATA {
        param_index: -1,
        target_system: 0,
        target_component: 1,
        param_id: "MAV_SYS_ID".into(),
    }));
    ignored(&s, &g, 3, "a parameter read for system 0");
    // Ground stations discover autopilots by broadcasting these two.
    #[allow(deprecated)]
    let caps = MavCmd::MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES;
    g.send_command((0, 0), caps, [1.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0]);
    let got = g.wait(5.0, |_, m| match m {
        MavMessage::AUTOPILOT_VERSION(v) => Some(Ok(v.capabilities)),
        MavMessage::COMMAND_ACK(a) if a.command == caps => Some(Err("ack first")),
        _ => None,
    });
    // PX4 says its integer parameters travel bytewise, not as cast floats.
    let bytewise = MavProtocolCapability::MAV_PROTOCOL_CAPABILITY_PARAM_ENCODE_BYTEWISE;
    assert!(
        got.is_some_and(|c| c.is_ok_and(|c| c.contains(bytewise))),
        "{got:?}"
    );
    // Addressed properly, the same arm is taken.
    assert_eq!(g.arm(1, true), Some(MavResult::MAV_RESULT_ACCEPTED));
}

#[test]
fn ardupilot_takes_commands_broadcast_to_system_0() {
    let s = sitl(Flavour::ArduPilot, 1, 1.0, None, |_| {});
    let g = Gcs::connect(&s.endpoints()[0], None);
    g.heartbeat_of(1);
    g.drain();
    g.send_command(
        (0, 0),
        MavCmd::MAV_CMD_COMPONENT_ARM_DISARM,
        [1.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0],
    );
    let ack = g.wait(5.0, |_, m| match m {
        MavMessage::COMMAND_ACK(a) if a.command == MavCmd::MAV_CMD_COMPONENT_ARM_DISARM => {
            Some(a.result)
        }
        _ => None,
    });
    assert_eq!(ack, Some(MavResult::MAV_RESULT_ACCEPTED));
    assert!(g.armed(1));
}

#[test]
fn the_mission_protocol_reports_no_mission_clears_and_refuses_uploads() {
    use MavMissionType::*;
    for flavour in [Flavour::Px4, Flavour::ArduPilot] {
        let s = sitl(flavour, 1, 1.0, None, |_| {});
        let g = Gcs::connect(&s.endpoints()[0], None);
        g.heartbeat_of(1);
        // The reply names us (255/190) as its target, and the mission type we asked about.
        let reply = |m: MavMessage| {
            g.drain();
            g.send(&m);
            g.wait(5.0, |h, m| match m {
                MavMessage::MISSION_COUNT(c) if h.system_id == 1 => Some((
                    (c.target_system, c.target_component),
                    c.mission_type,
                    Err(c.count),
                )),
                MavMessage::MISSION_ACK(a) if h.system_id == 1 => Some((
                    (a.target_system, a.target_component),
                    a.mission_type,
                    Ok(a.mavtype),
                )),
                _ => None,
            })
        };
        for ty in [MAV_MISSION_TYPE_MISSION, MAV_MISSION_TYPE_FENCE] {
            let list = MISSION_REQUEST_LIST_DATA {
                target_system: 1,
                target_component: 1,
                mission_type: ty,
            };
            assert_eq!(
                reply(MavMessage::MISSION_REQUEST_LIST(list)),
                Some(((255, 190), ty, Err(0))),
                "{flavour:?} lists {ty:?}"
            );
        }
        let clear = MISSION_CLEAR_ALL_DATA {
            target_system: 1,
            target_component: 1,
            mission_type: MAV_MISSION_TYPE_RALLY,
        };
        assert_eq!(
            reply(MavMessage::MISSION_CLEAR_ALL(clear)),
            Some((
                (255, 190),
                MAV_MISSION_TYPE_RALLY,
                Ok(MavMissionResult::MAV_MISSION_ACCEPTED)
            )),
            "{flavour:?} clears"
        );
        // Count 0 is a clear; anything more is a mission we cannot fly.
        for (count, result) in [
            (3, MavMissionResult::MAV_MISSION_UNSUPPORTED),
            (0, MavMissionResult::MAV_MISSION_ACCEPTED),
        ] {
            let upload = MISSION_COUNT_DATA {
                count,
                target_system: 1,
                target_component: 1,
                mission_type: MAV_MISSION_TYPE_MISSION,
                opaque_id: 0,
            };
            assert_eq!(
                reply(MavMessage::MISSION_COUNT(upload)),
                Some(((255, 190), MAV_MISSION_TYPE_MISSION, Ok(result))),
                "{flavour:?} takes an upload of {count}"
            );
        }
    }
}

#[test]
fn arm_disarm_param1_must_be_1_or_0() {
    let nan = f32::NAN;
    // PX4 rounds param1 (lroundf); ArduPilot wants exactly 1 or 0.
    for (flavour, rounds_to_arm) in [(Flavour::Px4, true), (Flavour::ArduPilot, false)] {
        let s = sitl(flavour, 1, 1.0, None, |_| {});
        let g = Gcs::connect(&s.endpoints()[0], None);
        if flavour == Flavour::ArduPilot {
            assert_eq!(
                g.set_mode(1, 4.0, 0.0),
                Some(MavResult::MAV_RESULT_ACCEPTED)
            );
        }
        let arm_disarm = |p1: f32, p2: f32| {
            let p = [p1, p2, 0.0, 0.0, 0.0, 0.0, 0.0];
            g.command(1, MavCmd::MAV_CMD_COMPONENT_ARM_DISARM, p)
        };
        for p1 in [nan, -1.0, 2.0, 1.5] {
            assert_eq!(
                arm_disarm(p1, 0.0),
                Some(MavResult::MAV_RESULT_UNSUPPORTED),
                "{flavour:?} arms on {p1}"
            );
        }
        assert!(!g.armed(1));
        let want = if rounds_to_arm {
            MavResult::MAV_RESULT_ACCEPTED
        } else {
            MavResult::MAV_RESULT_UNSUPPORTED
        };
        assert_eq!(arm_disarm(0.7, 0.0), Some(want), "{flavour:?} on 0.7");
        assert_eq!(g.armed(1), rounds_to_arm);
        assert_eq!(arm_disarm(1.0, 0.0), Some(MavResult::MAV_RESULT_ACCEPTED));
        // Neither a NaN nor, on ArduPilot, 0.3 is a disarm, forced or not.
        let not_disarms: &[f32] = if rounds_to_arm { &[nan] } else { &[nan, 0.3] };
        for &p1 in not_disarms {
            assert_eq!(
                arm_disarm(p1, 21196.0),
                Some(MavResult::MAV_RESULT_UNSUPPORTED),
                "{flavour:?} on {p1}"
            );
            assert!(g.armed(1), "{flavour:?}: {p1} with 21196 cut the motors");
        }
        if rounds_to_arm {
            assert_eq!(arm_disarm(0.3, 0.0), Some(MavResult::MAV_RESULT_ACCEPTED));
            assert!(!g.armed(1), "PX4 rounds 0.3 to a disarm");
        }
    }
}

#[test]
fn px4_refuses_to_change_the_heartbeat_interval_and_ardupilot_does_not() {
    for (flavour, result) in [
        (Flavour::Px4, MavResult::MAV_RESULT_FAILED),
        (Flavour::ArduPilot, MavResult::MAV_RESULT_ACCEPTED),
    ] {
        let s = sitl(flavour, 1, 1.0, None, |_| {});
        let g = Gcs::connect(&s.endpoints()[0], None);
        g.heartbeat_of(1);
        let off = [0.0, -1.0, 0.0, 0.0, 0.0, 0.0, 0.0];
        assert_eq!(
            g.command(1, MavCmd::MAV_CMD_SET_MESSAGE_INTERVAL, off),
            Some(result),
            "{flavour:?}"
        );
        // Over 3 s of the autopilot's clock: beats at 1 Hz, or none once switched off.
        let until = g.local(1).time_boot_ms + 3000;
        let mut beats = 0;
        g.wait(30.0, |_, m| {
            beats += u32::from(matches!(m, MavMessage::HEARTBEAT(_)));
            boot_ms_of(m).filter(|&t| t >= until)
        });
        let on = flavour == Flavour::Px4;
        assert_eq!(beats >= 2, on, "{flavour:?}: {beats} heartbeats in 3 s");
    }
}

#[test]
fn px4_writes_a_parameter_only_in_its_own_type_and_integers_bytewise() {
    let s = sitl(Flavour::Px4, 1, 1.0, None, |_| {});
    let g = Gcs::connect(&s.endpoints()[0], None);
    g.heartbeat_of(1);
    g.drain();
    let set = |value: f32, ty: MavParamType| {
        g.send(&MavMessage::PARAM_SET(PARAM_SET_DATA {
            param_value: value,
            target_system: 1,
            target_component: 1,
            param_id: "COM_OBL_RC_ACT".into(),
            param_type: ty,
        }));
        g.wait(3.0, |_, m| match m {
            MavMessage::PARAM_VALUE(v) => Some(Ok(v.param_value.to_bits())),
            MavMessage::STATUSTEXT(t) => t
                .text
                .to_str()
                .ok()
                .filter(|t| t.contains("param types mismatch"))
                .map(|t| Err(t.to_string())),
            _ => None,
        })
    };
    // An integer written as a float (pymavlink's default type): refused, nothing written.
    let refused = set(4.0, MavParamType::MAV_PARAM_TYPE_REAL32);
    assert!(matches!(refused, Some(Err(_))), "{refused:?}");
    g.send(&MavMessage::PARAM_REQUEST_READ(PARAM_REQUEST_READ_DATA {
        param_index: -1,
        target_system: 1,
        target_component: 1,
        param_id: "COM_OBL_RC_ACT".into(),
    }));
    let now = g.wait(3.0, |_, m| match m {
        MavMessage::PARAM_VALUE(v) => Some(v.param_value.to_bits()),
        _ => None,
    });
    assert_eq!(now, Some(0), "PX4's default (Position) still in force");
    // In its own type, its bits are the integer.
    let taken = set(f32::from_bits(4), MavParamType::MAV_PARAM_TYPE_INT32);
    assert_eq!(taken, Some(Ok(4)));
}

#[test]
fn land_and_rtl_are_taken_disarmed_and_the_mode_then_refuses_to_arm() {
    for flavour in [Flavour::Px4, Flavour::ArduPilot] {
        let s = sitl(flavour, 1, 1.0, None, |_| {});
        let g = Gcs::connect(&s.endpoints()[0], None);
        for (cmd, mode) in [
            (MavCmd::MAV_CMD_NAV_LAND, Behaviour::Land),
            (MavCmd::MAV_CMD_NAV_RETURN_TO_LAUNCH, Behaviour::Return),
        ] {
            assert_eq!(
                g.command(1, cmd, [0.0; 7]),
                Some(MavResult::MAV_RESULT_ACCEPTED),
                "{flavour:?} {cmd:?}"
            );
            let want = flavour.mode_for(mode);
            let hb = g.wait(10.0, |_, m| match m {
                MavMessage::HEARTBEAT(h) if h.custom_mode == want => Some(h.clone()),
                _ => None,
            });
            assert!(hb.is_some(), "{flavour:?}: in the mode {cmd:?} asked for");
            let refused = g.arm(1, true);
            assert_ne!(
                refused,
                Some(MavResult::MAV_RESULT_ACCEPTED),
                "{flavour:?} {cmd:?}"
            );
            assert!(!g.armed(1));
        }
    }
}
