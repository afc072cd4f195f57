//! The buttons world (`crate::robot`) behind [`World`]: 34 floats observed, `[vx, vy, press]`
//! acted, and the pursuit instructor with its seeded noise.

use super::eval::VectorEpisode;
use super::{Episode, World, owned};
use crate::policy::{Observation, SkillAction};
use crate::robot::instructor::demonstrate;
use crate::robot::{self, ACTION_LEN, ACTION_NAMES, FEATURE_NAMES, OBS_LEN, OBS_NAMES, TaskSpec};
use serde::{Deserialize, Serialize};

/// The buttons world: press coloured buttons in order (`PressButtons`).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct Buttons;

/// Where a buttons episode starts: the arena as it is (written as `world` in demonstrations).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Start {
    pub world: robot::World,
}

impl Episode for robot::Episode {
    type Action = Vec<f32>;

    fn observation(&self) -> Observation {
        Observation::Vector(self.observe())
    }
    fn minimal_obs(&self) -> Vec<f32> {
        robot::Episode::minimal_obs(self)
    }
    fn features(&self) -> Vec<f32> {
        robot::Episode::features(self)
    }
    fn act(&mut self, action: &Vec<f32>) -> f32 {
        self.step(action).reward
    }
    /// What the arena executes: each component within the skills' box [−1, 1].
    fn executed(action: &Vec<f32>) -> SkillAction {
        SkillAction::Continuous(action.iter().map(|a| a.clamp(-1.0, 1.0)).collect())
    }
    fn is_done(&self) -> bool {
        robot::Episode::is_done(self)
    }
    fn is_success(&self) -> bool {
        robot::Episode::is_success(self)
    }
    fn steps(&self) -> usize {
        robot::Episode::steps(self)
    }
}

impl VectorEpisode for robot::Episode {
    const OBS_LEN: usize = OBS_LEN;
    const ACTION_LEN: usize = ACTION_LEN;
    fn observe_into(&self, row: &mut [f32]) {
        robot::Episode::observe_into(self, row)
    }
    fn step_values(&mut self, action: &[f32]) -> f32 {
        self.step(action).reward
    }
    fn wrong_end(&self) -> bool {
        self.wrong_press()
    }
}

impl World for Buttons {
    const DEMO_FORMAT: &'static str = "firl-robot-demos";
    const RECORDER: &'static str = "instructor-astar-pursuit";

    type Task = TaskSpec;
    type Episode = robot::Episode;
    type Start = Start;

    fn validate_task(task: &TaskSpec) -> Result<(), String> {
        task.validate()
    }

    fn generate(task: &TaskSpec, seed: u64) -> robot::Episode {
        task.generate(seed)
    }
    fn start(episode: &robot::Episode) -> Start {
        Start {
            world: episode.world.clone(),
        }
    }
    fn demonstrate(episode: &robot::Episode, seed: u64) -> Option<Vec<Vec<f32>>> {
        let (end, actions) = demonstrate(episode.clone(), seed);
        end.is_success()
            .then(|| actions.iter().map(|a| a.to_vec()).collect())
    }
    fn observation_names() -> Vec<String> {
        owned(&OBS_NAMES)
    }
    fn feature_names() -> Vec<String> {
        owned(&FEATURE_NAMES)
    }
    fn action_names() -> Vec<String> {
        owned(&ACTION_NAMES)
    }
    fn minimal_obs_names(task: &TaskSpec) -> Vec<String> {
        task.order()
            .iter()
            .map(|c| format!("pressed.{c}"))
            .collect()
    }
}
