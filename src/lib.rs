//! swarmpilot: a companion-computer daemon that flies drone swarms with a learned policy.
//!
//! This crate is the product binary and its libraries: the daemon ([`daemon`]: links,
//! vehicle state machines, the policy thread, the safety layer, visualisation), the policy
//! runtime ([`policy`]), the evaluation bench ([`eval`]) and the headless simulator runner
//! ([`sim`]); the command line ([`cmd`]) sits on top and no library imports it.
//! Observations are encoded, and the per-drone rules kept, by the `swarmpilot-sitl` crate.

pub mod cmd;
pub mod daemon;
pub mod eval;
pub mod outfile;
pub mod policy;
pub mod signing;
pub mod sim;
