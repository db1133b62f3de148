//! MAVLink numbers the daemon and the SITL share: message ids and setpoint type masks.

use mavlink::MessageData;
#[allow(deprecated)]
use mavlink::dialects::common::{
    ATTITUDE_DATA, AUTOPILOT_VERSION_DATA, EXTENDED_SYS_STATE_DATA, GLOBAL_POSITION_INT_DATA,
    GPS_RAW_INT_DATA, HEARTBEAT_DATA, HOME_POSITION_DATA, LOCAL_POSITION_NED_DATA,
    OBSTACLE_DISTANCE_DATA, POSITION_TARGET_LOCAL_NED_DATA, PROTOCOL_VERSION_DATA, SYS_STATUS_DATA,
    SYSTEM_TIME_DATA, VFR_HUD_DATA,
};

/// Message ids, as SET_MESSAGE_INTERVAL and REQUEST_MESSAGE name them.
// Each constant is the id of the message it names: a doc would restate it.
#[allow(missing_docs)]
pub mod msg {
    use super::*;

    pub const HEARTBEAT: u32 = HEARTBEAT_DATA::ID;
    pub const SYS_STATUS: u32 = SYS_STATUS_DATA::ID;
    pub const SYSTEM_TIME: u32 = SYSTEM_TIME_DATA::ID;
    pub const ATTITUDE: u32 = ATTITUDE_DATA::ID;
    pub const LOCAL_POSITION_NED: u32 = LOCAL_POSITION_NED_DATA::ID;
    pub const GLOBAL_POSITION_INT: u32 = GLOBAL_POSITION_INT_DATA::ID;
    pub const POSITION_TARGET_LOCAL_NED: u32 = POSITION_TARGET_LOCAL_NED_DATA::ID;
    pub const AUTOPILOT_VERSION: u32 = AUTOPILOT_VERSION_DATA::ID;
    pub const HOME_POSITION: u32 = HOME_POSITION_DATA::ID;
    pub const EXTENDED_SYS_STATE: u32 = EXTENDED_SYS_STATE_DATA::ID;
    pub const OBSTACLE_DISTANCE: u32 = OBSTACLE_DISTANCE_DATA::ID;
    pub const GPS_RAW_INT: u32 = GPS_RAW_INT_DATA::ID;
    pub const VFR_HUD: u32 = VFR_HUD_DATA::ID;
    #[allow(deprecated)]
    pub const PROTOCOL_VERSION: u32 = PROTOCOL_VERSION_DATA::ID;
}

/// POSITION_TARGET_*_NED type-mask bits: a set bit means the field is ignored.
pub mod mask {
    /// x, y, z.
    pub const POSITION: u16 = 0b111;
    /// vx, vy, vz.
    pub const VELOCITY: u16 = 0b111_000;
    /// afx, afy, afz.
    pub const ACCELERATION: u16 = 0b1_1100_0000;
    /// yaw and yaw rate.
    pub const YAW: u16 = 0b1100_0000_0000;

    /// A velocity setpoint (3527): position, acceleration and yaw ignored.
    pub const VELOCITY_ONLY: u16 = POSITION | ACCELERATION | YAW;
    /// A position setpoint (3576): velocity, acceleration and yaw ignored.
    pub const POSITION_ONLY: u16 = VELOCITY | ACCELERATION | YAW;
    /// A position setpoint with a velocity feed-forward (3520).
    pub const POSITION_VELOCITY: u16 = ACCELERATION | YAW;
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_masks_and_ids_are_the_spec_numbers() {
        // The values PX4's and ArduPilot's documentation give for these setpoints.
        assert_eq!(
            (
                mask::VELOCITY_ONLY,
                mask::POSITION_ONLY,
                mask::POSITION_VELOCITY
            ),
            (3527, 3576, 3520)
        );
        assert_eq!(
            (
                msg::GLOBAL_POSITION_INT,
                msg::LOCAL_POSITION_NED,
                msg::OBSTACLE_DISTANCE
            ),
            (33, 32, 330)
        );
    }
}
