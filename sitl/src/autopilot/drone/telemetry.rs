//! The telemetry a simulated autopilot streams, built from its state.

use mavlink::MavHeader;
use mavlink::dialects::common::*;

use super::super::flavour::{Behaviour, Flavour, px4};
use super::super::geo::LocalFrame;
use super::super::protocol::{mask, msg};
use super::Drone;
use crate::Vec3;
use crate::dynamics::Axes;
use crate::geometry::{RangeSensor, World};

impl Drone {
    /// Landed state as EXTENDED_SYS_STATE reports it.
    pub fn landed_state(&self) -> MavLandedState {
        if self.on_ground() && self.vehicle.vel.length() < 0.2 {
            MavLandedState::MAV_LANDED_STATE_ON_GROUND
        } else if self.armed && self.behaviour == Behaviour::Takeoff {
            MavLandedState::MAV_LANDED_STATE_TAKEOFF
        } else if self.armed
            && (self.behaviour == Behaviour::Land
                || (self.behaviour == Behaviour::Return
                    && (self.vehicle.pos - self.home).truncate().length() <= 1.0))
        {
            MavLandedState::MAV_LANDED_STATE_LANDING
        } else {
            MavLandedState::MAV_LANDED_STATE_IN_AIR
        }
    }

    /// The telemetry message `id`, if this autopilot produces it. Long because it is a
    /// table on purpose: one arm per message, each filled where it is read.
    pub fn message(
        &self,
        id: u32,
        now: f64,
        frame: &LocalFrame,
        world: &World,
        sensor: &RangeSensor,
    ) -> Option<MavMessage> {
        let boot_ms = super::super::server::boot_ms(now);
        let v = &self.vehicle;
        let local = v.pos - self.home;
        Some(match id {
            msg::HEARTBEAT => MavMessage::HEARTBEAT(self.heartbeat()),
            msg::SYS_STATUS => MavMessage::SYS_STATUS(self.sys_status()),
            msg::SYSTEM_TIME => MavMessage::SYSTEM_TIME(SYSTEM_TIME_DATA {
                time_unix_usec: std::time::SystemTime::now()
                    .duration_since(std::time::UNIX_EPOCH)
                    .map_or(0, |d| d.as_micros() as u64),
                time_boot_ms: boot_ms,
            }),
            msg::ATTITUDE => {
                // Tilt from the horizontal acceleration, heading from the yaw setpoint.
                let g = 9.81;
                let (sy, cy) = self.yaw.sin_cos();
                let (ax, ay) = (
                    cy * v.accel.x + sy * v.accel.y,
                    -sy * v.accel.x + cy * v.accel.y,
                );
                MavMessage::ATTITUDE(ATTITUDE_DATA {
                    time_boot_ms: boot_ms,
                    roll: (ay / g).atan(),
                    pitch: -(ax / g).atan(),
                    yaw: self.yaw,
                    ..Default::default()
                })
            }
            msg::LOCAL_POSITION_NED => MavMessage::LOCAL_POSITION_NED(LOCAL_POSITION_NED_DATA {
                time_boot_ms: boot_ms,
                x: local.x,
                y: local.y,
                z: local.z,
                vx: v.vel.x,
                vy: v.vel.y,
                vz: v.vel.z,
            }),
            msg::GLOBAL_POSITION_INT => {
                let (lat, lon, alt) = frame.to_geodetic(v.pos);
                let hdg = (self.yaw.to_degrees().rem_euclid(360.0) * 100.0) as u16;
                MavMessage::GLOBAL_POSITION_INT(GLOBAL_POSITION_INT_DATA {
                    time_boot_ms: boot_ms,
                    lat: (lat * 1e7).round() as i32,
                    lon: (lon * 1e7).round() as i32,
                    alt: (alt * 1000.0).round() as i32,
                    relative_alt: ((v.pos.z - self.home.z) * -1000.0).round() as i32,
                    vx: (v.vel.x * 100.0).round() as i16,
                    vy: (v.vel.y * 100.0).round() as i16,
                    vz: (v.vel.z * 100.0).round() as i16,
                    hdg,
                })
            }
            msg::POSITION_TARGET_LOCAL_NED => {
                let target = match (self.behaviour, self.setpoint) {
                    (Behaviour::External, Some(t)) => t,
                    _ => Axes::position(self.hold_point),
                };
                let (bits, [p, vel, acc]) = reported_target(&target, self.home);
                MavMessage::POSITION_TARGET_LOCAL_NED(POSITION_TARGET_LOCAL_NED_DATA {
                    time_boot_ms: boot_ms,
                    x: p.x,
                    y: p.y,
                    z: p.z,
                    vx: vel.x,
                    vy: vel.y,
                    vz: vel.z,
                    afx: acc.x,
                    afy: acc.y,
                    afz: acc.z,
                    yaw: self.yaw,
                    type_mask: PositionTargetTypemask::from_bits_truncate(bits),
                    coordinate_frame: MavFrame::MAV_FRAME_LOCAL_NED,
                    ..Default::default()
                })
            }
            msg::AUTOPILOT_VERSION => MavMessage::AUTOPILOT_VERSION(AUTOPILOT_VERSION_DATA {
                // MISSION_FLOAT | MISSION_INT | COMMAND_INT | SET_POSITION_TARGET_LOCAL_NED |
                // MAVLINK2, and how integer parameters travel: PX4 bytewise (16,
                // PARAM_ENCODE_BYTEWISE), ArduPilot cast (131072, PARAM_ENCODE_C_CAST).
                capabilities: MavProtocolCapability::from_bits_truncate(
                    1 | 4
                        | 8
                        | 128
                        | 8192
                        | match self.flavour {
                            Flavour::Px4 => 16,
                            Flavour::ArduPilot => 131_072,
                        },
                ),
                uid: 0x5357_4152_4d00_0000 | u64::from(self.sysid),
                flight_sw_version: match self.flavour {
                    // 1.15.0 release, 4.5.0 release: major<<24 | minor<<16 | patch<<8 | type
                    Flavour::Px4 => (1 << 24) | (15 << 16) | 255,
                    Flavour::ArduPilot => (4 << 24) | (5 << 16) | 255,
                },
                vendor_id: 0x5350,
                product_id: 1,
                ..Default::default()
            }),
            msg::HOME_POSITION => {
                let (lat, lon, alt) = frame.to_geodetic(self.home);
                MavMessage::HOME_POSITION(HOME_POSITION_DATA {
                    latitude: (lat * 1e7).round() as i32,
                    longitude: (lon * 1e7).round() as i32,
                    altitude: (alt * 1000.0).round() as i32,
                    q: [1.0, 0.0, 0.0, 0.0],
                    time_usec: (now * 1e6) as u64,
                    ..Default::default()
                })
            }
            msg::GPS_RAW_INT => {
                // A healthy 3-D fix (what MAVSDK's health and QGroundControl's GPS show want).
                let (lat, lon, alt) = frame.to_geodetic(v.pos);
                let speed = v.vel.truncate().length();
                let cog = if speed > 0.1 {
                    (v.vel.y.atan2(v.vel.x).to_degrees().rem_euclid(360.0) * 100.0) as u16
                } else {
                    u16::MAX
                };
                MavMessage::GPS_RAW_INT(GPS_RAW_INT_DATA {
                    time_usec: (now * 1e6) as u64,
                    fix_type: GpsFixType::GPS_FIX_TYPE_3D_FIX,
                    lat: (lat * 1e7).round() as i32,
                    lon: (lon * 1e7).round() as i32,
                    alt: (alt * 1000.0).round() as i32,
                    eph: 80,
                    epv: 120,
                    vel: (speed * 100.0).round() as u16,
                    cog,
                    satellites_visible: 14,
                    ..Default::default()
                })
            }
            msg::VFR_HUD => {
                let (_, _, alt) = frame.to_geodetic(v.pos);
                let speed = v.vel.truncate().length();
                MavMessage::VFR_HUD(VFR_HUD_DATA {
                    airspeed: speed,
                    groundspeed: speed,
                    alt: alt as f32,
                    climb: -v.vel.z,
                    heading: (self.yaw.to_degrees().rem_euclid(360.0)) as i16,
                    throttle: if self.armed { 50 } else { 0 },
                })
            }
            // Deprecated, but MAVSDK and QGroundControl still ask for it.
            #[allow(deprecated)]
            msg::PROTOCOL_VERSION => MavMessage::PROTOCOL_VERSION(PROTOCOL_VERSION_DATA {
                version: 200,
                min_version: 100,
                max_version: 200,
                ..Default::default()
            }),
            msg::EXTENDED_SYS_STATE => MavMessage::EXTENDED_SYS_STATE(EXTENDED_SYS_STATE_DATA {
                vtol_state: MavVtolState::MAV_VTOL_STATE_UNDEFINED,
                landed_state: self.landed_state(),
            }),
            msg::OBSTACLE_DISTANCE => {
                let mut ranges = [0.0f32; 72];
                world.scan(sensor, v.pos, &mut ranges);
                let max_cm = (sensor.max_range() * 100.0) as u16;
                let mut distances = [0u16; 72];
                for (d, r) in distances.iter_mut().zip(ranges) {
                    // max_distance + 1 means "no obstacle within range".
                    *d = if r >= sensor.max_range() {
                        max_cm + 1
                    } else {
                        ((r * 100.0) as u16).max(1)
                    };
                }
                MavMessage::OBSTACLE_DISTANCE(OBSTACLE_DISTANCE_DATA {
                    time_usec: (now * 1e6) as u64,
                    distances,
                    min_distance: 10,
                    max_distance: max_cm,
                    sensor_type: MavDistanceSensor::MAV_DISTANCE_SENSOR_LASER,
                    increment: 5,
                    increment_f: 5.0,
                    angle_offset: 0.0,
                    frame: MavFrame::MAV_FRAME_LOCAL_NED,
                })
            }
            _ => return None,
        })
    }

