//! swarmpilot: a companion-computer daemon that flies drone swarms with a learned policy.
//!
//! This crate is the product binary and its libraries. Today it holds the command line and
//! the headless simulator runner ([`sim`]); the MAVLink link layer, the policy runtime and the
//! safety layer build on the `swarmpilot-sitl` crate's task contract as they land.

pub mod cli;
pub mod eval;
pub mod policy;
pub mod policy_bench;
pub mod scenes;
pub mod sim;
pub mod sitl_cmd;
