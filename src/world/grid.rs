//! The grid world (`crate::env`) behind [`World`]: MiniGrid's image (with the agent's record
//! of doors and unseen cells) as the observation, MiniGrid's seven discrete actions, and the
//! breadth-first instructor.

use super::{Episode, World, owned};
use crate::env::instructor::plan_within_limit;
use crate::env::{self, Action, FEATURE_NAMES, Layout, TaskSpec};
use crate::policy::{Observation, SkillAction};
use serde::{Deserialize, Serialize};

/// The grid world: open coloured doors in order (`OpenDoors`).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct Grid;

/// Where a grid episode starts: its whole layout (written as `layout` in demonstrations).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Start {
    pub layout: Layout,
}

impl Episode for env::Episode {
    type Action = Action;

    fn observation(&self) -> Observation {
        Observation::from_episode_full(self)
    }
    fn minimal_obs(&self) -> Vec<f32> {
        env::Episode::minimal_obs(self)
    }
    fn features(&self) -> Vec<f32> {
        env::Episode::features(self)
    }
    fn act(&mut self, action: &Action) -> f32 {
        self.step(*action).reward
    }
    fn executed(action: &Action) -> SkillAction {
        SkillAction::Discrete(*action as usize)
    }
    fn is_done(&self) -> bool {
        env::Episode::is_done(self)
    }
    fn is_success(&self) -> bool {
        env::Episode::is_success(self)
    }
    fn steps(&self) -> usize {
        env::Episode::steps(self)
    }
}

impl World for Grid {
    const DEMO_FORMAT: &'static str = "firl-demos";
    const RECORDER: &'static str = "instructor-bfs";

    type Task = TaskSpec;
    type Episode = env::Episode;
    type Start = Start;

    fn validate_task(task: &TaskSpec) -> Result<(), String> {
        task.validate()
    }

    fn generate(task: &TaskSpec, seed: u64) -> env::Episode {
        task.generate(seed)
    }
    fn start(episode: &env::Episode) -> Start {
        Start {
            layout: episode.layout(),
        }
    }
    fn demonstrate(episode: &env::Episode, _seed: u64) -> Option<Vec<Action>> {
        plan_within_limit(episode)
    }
    fn observation_names() -> Vec<String> {
        Vec::new()
    }
    fn feature_names() -> Vec<String> {
        owned(&FEATURE_NAMES)
    }
    fn action_names() -> Vec<String> {
        Action::ALL.iter().map(|a| a.name().to_string()).collect()
    }
    fn minimal_obs_names(task: &TaskSpec) -> Vec<String> {
        task.order()
            .iter()
            .map(|c| format!("door_open.{c}"))
            .collect()
    }
    fn grid_size(task: &TaskSpec) -> usize {
        task.size
    }
}
