//! Per-axis targets, as PX4's position controller reads an offboard setpoint: each axis
//! flies its position (with any velocity and acceleration fed forward), else its velocity,
//! else its acceleration.

use crate::Vec3;

/// Targets per axis (world NED); `None` leaves the axis to the next kind down.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct Axes {
    /// Position (m).
    pub pos: [Option<f32>; 3],
    /// Velocity (m/s): a feed-forward where the axis has a position.
    pub vel: [Option<f32>; 3],
    /// Acceleration (m/s^2): a feed-forward where the axis has a velocity or position.
    pub acc: [Option<f32>; 3],
}

impl Axes {
    /// Position only.
    pub fn position(p: Vec3) -> Self {
        Self {
            pos: p.to_array().map(Some),
            ..Self::default()
        }
    }

    /// Velocity only.
    pub fn velocity(v: Vec3) -> Self {
        Self {
            vel: v.to_array().map(Some),
            ..Self::default()
        }
    }

    /// Whether every axis has a target and every target is a number.
    pub fn is_valid(&self) -> bool {
        let finite = |a: &[Option<f32>; 3]| a.iter().flatten().all(|x| x.is_finite());
        finite(&self.pos)
            && finite(&self.vel)
            && finite(&self.acc)
            && (0..3).all(|i| self.pos[i].or(self.vel[i]).or(self.acc[i]).is_some())
    }

    /// Whether any axis has a position target.
    pub fn has_position(&self) -> bool {
        self.pos.iter().any(Option::is_some)
    }

    /// Without its velocity and acceleration targets (`None` when it has no position).
    pub fn position_part(&self) -> Option<Self> {
        self.has_position().then_some(Self {
            pos: self.pos,
            ..Self::default()
        })
    }

    /// The velocity the controller asks for at `pos` moving at `vel` with position gain
    /// `gain`, and the acceleration fed forward on top of the velocity loop. An axis with
    /// only an acceleration asks for the velocity it has, so its loop adds nothing.
    pub fn demand(&self, pos: Vec3, vel: Vec3, gain: f32) -> (Vec3, Vec3) {
        let (p, v) = (pos.to_array(), vel.to_array());
        let want: [f32; 3] = std::array::from_fn(|i| match (self.pos[i], self.vel[i]) {
            (Some(t), ff) => (t - p[i]) * gain + ff.unwrap_or(0.0),
            (None, Some(t)) => t,
            (None, None) => v[i],
        });
        let ff = self.acc.map(|a| a.unwrap_or(0.0));
        (Vec3::from_array(want), Vec3::from_array(ff))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn each_axis_flies_the_highest_kind_it_has() {
        let t = Axes {
            pos: [Some(10.0), Some(0.0), None],
            vel: [Some(1.0), None, Some(-2.0)],
            acc: [None, Some(0.5), Some(3.0)],
        };
        let (want, ff) = t.demand(Vec3::new(4.0, 2.0, -5.0), Vec3::new(0.0, 0.0, 7.0), 0.5);
        assert_eq!(want, Vec3::new(3.0 + 1.0, -1.0, -2.0));
        assert_eq!(ff, Vec3::new(0.0, 0.5, 3.0));
        let accel_only = Axes {
            acc: [Some(1.0); 3],
            ..Axes::default()
        };
        let (want, _) = accel_only.demand(Vec3::ZERO, Vec3::new(1.0, 2.0, 3.0), 1.0);
        assert_eq!(want, Vec3::new(1.0, 2.0, 3.0));
    }

    #[test]
    fn an_axis_without_a_target_or_a_nan_is_not_valid() {
        assert!(Axes::velocity(Vec3::X).is_valid());
        let mut t = Axes::velocity(Vec3::X);
        t.vel[2] = None;
        assert!(!t.is_valid());
        t.acc[2] = Some(0.0);
        assert!(t.is_valid());
        t.acc[0] = Some(f32::NAN);
        assert!(!t.is_valid());
        assert!(!Axes::default().is_valid());
    }
}
