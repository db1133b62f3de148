//! The autopilot's parameters (the PX4 and ArduPilot parameters they stand for), with
//! PX4's defaults.

use serde::{Deserialize, Serialize};

/// What a PX4 drone does when offboard setpoints stop (COM_OBL_RC_ACT).
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum FailsafeAction {
    /// Hold position (AUTO.LOITER).
    Hold,
    /// Land in place.
    Land,
    /// Return to home and land.
    Return,
    /// What PX4 without RC does when asked for Position, Altitude or Stabilized
    /// (COM_OBL_RC_ACT 0-2, its default 0): sink without holding position.
    Degrade,
}

/// Autopilot parameters (the PX4/ArduPilot parameters they stand for in brackets).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct AutopilotConfig {
    /// Offboard setpoint loss timeout, s (COM_OF_LOSS_T).
    pub offboard_loss_timeout: f32,
    /// Action on offboard loss (COM_OBL_RC_ACT).
    pub offboard_loss_action: FailsafeAction,
    /// ArduPilot: a GUIDED velocity target expires after this, s (GUID_TIMEOUT).
    pub guided_timeout: f32,
    /// ArduPilot's GCS failsafe (FS_GCS_ENABLE): 0 off (its default), 5 and 7 land, any
    /// other value returns home. It fires once the GCS, heard at least once, has been
    /// silent for `gcs_timeout` in flight.
    pub gcs_failsafe: u8,
    /// ArduPilot: GCS heartbeat loss timeout, s (FS_GCS_TIMEOUT).
    pub gcs_timeout: f32,
    /// ArduPilot: the system id whose heartbeats are the GCS's (SYSID_MYGCS).
    pub gcs_sysid: u8,
    /// Default takeoff altitude above home, m (MIS_TAKEOFF_ALT).
    pub takeoff_altitude: f32,
    /// Return altitude above home, m (RTL_RETURN_ALT / RTL_ALT).
    pub rtl_altitude: f32,
    /// A collision crashes the drone (disarm, fall); otherwise it is only counted.
    pub crash_on_collision: bool,
    /// Auto-disarm this long after landing, s; 0 or less never (COM_DISARM_LAND; ArduPilot's
    /// DISARM_DELAY sets this and the next).
    pub disarm_after_land: f32,
    /// Auto-disarm when armed on the ground without taking off, s; 0 or less never
    /// (COM_DISARM_PRFLT).
    pub disarm_preflight: f32,
    /// Setpoint speeds above this (m/s) are refused as absurd.
    pub max_setpoint_speed: f32,
    /// PX4: the action on RC loss (NAV_RCL_ACT); stored and reported, as a companion
    /// computer reads it. The SITL has no RC, and its offboard flight never loses one.
    pub rc_loss_action: u8,
    /// PX4: where manual control comes from (COM_RC_IN_MODE: 0 RC, 1 MAVLink, 2-3 both,
    /// 4 none); stored and reported.
    pub rc_in_mode: u8,
}

impl Default for AutopilotConfig {
    fn default() -> Self {
        Self {
            offboard_loss_timeout: 1.0,
            // PX4's default, COM_OBL_RC_ACT = 0 (Position), which without RC degrades.
            offboard_loss_action: FailsafeAction::Degrade,
            guided_timeout: 3.0,
            gcs_failsafe: 0,
            gcs_timeout: 5.0,
            gcs_sysid: 255,
            takeoff_altitude: 2.5,
            rtl_altitude: 15.0,
            crash_on_collision: true,
            disarm_after_land: 2.0,
            disarm_preflight: 10.0,
            max_setpoint_speed: 30.0,
            // PX4's defaults: Return on RC loss, RC or MAVLink (the first one heard).
            rc_loss_action: 2,
            rc_in_mode: 3,
        }
    }
}
