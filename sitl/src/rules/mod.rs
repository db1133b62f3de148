//! The per-drone rules that simulation and flight must compute identically: the airframe,
//! the braking and separation rules, and one drone's episode ledger (contacts and reward
//! terms). [`crate::env::SwarmEnv`] and the daemon both hold a [`Ledger`] per drone; the
//! daemon's shield and the policy runtime's braking layer both apply [`Brake`] and
//! [`Separation`].

mod brake;
mod ledger;

pub use brake::{Brake, ROUNDING, Separation};
pub use ledger::{Ledger, nearest_share};

/// Airframe radius of every drone (m): contacts, keep-outs and scene clearances.
pub const DRONE_RADIUS: f32 = 0.3;
