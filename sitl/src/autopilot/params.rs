//! The parameter protocol: the few parameters our autopilots honour, under their PX4 and
//! ArduPilot names, so ground stations and MAVSDK can read and set them.

use mavlink::dialects::common::{MavMessage, MavParamType, PARAM_VALUE_DATA};

use super::drone::{AutopilotConfig, FailsafeAction};
use super::flavour::Flavour;

/// One parameter: name, wire type, and its value read from / written to the config.
struct Param {
    name: &'static str,
    int: bool,
    /// The autopilot's own min and max for it (PX4's parameter metadata, ArduPilot's
    /// `@Range`), raised to the least value our model can fly with where theirs is 0: a
    /// PARAM_SET outside is clamped, as real autopilots do, and the reply says so.
    range: (f32, f32),
    get: fn(&AutopilotConfig, u8) -> f32,
    set: fn(&mut AutopilotConfig, f32) -> bool,
}

fn px4_action(a: FailsafeAction) -> f32 {
    match a {
        FailsafeAction::Degrade => 0.0,
        FailsafeAction::Hold => 5.0,
        FailsafeAction::Land => 4.0,
        FailsafeAction::Return => 3.0,
    }
}

/// Every parameter we honour, per flavour. Long because it is a table: one entry per
/// parameter, kept in one place on purpose.
fn table(f: Flavour) -> &'static [Param] {
    match f {
        Flavour::Px4 => &[
            // 0 or less switches the timer off; -1 is the value PX4's users set.
            Param {
                name: "COM_DISARM_LAND",
                range: (-1.0, 20.0),
                int: false,
                get: |c, _| c.disarm_after_land,
                set: |c, v| {
                    c.disarm_after_land = v;
                    true
                },
            },
            Param {
                name: "COM_DISARM_PRFLT",
                range: (-1.0, 20.0),
                int: false,
                get: |c, _| c.disarm_preflight,
                set: |c, v| {
                    c.disarm_preflight = v;
                    true
                },
            },
            Param {
                name: "COM_OBL_RC_ACT",
                range: (0.0, 7.0),
                int: true,
                get: |c, _| px4_action(c.offboard_loss_action),
                set: |c, v| {
                    c.offboard_loss_action = match v as i32 {
                        3 => FailsafeAction::Return,
                        4 => FailsafeAction::Land,
                        5 => FailsafeAction::Hold,
                        // Position, Altitude and Stabilized need RC, which there is none of.
                        0..=2 => FailsafeAction::Degrade,
                        _ => return false,
                    };
                    true
                },
            },
            Param {
                name: "COM_RC_IN_MODE",
                range: (0.0, 4.0),
                int: true,
                get: |c, _| f32::from(c.rc_in_mode),
                set: |c, v| {
                    c.rc_in_mode = v as u8;
                    true
                },
            },
            Param {
                name: "NAV_RCL_ACT",
                range: (0.0, 6.0),
                int: true,
                get: |c, _| f32::from(c.rc_loss_action),
                set: |c, v| {
                    c.rc_loss_action = v as u8;
                    true
                },
            },
            Param {
                name: "COM_OF_LOSS_T",
                range: (0.01, 60.0),
                int: false,
                get: |c, _| c.offboard_loss_timeout,
                set: |c, v| {
                    c.offboard_loss_timeout = v;
                    v > 0.0
                },
            },
            Param {
                name: "MAV_SYS_ID",
                range: (1.0, 254.0),
                int: true,
                get: |_, id| f32::from(id),
                set: |_, _| false,
            },
            Param {
                name: "MIS_TAKEOFF_ALT",
                range: (0.1, 80.0),
                int: false,
                get: |c, _| c.takeoff_altitude,
                set: |c, v| {
                    c.takeoff_altitude = v;
                    v > 0.0
                },
            },
            Param {
                name: "RTL_RETURN_ALT",
                range: (0.1, 150.0),
                int: false,
                get: |c, _| c.rtl_altitude,
                set: |c, v| {
                    c.rtl_altitude = v;
                    v > 0.0
                },
            },
        ],
        Flavour::ArduPilot => &[
            // ArduCopter's one timer (auto_disarm_check): landed, before a take-off or
            // after a landing alike; 0 switches it off.
            Param {
                name: "DISARM_DELAY",
                range: (0.0, 127.0),
                int: true,
                get: |c, _| c.disarm_after_land,
                set: |c, v| {
                    c.disarm_after_land = v;
                    c.disarm_preflight = v;
                    true
                },
            },
            Param {
                name: "FS_GCS_ENABLE",
                range: (0.0, 7.0),
                int: true,
                get: |c, _| f32::from(c.gcs_failsafe),
                set: |c, v| {
                    c.gcs_failsafe = v as u8;
                    true
                },
            },
            Param {
                name: "FS_GCS_TIMEOUT",
                range: (2.0, 120.0),
                int: false,
                get: |c, _| c.gcs_timeout,
                set: |c, v| {
                    c.gcs_timeout = v;
                    true
                },
            },
            Param {
                name: "GUID_TIMEOUT",
                range: (0.1, 5.0),
                int: false,
                get: |c, _| c.guided_timeout,
                set: |c, v| {
                    c.guided_timeout = v;
                    v > 0.0
                },
            },
            Param {
                name: "PILOT_TKOFF_ALT",
                range: (10.0, 1000.0),
                int: false,
                get: |c, _| c.takeoff_altitude * 100.0,
                set: |c, v| {
                    c.takeoff_altitude = v / 100.0;
                    v > 0.0
                },
            },
            // ArduPilot keeps RTL_ALT in centimetres.
            Param {
                name: "RTL_ALT",
                range: (30.0, 300_000.0),
                int: true,
                get: |c, _| c.rtl_altitude * 100.0,
                set: |c, v| {
                    c.rtl_altitude = v / 100.0;
                    v > 0.0
                },
            },
            Param {
                name: "SYSID_MYGCS",
                range: (1.0, 255.0),
                int: true,
                get: |c, _| f32::from(c.gcs_sysid),
                set: |c, v| {
                    c.gcs_sysid = v as u8;
                    true
                },
            },
            Param {
                name: "SYSID_THISMAV",
                range: (1.0, 255.0),
                int: true,
                get: |_, id| f32::from(id),
                set: |_, _| false,
            },
        ],
    }
}

