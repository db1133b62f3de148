//! A multirotor under its autopilot's velocity/position controller, as a point mass.
//!
//! The autopilot's inner loops (attitude, rate, motors) are abstracted into a first-order
//! response of the velocity to its setpoint, with acceleration and speed limits, quadratic
//! drag, process noise (gusts) and a command latency. Position setpoints close a P loop on
//! top, as PX4's and ArduPilot's position controllers do. Takeoff, land and hold are the
//! behaviours the MAVLink SITL maps its flight modes onto.

use rand::Rng;
use rand_distr::StandardNormal;
use serde::{Deserialize, Serialize};

use crate::Vec3;
use crate::rng::SimRng;

mod axes;
pub use axes::Axes;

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

/// What the autopilot is asked to do.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum Command {
    /// Track a velocity (NED, m/s).
    Velocity(Vec3),
    /// Fly to a position (NED, m).
    Position(Vec3),
    /// Fly to a position with a velocity feed-forward.
    PositionVelocity(Vec3, Vec3),
    /// Per-axis targets (an offboard setpoint that mixes kinds or carries accelerations).
    Axes(Axes),
    /// Hold the position where the command takes effect.
    Hold,
    /// Climb vertically to this altitude above ground (m), then hold.
    Takeoff(f32),
    /// Descend vertically to the ground, then idle.
    Land,
    /// Motors off: on the ground it stays, in the air it falls.
    Idle,
}

/// The behaviour in force, with any target captured when it took effect.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum Active {
    /// Tracking a velocity.
    Velocity(Vec3),
    /// Tracking a position with a feed-forward velocity.
    Position(Vec3, Vec3),
    /// Tracking per-axis targets.
    Axes(Axes),
    /// Climbing to a target position.
    Takeoff(Vec3),
    /// Descending above a horizontal position.
    Land(Vec3),
    /// Motors off.
    Idle,
}

const QUEUE: usize = 8;

/// One vehicle's state and its pending commands.
#[derive(Clone, Debug)]
pub struct Vehicle {
    /// Parameters (fixed for the vehicle's life).
    pub params: VehicleParams,
    /// Position, world NED (m).
    pub pos: Vec3,
    /// Velocity, world NED (m/s).
    pub vel: Vec3,
    /// Acceleration of the last step (m/s^2).
    pub accel: Vec3,
    active: Active,
    time: f64,
    queue: [(f64, Command); QUEUE],
    queued: usize,
}

impl Vehicle {
    /// A vehicle at rest at `pos`. Airborne ones start holding there, grounded ones idle.
    pub fn new(params: VehicleParams, pos: Vec3) -> Self {
        let active = if -pos.z > 0.05 {
            Active::Position(pos, Vec3::ZERO)
        } else {
            Active::Idle
        };
        Self {
            params,
            pos,
            vel: Vec3::ZERO,
            accel: Vec3::ZERO,
            active,
            time: 0.0,
            queue: [(0.0, Command::Idle); QUEUE],
            queued: 0,
        }
    }

    /// Altitude above ground (m).
    pub fn altitude(&self) -> f32 {
        -self.pos.z
    }

    /// Whether the vehicle rests on the ground.
    pub fn on_ground(&self) -> bool {
        self.pos.z >= 0.0 && self.vel.length_squared() < 1e-4
    }

    /// The behaviour in force now.
    pub fn active(&self) -> Active {
        self.active
    }

    /// Simulation time of this vehicle (s).
    pub fn time(&self) -> f64 {
        self.time
    }

    /// Queues `cmd` to take effect after the vehicle's latency. Non-finite numbers are the
    /// caller's bug; they are refused here so NaN can never reach the state.
    pub fn command(&mut self, cmd: Command) -> Result<(), NonFinite> {
        let finite = match cmd {
            Command::Velocity(v) | Command::Position(v) => v.is_finite(),
            Command::PositionVelocity(p, v) => p.is_finite() && v.is_finite(),
            Command::Axes(t) => t.is_valid(),
            Command::Takeoff(a) => a.is_finite(),
            Command::Hold | Command::Land | Command::Idle => true,
        };
        if !finite {
            return Err(NonFinite);
        }
        if self.queued == QUEUE {
            // Full: the oldest pending command takes effect early rather than being lost.
            self.activate(self.queue[0].1);
            self.queue.copy_within(1.., 0);
            self.queued -= 1;
        }
        self.queue[self.queued] = (self.time + f64::from(self.params.latency), cmd);
        self.queued += 1;
        Ok(())
    }

