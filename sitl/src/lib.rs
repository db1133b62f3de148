//! swarmpilot-sitl: the swarm simulator shared by training, the MAVLink SITL and evaluation.
//!
//! The crate owns everything that must be computed identically wherever a policy runs:
//!
//! - [`geometry`]: the arena, obstacles (vertical prisms), a parry3d BVH for general queries and
//!   an exact fast path for the horizontal range sensor and collisions;
//! - [`scene`]: seeded, feasibility-checked scene generation (forest, urban, cluttered) and the
//!   scene file format that the daemon also takes as its map;
//! - [`dynamics`]: a multirotor under its autopilot's velocity/position controller;
//! - [`task`]: the versioned task contract (observation tokens, action mapping, reward terms,
//!   episode metrics, observation history);
//! - [`rules`]: what each drone obeys and counts alike in simulation and flight (airframe,
//!   braking and separation rules, the per-drone episode ledger);
//! - [`env`] and [`vec_env`]: one swarm episode, and M of them stepped as a batch into flat
//!   buffers;
//! - [`baseline`]: a classical potential-field policy that reads the same observation;
//! - [`text_file`]: a person's text file read with a size bound.
//! - [`toml_line`]: where a field lies in TOML text, for errors that name its line.
//!
//! Frames: world NED with its origin on the ground at the arena's south-west corner
//! (x north, y east, z down, so altitude is `-z`).

pub mod autopilot;
pub mod baseline;
pub mod dynamics;
pub mod env;
pub mod geometry;
pub mod rng;
pub mod rules;
pub mod scene;
pub mod task;
pub mod text_file;
pub mod toml_line;
pub mod vec_env;

/// The vector type used throughout the simulator (glam's `Vec3`, as parry3d uses it).
pub use parry3d::math::Vec3;