/// Number of parameters.
pub fn count(f: Flavour) -> usize {
    table(f).len()
}

/// Index of the parameter called `name`.
pub fn index_of(f: Flavour, name: &str) -> Option<usize> {
    table(f).iter().position(|p| p.name == name)
}

/// PARAM_VALUE for parameter `i`.
pub fn value(f: Flavour, cfg: &AutopilotConfig, sysid: u8, i: usize) -> Option<MavMessage> {
    let p = table(f).get(i)?;
    let v = (p.get)(cfg, sysid);
    let (param_type, param_value) = if p.int {
        // PX4 sends integers bytewise in the float field; ArduPilot casts them.
        let wire = if f == Flavour::Px4 {
            f32::from_bits(v as i32 as u32)
        } else {
            v.round()
        };
        (MavParamType::MAV_PARAM_TYPE_INT32, wire)
    } else {
        (MavParamType::MAV_PARAM_TYPE_REAL32, v)
    };
    Some(MavMessage::PARAM_VALUE(PARAM_VALUE_DATA {
        param_value,
        param_count: count(f) as u16,
        param_index: i as u16,
        param_id: p.name.into(),
        param_type,
    }))
}

/// Whether a PARAM_SET of type `ty` may write parameter `name`: PX4 takes only its own type
/// (INT32 for an integer, REAL32 for a float; "param types mismatch" otherwise, and nothing
/// written: mavlink_parameters.cpp), ArduPilot casts whatever comes. Unknown names pass (they
/// are refused as unknown).
pub fn type_fits(f: Flavour, name: &str, ty: MavParamType) -> bool {
    let Some(i) = index_of(f, name) else {
        return true;
    };
    let want = if table(f)[i].int {
        MavParamType::MAV_PARAM_TYPE_INT32
    } else {
        MavParamType::MAV_PARAM_TYPE_REAL32
    };
    f == Flavour::ArduPilot || ty == want
}

