//! The "buttons" world: a second built-in world that looks like a robot task. A disc-shaped
//! agent moves with continuous velocity commands in a walled planar arena and presses
//! coloured buttons in a given order; the sub-skills ("reach and press the red button") are
//! trained with Gaussian-policy PPO (`learn::ppo::gaussian`), and a scripted instructor records
//! demonstrations for FIRL.
//!
//! # The arena
//! A 2 m × 2 m floor with walls on its border, 0–2 interior wall boxes (0.3–0.6 m long, 5 cm
//! thick, horizontal or vertical), the agent (a disc of radius 6 cm) and buttons (solid discs
//! of radius 8 cm) of the grid world's six colours, at most one per colour. Layouts are drawn
//! from a seed (ChaCha8) with every two obstacles, and every obstacle and the border, at least
//! `task::CLEARANCE` apart, so every button is reachable. Collisions (walls and buttons are
//! both solid; the agent slides along them) are parry2d shape casts (`world::World::move_agent`).
//!
//! # Observation (`OBS_LEN` = 34 floats, names in [`OBS_NAMES`])
//! | index | value |
//! |---|---|
//! | 0, 1 | agent x, y: metres / 1 m − 1, in [−1, 1] |
//! | 2 + 4c … 5 + 4c | for colour c in `Color::ALL` order (red, green, blue, purple, yellow, grey): present flag, dx, dy (button centre − agent centre, metres / 1 m), pressed flag; all 0 when absent |
//! | 26 … 33 | range sensors: free distance from the agent's rim to the nearest wall along 8 rays (east, then counterclockwise every 45°), / 0.5 m, capped at 1 (buttons are not seen) |
//!
//! # Action (`ACTION_LEN` = 3 floats)
//! `[vx, vy, press]`: a velocity command (each component clamped to [−1, 1], the vector
//! shortened to length ≤ 1, times 0.6 m/s for a 0.1 s step, then collision-resolved) and a
//! press: `press > 0` presses the button whose rim is within 5 cm of the agent's rim (the
//! nearest; the layout gaps allow at most one). The press acts before the motion, at the
//! position the agent observed.
//!
//! # Rewards and termination (`task::Episode::step`)
//! Pressing the next button in order pays +1 (every stage, like the grid world's doors; FIRL's
//! reward-augmented loss weighs the demo steps of each stage), and pressing the last one ends
//! the episode as a success. Pressing an already pressed button does nothing. Pressing any
//! other (unpressed) button pays −1 and ends the episode as a failure. `PressButtons` with N
//! stages stops after `50·(N+1)` steps (200 for 3), `PressOne` after 100. Shaping used only in
//! training (progress along the grid route to the next button, a charge for idling in reach or
//! pressing out of reach, speed) lives in [`vec_env`].
//!
//! # For FIRL
//! The minimal observation `s^m` is the pressed flags of the task's buttons in task order
//! (`Episode::minimal_obs`); the named features are [`FEATURE_NAMES`].

pub mod instructor;
pub mod task;
pub mod world;

pub use task::{Episode, TaskKind, TaskSpec, Transition};
pub use world::World;

/// Length of an observation.
pub const OBS_LEN: usize = 34;
/// Length of an action.
pub const ACTION_LEN: usize = 3;

/// Names of the observation's values, in order (see the module doc).
pub const OBS_NAMES: [&str; OBS_LEN] = [
    "agent_x",
    "agent_y",
    "red.present",
    "red.dx",
    "red.dy",
    "red.pressed",
    "green.present",
    "green.dx",
    "green.dy",
    "green.pressed",
    "blue.present",
    "blue.dx",
    "blue.dy",
    "blue.pressed",
    "purple.present",
    "purple.dx",
    "purple.dy",
    "purple.pressed",
    "yellow.present",
    "yellow.dx",
    "yellow.dy",
    "yellow.pressed",
    "grey.present",
    "grey.dx",
    "grey.dy",
    "grey.pressed",
    "range.e",
    "range.ne",
    "range.n",
    "range.nw",
    "range.w",
    "range.sw",
    "range.s",
    "range.se",
];

pub const ACTION_NAMES: [&str; ACTION_LEN] = ["vx", "vy", "press"];

/// Names of the environment-state features, in the order of [`Episode::features`].
pub const FEATURE_NAMES: [&str; 9] = [
    "pressed.red",
    "pressed.green",
    "pressed.blue",
    "pressed.purple",
    "pressed.yellow",
    "pressed.grey",
    "agent_x",
    "agent_y",
    "step_fraction",
];

#[cfg(test)]
mod tests {
    use super::*;
    use crate::env::Color;

    #[test]
    fn names_follow_the_colour_order() {
        for (c, color) in Color::ALL.into_iter().enumerate() {
            assert_eq!(OBS_NAMES[2 + 4 * c], format!("{color}.present"));
            assert_eq!(OBS_NAMES[5 + 4 * c], format!("{color}.pressed"));
            assert_eq!(FEATURE_NAMES[c], format!("pressed.{color}"));
        }
        assert_eq!(2 + 4 * Color::ALL.len() + world::RANGE_RAYS, OBS_LEN);
    }
}
