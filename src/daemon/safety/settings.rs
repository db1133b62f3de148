//! `[safety]` and `[safety.geofence]` of `swarm.toml`: the layer's settings, with their
//! defaults (the file's other sections are `daemon::config`'s).

use serde::{Deserialize, Serialize};

/// `[safety]`: the layer between the policy and the wire.
#[derive(Clone, Debug, Serialize, Deserialize, PartialEq)]
#[serde(deny_unknown_fields, default)]
pub struct SafetyConfig {
    /// Horizontal speed limit (m/s).
    pub max_speed_h: f32,
    /// Vertical speed limit (m/s).
    pub max_speed_v: f32,
    /// Minimum separation between drones, centre to centre (m).
    pub min_separation: f32,
    /// Minimum distance from obstacle surfaces (m).
    pub obstacle_margin: f32,
    /// How far ahead the drone-drone shield predicts (s); inside a margin, how fast the
    /// shields push back out (margin depth / horizon).
    pub horizon_s: f32,
    /// Deceleration the obstacle and fence shields count on (m/s^2); below the slowest
    /// airframe's limit, so a drone can always brake as assumed.
    pub brake_accel: f32,
    /// Time from a setpoint being computed to the airframe braking (s): control tick,
    /// telemetry age, link and autopilot latency, with room to spare.
    pub reaction_s: f32,
    /// The autopilot's velocity time constant (s): how long its velocity takes to follow
    /// a setpoint (63%); the shields lead their setpoints by it.
    pub response_s: f32,
    /// Position telemetry older than this makes a vehicle stale: it is not commanded (s).
    pub telemetry_timeout_s: f32,
    /// No frame for this long: the link is lost (s).
    pub link_timeout_s: f32,
    /// A policy output older than this is not sent (s).
    pub policy_timeout_s: f32,
    /// Stale or quarantined vehicles count as static obstacles of this radius (m).
    pub stale_radius: f32,
    /// A stop or mission-end landing starts from a column with this much horizontal room
    /// from every obstacle and the fence (m); a drone with less is first flown, shielded,
    /// to the nearest such column (`safety::landing`).
    pub landing_clearance: f32,
    /// How far to look for that column (m); beyond it the drone lands where it is.
    pub landing_search: f32,
    /// Speed of that flight (m/s).
    pub clearing_speed: f32,
    /// The separation, obstacle and fence shields (speed clamps, NaN repair and staleness
    /// rules always apply). Off only to measure what the policy alone flies, in
    /// simulation (`eval --via-mavlink N --unshielded`); never on real vehicles.
    pub shields: bool,
    /// Required, besides `shields = false`, to fly without the shields: a flight
    /// configuration that turns them off by mistake is refused.
    pub i_know_this_is_unsafe: bool,
    /// The region and altitude band the drones stay inside.
    pub geofence: Geofence,
}

impl Default for SafetyConfig {
    fn default() -> Self {
        Self {
            max_speed_h: 5.0,
            max_speed_v: 2.0,
            min_separation: 1.5,
            obstacle_margin: 0.6,
            horizon_s: 1.0,
            brake_accel: 3.0,
            reaction_s: 0.4,
            response_s: 0.45,
            telemetry_timeout_s: 0.5,
            link_timeout_s: 1.0,
            policy_timeout_s: 0.25,
            stale_radius: 3.0,
            landing_clearance: 1.5,
            landing_search: 20.0,
            clearing_speed: 1.5,
            shields: true,
            i_know_this_is_unsafe: false,
            geofence: Geofence::default(),
        }
    }
}

/// `[safety.geofence]`: a horizontal region and an altitude band (shared frame).
#[derive(Clone, Debug, Serialize, Deserialize, PartialEq)]
#[serde(deny_unknown_fields, default)]
pub struct Geofence {
    /// Horizontal polygon `[[north, east], ...]` (m); empty = the map's arena box.
    pub polygon: Vec<[f32; 2]>,
    /// Lowest altitude above the frame origin (m); `None` = the arena floor.
    pub alt_min: Option<f32>,
    /// Highest altitude (m); `None` = the arena ceiling.
    pub alt_max: Option<f32>,
    /// Keep this far inside the fence (m).
    pub margin: f32,
}

impl Default for Geofence {
    fn default() -> Self {
        Self {
            polygon: Vec::new(),
            alt_min: None,
            alt_max: None,
            margin: 1.0,
        }
    }
}
