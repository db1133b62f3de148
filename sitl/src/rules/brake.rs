//! The braking rule toward a surface and the separation rule between two drones.

use crate::Vec3;

/// A correction smaller than this (m/s) is float rounding between two computations of one
/// rule (a policy's braking layer put the setpoint on the limit, the shield recomputes
/// it): applied, but not reported as a change. Without it most of the separation bends
/// counted for a demo drone were a few micrometres per second.
pub const ROUNDING: f32 = 1e-3;

/// The braking rule toward a surface, judged from where the drone is and how fast it
/// already closes (not from a predicted point: a point predicted ahead can lie beyond a
/// thin obstacle, whose nearest face then points the wrong way).
///
/// The safe approach speed toward a surface `gap` metres beyond the keep-out distance is
/// the one from which the drone still stops in time, reacting for `reaction` seconds and
/// then braking at `accel` (the rule PX4's collision prevention uses). The autopilot
/// tracks a setpoint with a first-order lag of `response` seconds, so the setpoint must
/// lead: it is the safe speed minus what the lag would otherwise carry past the curve (a
/// control barrier on the first-order response). tools/trainer/brake.py is this rule in
/// torch, for the exported graphs; tests/models/ checks the two agree.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Brake {
    /// Deceleration (m/s^2).
    pub accel: f32,
    /// Reaction time (s).
    pub reaction: f32,
    /// The autopilot's velocity time constant (s).
    pub response: f32,
    /// Inside the margin, back out at `depth / horizon` (s).
    pub horizon: f32,
}

impl Brake {
    /// The largest speed toward a surface `gap` metres beyond the keep-out distance from
    /// which the drone still stops in time; negative (move away) inside that distance.
    pub fn safe_speed(&self, gap: f32) -> f32 {
        if gap <= 0.0 {
            return gap / self.horizon;
        }
        // Solve reaction * u + u^2 / (2 accel) = gap for u.
        let at = self.accel * self.reaction;
        -at + (at * at + 2.0 * self.accel * gap).sqrt()
    }

    /// The largest approach setpoint for a drone closing at `closing` m/s, `gap` metres
    /// beyond the keep-out distance: with h = safe_speed(gap) - closing, the setpoint keeps
    /// dh/dt >= -h / response under the first-order lag.
    pub fn allowed(&self, gap: f32, closing: f32) -> f32 {
        let safe = self.safe_speed(gap);
        if gap <= 0.0 {
            return safe;
        }
        // d(safe_speed)/d(gap), times the closing speed: how fast the curve falls.
        let slope = self.accel / (safe + self.accel * self.reaction);
        safe - self.response * slope * closing.max(0.0)
    }

    /// Removes from `v` whatever approach toward a surface with outward normal `n`, `gap`
    /// metres beyond the keep-out distance, exceeds [`Self::allowed`] for a drone moving at
    /// `v_now`; true when that was more than [`ROUNDING`].
    pub fn limit(&self, v: &mut Vec3, v_now: Vec3, n: Vec3, gap: f32) -> bool {
        let approach = -v.dot(n);
        let allowed = self.allowed(gap, -v_now.dot(n));
        if approach > allowed {
            *v += n * (approach - allowed);
        }
        approach - allowed > ROUNDING
    }
}

/// The separation rule between two drones: never close faster than the gap beyond
/// `keep_out` (centre to centre, m) over `horizon` seconds allows.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Separation {
    /// Keep this far apart, centre to centre (m).
    pub keep_out: f32,
    /// Close what is left of the gap no faster than over this time (s).
    pub horizon: f32,
}

impl Separation {
    /// Whether a drone at most `max_speed` fast, `dist` from the other, is bound by the
    /// rule: farther, both together cannot close the gap within the horizon (and at a
    /// vanishing distance there is no direction to judge).
    pub fn applies(&self, dist: f32, max_speed: f32) -> bool {
        dist > 1e-3 && dist <= self.keep_out + (max_speed * 2.0) * self.horizon
    }

    /// The largest closing speed at `dist` for a drone that takes `share` of the
    /// correction (1/2 when the other one is bound by the same rule).
    pub fn allowed(&self, dist: f32, share: f32) -> f32 {
        (dist - self.keep_out) / self.horizon * share
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_safe_speed_stops_the_drone_within_the_gap() {
        let b = Brake {
            accel: 3.0,
            reaction: 0.4,
            response: 0.45,
            horizon: 1.0,
        };
        let u = b.safe_speed(4.0);
        assert!((b.reaction * u + u * u / (2.0 * b.accel) - 4.0).abs() < 1e-4);
        assert!(b.safe_speed(-0.5) < 0.0);
        // Already closing fast, the setpoint must lead below the safe speed.
        assert!(b.allowed(4.0, u) < u && b.allowed(4.0, 0.0) == u);
    }

    #[test]
    fn a_correction_within_rounding_is_made_but_not_reported() {
        let b = Brake {
            accel: 3.0,
            reaction: 0.4,
            response: 0.45,
            horizon: 1.0,
        };
        let n = Vec3::NEG_X;
        let on_limit = b.allowed(2.0, 0.0);
        for (over, reported) in [(1e-5, false), (0.01, true), (-0.1, false)] {
            let mut v = Vec3::new(on_limit + over, 0.0, 0.0);
            assert_eq!(b.limit(&mut v, Vec3::ZERO, n, 2.0), reported, "{over}");
            assert!(v.x <= on_limit + 1e-6, "{over}: {v}");
        }
    }

    #[test]
    fn separation_binds_within_reach_and_shares_the_gap() {
        let s = Separation {
            keep_out: 1.5,
            horizon: 1.0,
        };
        assert!(s.applies(3.0, 5.0) && !s.applies(11.6, 5.0) && !s.applies(0.0, 5.0));
        assert!(!s.applies(f32::NAN, 5.0));
        assert_eq!(s.allowed(2.5, 0.5), 0.5);
        assert_eq!(s.allowed(1.0, 1.0), -0.5);
    }
}
