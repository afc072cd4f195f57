//! One interface over the built-in worlds: the grid world (`crate::env`, MiniGrid-exact doors),
//! the buttons world (`crate::robot`, a disc pressing buttons with continuous velocity) and the
//! valves world (`crate::valves`, a point turning valves). Each world keeps its own mechanics
//! in its module; what every world does the same way (demonstrations and their file, the
//! instructor's recordings, greedy evaluation, FIRL's play) is written once over [`World`].
//!
//! A task of every world is an ordered list of coloured stages (doors, buttons, valves): the
//! minimal observation `s^m` is the stage flags in task order, so a controller fitted on one
//! world's demonstration reads the same kind of input as any other's.

pub mod buttons;
pub mod eval;
pub mod grid;
pub mod valves;

pub use buttons::Buttons;
pub use eval::{GreedyEval, evaluate_vector};
pub use grid::Grid;
pub use valves::Valves;

use crate::policy::{Observation, SkillAction};
use serde::Serialize;
use serde::de::DeserializeOwned;
use std::fmt::{Debug, Display};

/// One episode of a world, stepped by an agent.
pub trait Episode: Clone {
    /// What the agent sends each step.
    type Action: Clone;

    /// The full observation before acting (what a skill reads).
    fn observation(&self) -> Observation;
    /// `s^m`: the task's stage flags in task order.
    fn minimal_obs(&self) -> Vec<f32>;
    /// The named environment-state features (`World::feature_names`).
    fn features(&self) -> Vec<f32>;
    /// One step; returns the reward.
    fn act(&mut self, action: &Self::Action) -> f32;
    /// The action as the world executed it (what a demonstration records).
    fn executed(action: &Self::Action) -> SkillAction;
    fn is_done(&self) -> bool;
    fn is_success(&self) -> bool;
    fn steps(&self) -> usize;
}

/// A world: its tasks, episodes, instructor and the names of what it shows an agent.
pub trait World: 'static {
    /// `format` of its demonstrations file (`crate::demo::DemoFile`).
    const DEMO_FORMAT: &'static str;
    /// Who records its demonstrations.
    const RECORDER: &'static str;

    type Task: Clone + Debug + PartialEq + Display + Serialize + DeserializeOwned;
    type Episode: Episode;
    /// What replays an episode exactly (stored with each demonstration).
    type Start: Clone + Debug + PartialEq + Serialize + DeserializeOwned;

    /// Whether `task` is one this world can generate (a task read from a file is checked
    /// before anything plays it).
    fn validate_task(task: &Self::Task) -> Result<(), String>;
    /// Episode `seed` of `task`.
    fn generate(task: &Self::Task, seed: u64) -> Self::Episode;
    /// The state an episode starts from.
    fn start(episode: &Self::Episode) -> Self::Start;
    /// The instructor's actions from `episode`'s state (`seed` draws its noise, where it has
    /// any), or `None` where it does not solve it.
    fn demonstrate(
        episode: &Self::Episode,
        seed: u64,
    ) -> Option<Vec<<Self::Episode as Episode>::Action>>;

    /// Names of the observation's values, where it is a flat vector (empty for the grid
    /// world, whose observation is MiniGrid's image).
    fn observation_names() -> Vec<String>;
    fn feature_names() -> Vec<String>;
    fn action_names() -> Vec<String>;
    /// Names of `s^m`'s entries for `task`.
    fn minimal_obs_names(task: &Self::Task) -> Vec<String>;
    /// The grid side a server needs to read the agent's record in this task's observations
    /// (0: the world has no grid).
    fn grid_size(_task: &Self::Task) -> usize {
        0
    }
}

/// Names as owned strings.
pub(crate) fn owned(names: &[&str]) -> Vec<String> {
    names.iter().map(|s| s.to_string()).collect()
}
