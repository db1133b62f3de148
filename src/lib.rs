//! swarmpilot: a companion-computer daemon that flies drone swarms with a learned policy.
//!
//! This crate is the product binary and its libraries: the command line, the daemon
//! ([`daemon`]: links, vehicle state machines, the policy thread, the safety layer,
//! visualisation), the policy runtime ([`policy`]) and the headless simulator runner
//! ([`sim`]). Observations are encoded with the `swarmpilot-sitl` crate's task contract.

pub mod cli;
pub mod daemon;
pub mod eval;
pub mod policy;
pub mod policy_bench;
pub mod run_cmd;
pub mod scenes;
pub mod signing;
pub mod sim;
pub mod sitl_cmd;