/// Sets parameter `name` from a PARAM_SET value; returns its index if it exists and the
/// value was acceptable (on refusal the old value stays).
pub fn set(
    f: Flavour,
    cfg: &mut AutopilotConfig,
    name: &str,
    wire: f32,
    ty: MavParamType,
) -> Option<usize> {
    let i = index_of(f, name)?;
    let p = &table(f)[i];
    let v = if p.int && f == Flavour::Px4 && ty == MavParamType::MAV_PARAM_TYPE_INT32 {
        wire.to_bits() as i32 as f32
    } else {
        wire
    };
    if !v.is_finite() {
        return Some(i);
    }
    let mut next = cfg.clone();
    if (p.set)(&mut next, v.clamp(p.range.0, p.range.1)) {
        *cfg = next;
    }
    Some(i)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn px4_integers_are_bytewise_and_reals_plain() {
        let mut cfg = AutopilotConfig::default();
        let i = index_of(Flavour::Px4, "COM_OBL_RC_ACT").unwrap();
        let MavMessage::PARAM_VALUE(v) = value(Flavour::Px4, &cfg, 1, i).unwrap() else {
            panic!()
        };
        assert_eq!(
            v.param_value.to_bits(),
            0,
            "PX4's default (Position), sent bytewise"
        );
        set(
            Flavour::Px4,
            &mut cfg,
            "COM_OBL_RC_ACT",
            f32::from_bits(4),
            MavParamType::MAV_PARAM_TYPE_INT32,
        )
        .unwrap();
        assert_eq!(cfg.offboard_loss_action, FailsafeAction::Land);
        set(
            Flavour::Px4,
            &mut cfg,
            "MIS_TAKEOFF_ALT",
            7.5,
            MavParamType::MAV_PARAM_TYPE_REAL32,
        )
        .unwrap();
        assert_eq!(cfg.takeoff_altitude, 7.5);
        set(
            Flavour::Px4,
            &mut cfg,
            "MIS_TAKEOFF_ALT",
            -1.0,
            MavParamType::MAV_PARAM_TYPE_REAL32,
        )
        .unwrap();
        assert_eq!(
            cfg.takeoff_altitude, 0.1,
            "clamped to the least it flies with"
        );
        set(
            Flavour::Px4,
            &mut cfg,
            "COM_OBL_RC_ACT",
            f32::from_bits(6),
            MavParamType::MAV_PARAM_TYPE_INT32,
        )
        .unwrap();
        assert_eq!(
            cfg.offboard_loss_action,
            FailsafeAction::Land,
            "a refused value (Terminate, which we do not model) leaves the old one"
        );
        assert!(
            set(
                Flavour::Px4,
                &mut cfg,
                "NOPE",
                1.0,
                MavParamType::MAV_PARAM_TYPE_REAL32
            )
            .is_none()
        );
        set(
            Flavour::ArduPilot,
            &mut cfg,
            "RTL_ALT",
            2500.0,
            MavParamType::MAV_PARAM_TYPE_INT32,
        )
        .unwrap();
        assert_eq!(cfg.rtl_altitude, 25.0);
    }

    #[test]
    fn absurd_finite_values_are_clamped_to_the_autopilots_range() {
        let mut cfg = AutopilotConfig::default();
        let real = MavParamType::MAV_PARAM_TYPE_REAL32;
        for (f, name, sent, got) in [
            (Flavour::Px4, "MIS_TAKEOFF_ALT", 1e30, 80.0),
            (Flavour::Px4, "COM_OF_LOSS_T", 1e9, 60.0),
            (Flavour::Px4, "COM_OF_LOSS_T", 1e-30, 0.01),
            (Flavour::Px4, "COM_DISARM_PRFLT", -5.0, -1.0),
            (Flavour::ArduPilot, "GUID_TIMEOUT", 1e-30, 0.1),
            (Flavour::ArduPilot, "RTL_ALT", 2e9, 300_000.0),
        ] {
            let i = set(f, &mut cfg, name, sent, real).unwrap();
            let MavMessage::PARAM_VALUE(v) = value(f, &cfg, 1, i).unwrap() else {
                panic!()
            };
            assert_eq!(v.param_value, got, "{name} = {sent}: the reply");
        }
        assert_eq!(cfg.offboard_loss_timeout, 0.01);
        assert_eq!(cfg.rtl_altitude, 3000.0);
    }
}
