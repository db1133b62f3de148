//! The observation token layout: which float of a token means what.

use serde::Serialize;

/// One named field of a token.
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct Field {
    /// Name, stable across versions of the same [`super::TASK_VERSION`].
    pub name: &'static str,
    /// First float.
    pub offset: usize,
    /// Number of floats.
    pub len: usize,
    /// Unit of the values as they appear in the buffer.
    pub unit: &'static str,
    /// Meaning for the ego token and for a neighbour token.
    pub doc: &'static str,
}

/// The layout of every token (ego and neighbour tokens share it; fields that do not apply
/// are zero). Values are raw SI units in the heading-free world NED frame; normalisation
/// is the model's job (it is baked into the exported graph).
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct TokenLayout {
    rays: usize,
}

impl TokenLayout {
    /// 1 when the token holds a drone, 0 for padding (also the attention mask).
    pub const VALID: usize = 0;
    /// 1 for the ego token, 0 for neighbours.
    pub const IS_EGO: usize = 1;
    /// Ego: goal minus position. Neighbour: its position minus the ego's. (3, m)
    pub const REL_POS: usize = 2;
    /// Ego: its velocity. Neighbour: its velocity minus the ego's. (3, m/s)
    pub const VEL: usize = 5;
    /// Norm of `REL_POS` (m).
    pub const DIST: usize = 8;
    /// That drone's last action, in action units [-1, 1]. (3)
    pub const LAST_ACTION: usize = 9;
    /// That drone's last total reward.
    pub const LAST_REWARD: usize = 12;
    /// 1 once that drone has reached its goal (it then hovers there).
    pub const ARRIVED: usize = 13;
    /// That drone's altitude above ground (m).
    pub const ALTITUDE: usize = 14;
    /// Ego only: range readings, ray k at k*360/K degrees clockwise from north (m).
    pub const RANGES: usize = 15;

    /// The layout for a sensor of `rays` rays.
    pub fn new(rays: usize) -> Self {
        Self { rays }
    }

    /// Floats per token.
    pub fn width(&self) -> usize {
        Self::RANGES + self.rays
    }

    /// Number of range readings.
    pub fn rays(&self) -> usize {
        self.rays
    }

    /// Every field in order: the machine-readable form of `docs/task.md`.
    pub fn fields(&self) -> Vec<Field> {
        vec![
            Field {
                name: "valid",
                offset: Self::VALID,
                len: 1,
                unit: "flag",
                doc: "1 = a drone, 0 = padding",
            },
            Field {
                name: "is_ego",
                offset: Self::IS_EGO,
                len: 1,
                unit: "flag",
                doc: "1 = the observing drone",
            },
            Field {
                name: "rel_pos",
                offset: Self::REL_POS,
                len: 3,
                unit: "m",
                doc: "ego: goal - position; neighbour: its position - ego position (NED)",
            },
            Field {
                name: "vel",
                offset: Self::VEL,
                len: 3,
                unit: "m/s",
                doc: "ego: velocity; neighbour: its velocity - ego velocity (NED)",
            },
            Field {
                name: "dist",
                offset: Self::DIST,
                len: 1,
                unit: "m",
                doc: "norm of rel_pos",
            },
            Field {
                name: "last_action",
                offset: Self::LAST_ACTION,
                len: 3,
                unit: "action",
                doc: "that drone's previous action, clipped to [-1, 1]",
            },
            Field {
                name: "last_reward",
                offset: Self::LAST_REWARD,
                len: 1,
                unit: "reward",
                doc: "that drone's previous total reward",
            },
            Field {
                name: "arrived",
                offset: Self::ARRIVED,
                len: 1,
                unit: "flag",
                doc: "1 once that drone reached its goal",
            },
            Field {
                name: "altitude",
                offset: Self::ALTITUDE,
                len: 1,
                unit: "m",
                doc: "that drone's altitude above ground",
            },
            Field {
                name: "ranges",
                offset: Self::RANGES,
                len: self.rays,
                unit: "m",
                doc: "ego only: range ray k at k*360/K deg clockwise from north to anything whose top rises above sensor.band below the drone, capped at max_range; 0 for neighbours",
            },
        ]
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn fields_tile_the_token_exactly() {
        for rays in [8, 16, 32] {
            let l = TokenLayout::new(rays);
            let mut next = 0;
            for f in l.fields() {
                assert_eq!(f.offset, next, "{} starts where the previous ends", f.name);
                next += f.len;
            }
            assert_eq!(next, l.width());
        }
        assert_eq!(TokenLayout::new(16).width(), 31);
    }
}
