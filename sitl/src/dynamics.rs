//! A multirotor under its autopilot's velocity/position controller, as a point mass.
//!
//! The autopilot's inner loops (attitude, rate, motors) are abstracted into a first-order
//! response of the velocity to its setpoint, with acceleration and speed limits, quadratic
//! drag, process noise (gusts) and a command latency. Position setpoints close a P loop on
//! top, as PX4's and ArduPilot's position controllers do. Takeoff, land and hold are the
//! behaviours the MAVLink SITL maps its flight modes onto.

use rand::Rng;
use rand_distr::StandardNormal;

use crate::Vec3;
use crate::rng::SimRng;

mod axes;
mod params;
pub use axes::Axes;
pub use params::{ParamRanges, VehicleParams};

/// What the autopilot is asked to do.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum Command {
    /// Track a velocity (NED, m/s).
    Velocity(Vec3),
    /// Fly to a position (NED, m).
    Position(Vec3),
    /// Per-axis targets: what an offboard or guided setpoint asks for.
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