    fn heartbeat(&self) -> HEARTBEAT_DATA {
        let mut base = MavModeFlag::MAV_MODE_FLAG_CUSTOM_MODE_ENABLED | self.mode_flags();
        if self.armed {
            base |= MavModeFlag::MAV_MODE_FLAG_SAFETY_ARMED;
        }
        HEARTBEAT_DATA {
            custom_mode: self.custom_mode,
            mavtype: MavType::MAV_TYPE_QUADROTOR,
            autopilot: self.flavour.autopilot(),
            base_mode: base,
            system_status: if self.crashed() {
                MavState::MAV_STATE_EMERGENCY
            } else if self.armed {
                MavState::MAV_STATE_ACTIVE
            } else {
                MavState::MAV_STATE_STANDBY
            },
            mavlink_version: 3,
        }
    }

    /// HEARTBEAT.base_mode's mode flags as each autopilot sets them: PX4 by main mode
    /// (get_mavlink_mode_state), ArduCopter stabilised and manual input in every mode,
    /// guided in the modes that navigate, never auto (GCS_MAVLINK_Copter::base_mode).
    fn mode_flags(&self) -> MavModeFlag {
        use MavModeFlag as F;
        let (manual, stabilize, guided, auto) = (
            F::MAV_MODE_FLAG_MANUAL_INPUT_ENABLED,
            F::MAV_MODE_FLAG_STABILIZE_ENABLED,
            F::MAV_MODE_FLAG_GUIDED_ENABLED,
            F::MAV_MODE_FLAG_AUTO_ENABLED,
        );
        match self.flavour {
            Flavour::Px4 => match ((self.custom_mode >> 16) & 0xff) as u8 {
                px4::MANUAL | px4::ALTCTL | px4::STABILIZED => manual | stabilize,
                px4::POSCTL => manual | stabilize | guided,
                px4::AUTO | px4::OFFBOARD => auto | stabilize | guided,
                px4::ACRO => manual,
                _ => F::empty(),
            },
            Flavour::ArduPilot => {
                use super::super::flavour::ardupilot as ap;
                let navigates = matches!(
                    self.custom_mode,
                    ap::AUTO | ap::GUIDED | ap::LOITER | ap::RTL | ap::POSHOLD | ap::BRAKE
                );
                manual | stabilize | if navigates { guided } else { F::empty() }
            }
        }
    }

