//! The MAVLink SITL: every simulated drone is a PX4-like or ArduPilot-like autopilot.
//!
//! - [`flavour`]: mode encodings and what each mode does;
//! - [`drone`]: one autopilot (commands, modes, arming, offboard/guided rules, failsafes,
//!   telemetry) around a [`crate::dynamics::Vehicle`];
//! - [`params`]: the parameter protocol for the parameters we honour;
//! - [`protocol`]: the message ids and type masks the daemon shares;
//! - [`wire`]: framing, with every kind of bad input counted, and signing;
//! - [`server`]: the real-time loop with one MAVLink endpoint per drone and the tlog;
//! - [`geo`]: WGS84 conversions.

pub mod drone;
pub mod flavour;
pub mod geo;
pub mod params;
pub mod protocol;
pub mod server;
pub mod wire;

pub use drone::{AutopilotConfig, Collider, Drone, FailsafeAction};
pub use flavour::{Behaviour, Flavour};
pub use server::{Endpoint, Sitl, SitlConfig, SitlError, SitlHandle, TruthSample};
