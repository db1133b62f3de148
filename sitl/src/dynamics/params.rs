//! A vehicle's physical and controller parameters, and the ranges each drone's are drawn
//! from at reset (domain randomisation).

use rand::Rng;
use serde::{Deserialize, Serialize};

use crate::rng::SimRng;

/// Physical and controller parameters of one vehicle.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct VehicleParams {
    /// Velocity response time constant (s).
    pub tau: f32,
    /// Delay between a command and its effect (s).
    pub latency: f32,
    /// Horizontal speed limit of the controller (m/s).
    pub max_speed_h: f32,
    /// Vertical speed limit of the controller (m/s).
    pub max_speed_v: f32,
    /// Horizontal acceleration limit (m/s^2).
    pub max_accel_h: f32,
    /// Vertical acceleration limit (m/s^2).
    pub max_accel_v: f32,
    /// Quadratic drag coefficient (1/m): deceleration `drag * |v| * v`.
    pub drag: f32,
    /// Standard deviation of the gust acceleration per axis (m/s^2).
    pub noise_accel: f32,
    /// Position controller gain (1/s).
    pub pos_gain: f32,
    /// Climb speed during takeoff (m/s).
    pub takeoff_speed: f32,
    /// Descent speed during landing (m/s).
    pub land_speed: f32,
    /// Collision radius of the airframe (m).
    pub radius: f32,
}

impl Default for VehicleParams {
    fn default() -> Self {
        Self {
            tau: 0.3,
            latency: 0.04,
            max_speed_h: 6.0,
            max_speed_v: 2.5,
            max_accel_h: 6.0,
            max_accel_v: 4.0,
            drag: 0.01,
            noise_accel: 0.2,
            pos_gain: 1.0,
            takeoff_speed: 1.5,
            land_speed: 0.7,
            radius: crate::rules::DRONE_RADIUS,
        }
    }
}

/// Ranges from which each drone's parameters are drawn at reset (domain randomisation), so
/// a policy does not overfit one response and transfers to real autopilots.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ParamRanges {
    /// Time constant range (s).
    pub tau: (f32, f32),
    /// Latency range (s).
    pub latency: (f32, f32),
    /// Horizontal acceleration limit range (m/s^2).
    pub max_accel_h: (f32, f32),
    /// Horizontal speed limit range of the controller (m/s).
    pub max_speed_h: (f32, f32),
    /// Gust noise range (m/s^2).
    pub noise_accel: (f32, f32),
    /// Everything not randomised.
    pub base: VehicleParams,
}

impl Default for ParamRanges {
    fn default() -> Self {
        Self {
            tau: (0.2, 0.45),
            latency: (0.0, 0.08),
            max_accel_h: (4.0, 8.0),
            max_speed_h: (5.5, 7.0),
            noise_accel: (0.05, 0.4),
            base: VehicleParams::default(),
        }
    }
}

impl ParamRanges {
    /// No randomisation: every draw is `p`.
    pub fn fixed(p: VehicleParams) -> Self {
        Self {
            tau: (p.tau, p.tau),
            latency: (p.latency, p.latency),
            max_accel_h: (p.max_accel_h, p.max_accel_h),
            max_speed_h: (p.max_speed_h, p.max_speed_h),
            noise_accel: (p.noise_accel, p.noise_accel),
            base: p,
        }
    }

    /// Checks every bound, naming the field: finite, low <= high, within what an airframe
    /// can be (a NaN or a huge gust would reach every observation and reward).
    pub fn check(&self) -> Result<(), (&'static str, String)> {
        let b = &self.base;
        // (field, value, least, most, whether it must be above its least): a time constant,
        // speed, acceleration, gain or radius must; a latency, drag or gust may be 0.
        let ranges = [
            ("dynamics.tau", self.tau, 0.0, 60.0, true),
            ("dynamics.latency", self.latency, 0.0, 10.0, false),
            ("dynamics.max_accel_h", self.max_accel_h, 0.0, 1000.0, true),
            ("dynamics.max_speed_h", self.max_speed_h, 0.0, 1000.0, true),
            ("dynamics.noise_accel", self.noise_accel, 0.0, 100.0, false),
        ];
        for (name, (lo, hi), least, most, above) in ranges {
            if !(lo <= hi && within(lo, least, most, above) && within(hi, least, most, above)) {
                let low = if above { "<" } else { "<=" };
                return Err((
                    name,
                    format!(
                        "must be [low, high] with {least} {low} low <= high <= {most}, got [{lo}, {hi}]"
                    ),
                ));
            }
        }
        let values = [
            ("dynamics.base.tau", b.tau, 0.0, 60.0, true),
            ("dynamics.base.latency", b.latency, 0.0, 10.0, false),
            (
                "dynamics.base.max_speed_h",
                b.max_speed_h,
                0.0,
                1000.0,
                true,
            ),
            (
                "dynamics.base.max_speed_v",
                b.max_speed_v,
                0.0,
                1000.0,
                true,
            ),
            (
                "dynamics.base.max_accel_h",
                b.max_accel_h,
                0.0,
                1000.0,
                true,
            ),
            (
                "dynamics.base.max_accel_v",
                b.max_accel_v,
                0.0,
                1000.0,
                true,
            ),
            ("dynamics.base.drag", b.drag, 0.0, 100.0, false),
            (
                "dynamics.base.noise_accel",
                b.noise_accel,
                0.0,
                100.0,
                false,
            ),
            ("dynamics.base.pos_gain", b.pos_gain, 0.0, 100.0, true),
            (
                "dynamics.base.takeoff_speed",
                b.takeoff_speed,
                0.0,
                100.0,
                true,
            ),
            ("dynamics.base.land_speed", b.land_speed, 0.0, 100.0, true),
            ("dynamics.base.radius", b.radius, 0.0, 10.0, true),
        ];
        for (name, v, least, most, above) in values {
            if !within(v, least, most, above) {
                let low = if above { "above" } else { "at least" };
                return Err((
                    name,
                    format!("must be {low} {least} and at most {most}, got {v}"),
                ));
            }
        }
        Ok(())
    }

    /// Draws one vehicle's parameters.
    pub fn sample(&self, rng: &mut SimRng) -> VehicleParams {
        let mut draw = |(lo, hi): (f32, f32)| {
            if hi > lo {
                rng.random_range(lo..=hi)
            } else {
                lo
            }
        };
        VehicleParams {
            tau: draw(self.tau),
            latency: draw(self.latency),
            max_accel_h: draw(self.max_accel_h),
            max_speed_h: draw(self.max_speed_h),
            noise_accel: draw(self.noise_accel),
            ..self.base
        }
    }
}

/// Whether `v` is a number in `least..=most` (above `least` when `above`).
fn within(v: f32, least: f32, most: f32, above: bool) -> bool {
    v.is_finite() && v <= most && if above { v > least } else { v >= least }
}