    fn activate(&mut self, cmd: Command) {
        let here = self.pos;
        self.active = match cmd {
            Command::Velocity(v) => Active::Velocity(v),
            Command::Position(p) => Active::Position(p, Vec3::ZERO),
            Command::PositionVelocity(p, v) => Active::Position(p, v),
            Command::Axes(t) => Active::Axes(t),
            Command::Hold => Active::Position(here, Vec3::ZERO),
            Command::Takeoff(alt) => Active::Takeoff(Vec3::new(here.x, here.y, -alt)),
            Command::Land => Active::Land(here),
            Command::Idle => Active::Idle,
        };
    }

    /// Moves the vehicle `depth` along `normal` (out of a surface it penetrates) and removes
    /// its velocity into that surface.
    #[inline]
    pub fn push_out(&mut self, normal: Vec3, depth: f32) {
        self.pos += normal * depth;
        let into = self.vel.dot(normal);
        if into < 0.0 {
            self.vel -= normal * into;
        }
    }

    /// Advances the vehicle by `dt` seconds.
    pub fn step(&mut self, dt: f32, rng: &mut SimRng) {
        while self.queued > 0 && self.queue[0].0 <= self.time + 1e-9 {
            self.activate(self.queue[0].1);
            self.queue.copy_within(1.., 0);
            self.queued -= 1;
        }
        let p = &self.params;
        let mut acc_ff = None;
        let v_des = match self.active {
            Active::Velocity(v) => Some(v),
            Active::Axes(t) => {
                let (v, ff) = t.demand(self.pos, self.vel, p.pos_gain);
                acc_ff = Some(ff);
                Some(v)
            }
            Active::Position(target, ff) => Some((target - self.pos) * p.pos_gain + ff),
            Active::Takeoff(target) => {
                let mut v = (target - self.pos) * p.pos_gain;
                v.z = v.z.clamp(-p.takeoff_speed, p.takeoff_speed);
                if (target.z - self.pos.z).abs() < 0.05 {
                    self.active = Active::Position(target, Vec3::ZERO);
                }
                Some(v)
            }
            Active::Land(xy) => {
                let mut v = (xy - self.pos) * p.pos_gain;
                v.z = p.land_speed;
                Some(v)
            }
            Active::Idle => None,
        };
        let mut a = match v_des {
            Some(v) => {
                let v = clamp_hv(v, p.max_speed_h, p.max_speed_v);
                let a = (v - self.vel) / p.tau;
                clamp_hv(acc_ff.map_or(a, |ff| a + ff), p.max_accel_h, p.max_accel_v)
            }
            // Motors off: gravity.
            None => Vec3::new(0.0, 0.0, 9.81),
        };
        a -= self.vel * (self.vel.length() * p.drag);
        if v_des.is_some() && p.noise_accel > 0.0 {
            let n: [f32; 3] = [
                rng.sample(StandardNormal),
                rng.sample(StandardNormal),
                rng.sample(StandardNormal),
            ];
            a += Vec3::from_array(n) * p.noise_accel;
        }
        self.vel += a * dt;
        self.pos += self.vel * dt;
        self.accel = a;
        if self.pos.z >= 0.0 {
            // The ground: no further down, and friction stops a grounded vehicle.
            self.pos.z = 0.0;
            if self.vel.z > 0.0 || matches!(self.active, Active::Idle | Active::Land(_)) {
                self.vel = Vec3::ZERO;
            }
            if matches!(self.active, Active::Land(_)) {
                self.active = Active::Idle;
            }
        }
        self.time += f64::from(dt);
    }
}

/// A command carried a NaN or infinity and was refused.
#[derive(Clone, Copy, Debug, PartialEq, Eq, thiserror::Error)]
#[error("command refused: it holds a non-finite number")]
pub struct NonFinite;

/// Clamps the horizontal norm to `h` and the vertical component to `[-v, v]`.
#[inline]
pub fn clamp_hv(x: Vec3, h: f32, v: f32) -> Vec3 {
    let n = (x.x * x.x + x.y * x.y).sqrt();
    let s = if n > h { h / n } else { 1.0 };
    Vec3::new(x.x * s, x.y * s, x.z.clamp(-v, v))
}

#[cfg(test)]
mod tests;