    fn sys_status(&self) -> SYS_STATUS_DATA {
        // gyro, accel, mag, baro, GPS, rate/attitude/yaw/z/xy control, motors, AHRS, pre-arm.
        let present: u32 = 1
            | 2
            | 4
            | 8
            | 32
            | 1024
            | 2048
            | 4096
            | 8192
            | 16384
            | 32768
            | 2_097_152
            | 268_435_456;
        let mut health = present;
        if self.crashed() {
            // A crashed vehicle fails its pre-arm checks and its motor outputs.
            health &= !(268_435_456 | 32768);
        }
        SYS_STATUS_DATA {
            onboard_control_sensors_present: MavSysStatusSensor::from_bits_truncate(present),
            onboard_control_sensors_enabled: MavSysStatusSensor::from_bits_truncate(present),
            onboard_control_sensors_health: MavSysStatusSensor::from_bits_truncate(health),
            load: 250,
            voltage_battery: 16_200,
            current_battery: if self.armed { 1200 } else { 50 },
            battery_remaining: 95,
            ..Default::default()
        }
    }
}

/// A COMMAND_ACK to `from` for `cmd`.
pub fn ack(from: MavHeader, cmd: MavCmd, result: MavResult) -> MavMessage {
    MavMessage::COMMAND_ACK(COMMAND_ACK_DATA {
        command: cmd,
        result,
        progress: 0,
        result_param2: 0,
        target_system: from.system_id as u8,
        target_component: from.component_id,
    })
}

