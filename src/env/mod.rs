//! The grid world (MiniGrid-exact), its door tasks, layouts, text rendering, a vectorised form
//! for training, and the instructor that plans optimal demonstrations.

pub mod dead_reckoning;
pub mod grid;
pub mod instructor;
pub mod layout;
pub mod memory;
pub mod render;
mod sight;
pub mod task;
pub mod vec_env;

pub use grid::{Action, Cell, Color, DoorState, OBS_LEN, OBS_MAX, World};
pub use layout::Layout;
pub use task::{Episode, FEATURE_NAMES, TaskKind, TaskSpec, Transition};
