//! The world's geometry: arena bounds, obstacles, broad phase, range sensing.
//!
//! Obstacles are vertical prisms standing on the ground (cylinders and yawed boxes). For them the
//! horizontal range sensor and sphere collisions have exact closed forms, which
//! [`World`] evaluates through a uniform grid on the hot path; the same obstacles also live in a
//! parry3d BVH that answers general 3-D queries (any ray, clearance, sphere intersection) and
//! is the reference the fast path is tested against.

mod arena;
mod grid;
mod obstacle;
mod sensor;
mod world;

pub use arena::{Arena, MAX_CEILING, MAX_SIDE};
pub use grid::{Grid, MAX_GRID_ENTRIES};
pub use obstacle::{Obstacle, Proximity};
pub use sensor::{DEFAULT_BAND, RangeSensor};
pub use world::World;
