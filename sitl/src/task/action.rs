//! The action mapping: policy output in [-1, 1]^3 to a bounded NED velocity setpoint.

use crate::Vec3;
use crate::dynamics::clamp_hv;

/// Maps actions to velocity setpoints. The same mapping runs in training and on the daemon.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct ActionMap {
    /// Horizontal speed at |a| = 1 and the bound of the horizontal norm (m/s).
    pub max_speed_h: f32,
    /// Vertical speed at |a_z| = 1 (m/s).
    pub max_speed_v: f32,
}

/// An action after sanitising: what the policy meant, and whether it had to be repaired.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct SanitisedAction {
    /// Clipped action in [-1, 1]^3 (non-finite components replaced by 0).
    pub action: [f32; 3],
    /// The velocity setpoint (NED, m/s): horizontal norm <= max_speed_h, |vz| <= max_speed_v.
    pub velocity: Vec3,
    /// True when a component was NaN or infinite.
    pub repaired: bool,
}

impl ActionMap {
    /// Sanitises and maps one action: components clipped to [-1, 1], non-finite ones set to
    /// zero (and reported), then scaled, and the horizontal norm capped (so diagonal moves
    /// are no faster than straight ones).
    #[inline]
    pub fn map(&self, a: [f32; 3]) -> SanitisedAction {
        let mut repaired = false;
        let action = a.map(|x| {
            if x.is_finite() {
                x.clamp(-1.0, 1.0)
            } else {
                repaired = true;
                0.0
            }
        });
        let v = Vec3::new(
            action[0] * self.max_speed_h,
            action[1] * self.max_speed_h,
            action[2] * self.max_speed_v,
        );
        SanitisedAction {
            action,
            velocity: clamp_hv(v, self.max_speed_h, self.max_speed_v),
            repaired,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn clips_scales_and_repairs() {
        let m = ActionMap {
            max_speed_h: 5.0,
            max_speed_v: 2.0,
        };
        let s = m.map([0.5, 0.0, -1.0]);
        assert_eq!(s.velocity, Vec3::new(2.5, 0.0, -2.0));
        assert!(!s.repaired);
        let s = m.map([3.0, 3.0, 9.0]);
        assert_eq!(s.action, [1.0, 1.0, 1.0]);
        assert!((s.velocity.truncate().length() - 5.0).abs() < 1e-5);
        assert_eq!(s.velocity.z, 2.0);
        let s = m.map([f32::NAN, f32::INFINITY, 0.2]);
        assert!(s.repaired);
        assert_eq!(s.action, [0.0, 0.0, 0.2]);
        assert!(s.velocity.is_finite());
    }
}