/// A STATUSTEXT of a text that fits one message (50 bytes; longer is cut).
pub fn statustext(severity: MavSeverity, text: &str) -> MavMessage {
    statustexts(severity, text, 0).swap_remove(0)
}

/// The STATUSTEXTs of `text`: one with id 0 when it fits 50 bytes (or `id` is 0: cut);
/// otherwise chunks of up to 50 bytes (cut between characters) with this `id` and
/// chunk_seq 0, 1, .., the last shorter than 50 bytes and so NUL-padded, which is how a
/// receiver knows it is the last (MAVLink's chunked form; an empty chunk ends a text of
/// whole chunks).
pub fn statustexts(severity: MavSeverity, text: &str, id: u16) -> Vec<MavMessage> {
    let msg = |part: &str, id: u16, chunk_seq: u8| {
        MavMessage::STATUSTEXT(STATUSTEXT_DATA {
            severity,
            text: part.into(),
            id,
            chunk_seq,
        })
    };
    if text.len() <= STATUSTEXT_LEN || id == 0 {
        return vec![msg(cut(text, STATUSTEXT_LEN).0, 0, 0)];
    }
    let mut out = Vec::new();
    let mut rest = text;
    // A u8 chunk_seq bounds a text to 256 chunks; ours are a line or two.
    while out.len() < 255 {
        let (part, tail) = cut(rest, STATUSTEXT_LEN);
        out.push(msg(part, id, out.len() as u8));
        if part.len() < STATUSTEXT_LEN {
            break;
        }
        rest = tail;
    }
    out
}

/// The text field's size (bytes).
const STATUSTEXT_LEN: usize = 50;

/// `s` split after at most `n` bytes, between characters.
fn cut(s: &str, n: usize) -> (&str, &str) {
    let mut end = n.min(s.len());
    while !s.is_char_boundary(end) {
        end -= 1;
    }
    s.split_at(end)
}

/// POSITION_TARGET_LOCAL_NED's type mask (yaw ignored) and its position (from `home`),
/// velocity and acceleration for `t`: an axis without a target is a set bit and a zero.
fn reported_target(t: &Axes, home: Vec3) -> (u16, [Vec3; 3]) {
    let mut bits = mask::YAW;
    let mut out = [Vec3::ZERO; 3];
    let groups = [(t.pos, home), (t.vel, Vec3::ZERO), (t.acc, Vec3::ZERO)];
    for (g, (axes, origin)) in groups.into_iter().enumerate() {
        for (i, x) in axes.into_iter().enumerate() {
            match x {
                Some(x) => out[g][i] = x - origin[i],
                None => bits |= 1 << (3 * g + i),
            }
        }
    }
    (bits, out)
}
