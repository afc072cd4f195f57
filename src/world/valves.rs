//! The valves world (`crate::valves`) behind [`World`]: 14 floats observed, `[vx, vy, twist]`
//! acted, and the bang-bang instructor.

use super::eval::VectorEpisode;
use super::{Episode, World, owned};
use crate::policy::{Observation, SkillAction};
use crate::valves::{self, ACTION_LEN, ACTION_NAMES, OBS_LEN, OBS_NAMES, Outcome, TaskSpec};
use serde::{Deserialize, Serialize};

/// The valves world: turn coloured valves in order (`TurnValves`).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct Valves;

/// Where a valves episode starts: its layout (written as `layout` in demonstrations).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Start {
    pub layout: valves::Layout,
}

impl Episode for valves::Episode {
    type Action = Vec<f32>;

    fn observation(&self) -> Observation {
        Observation::Vector(self.observe())
    }
    fn minimal_obs(&self) -> Vec<f32> {
        valves::Episode::minimal_obs(self)
    }
    /// The valves world names no features.
    fn features(&self) -> Vec<f32> {
        Vec::new()
    }
    fn act(&mut self, action: &Vec<f32>) -> f32 {
        self.step(action)
    }
    /// The action within the box, NaN as 0, as `valves::Episode::step` executes it.
    fn executed(action: &Vec<f32>) -> SkillAction {
        SkillAction::Continuous(valves::world::clip_action(action))
    }
    fn is_done(&self) -> bool {
        valves::Episode::is_done(self)
    }
    fn is_success(&self) -> bool {
        valves::Episode::is_success(self)
    }
    fn steps(&self) -> usize {
        valves::Episode::steps(self)
    }
}

impl VectorEpisode for valves::Episode {
    const OBS_LEN: usize = OBS_LEN;
    const ACTION_LEN: usize = ACTION_LEN;
    fn observe_into(&self, row: &mut [f32]) {
        valves::Episode::observe_into(self, row)
    }
    fn step_values(&mut self, action: &[f32]) -> f32 {
        self.step(action)
    }
    fn wrong_end(&self) -> bool {
        self.outcome() == Outcome::WrongValve
    }
}

impl World for Valves {
    const DEMO_FORMAT: &'static str = "firl-valves-demos";
    const RECORDER: &'static str = "instructor-bang-bang";

    type Task = TaskSpec;
    type Episode = valves::Episode;
    type Start = Start;

    fn validate_task(task: &TaskSpec) -> Result<(), String> {
        task.validate()
    }

    fn generate(task: &TaskSpec, seed: u64) -> valves::Episode {
        task.generate(seed)
    }
    fn start(episode: &valves::Episode) -> Start {
        Start {
            layout: episode.layout.clone(),
        }
    }
    fn demonstrate(episode: &valves::Episode, _seed: u64) -> Option<Vec<Vec<f32>>> {
        let (end, actions) = valves::instructor::demonstrate(episode.clone());
        end.is_success()
            .then(|| actions.iter().map(|a| a.to_vec()).collect())
    }
    fn observation_names() -> Vec<String> {
        owned(&OBS_NAMES)
    }
    fn feature_names() -> Vec<String> {
        Vec::new()
    }
    fn action_names() -> Vec<String> {
        owned(&ACTION_NAMES)
    }
    fn minimal_obs_names(task: &TaskSpec) -> Vec<String> {
        task.order.iter().map(|c| format!("turned.{c}")).collect()
    }
}
