//! The valves world (`crate::valves`) behind [`World`]: 14 floats observed, `[vx, vy, twist]`
//! acted, and the bang-bang instructor.

use super::eval::VectorEpisode;
use super::{Episode, World, owned};
use crate::env::Color;
use crate::policy::{Observation, SkillAction};
use crate::valves::{
    self, ACTION_HIGH, ACTION_LEN, ACTION_LOW, ACTION_NAMES, OBS_LEN, OBS_NAMES, Outcome, TaskSpec,
    VALVES,
};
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
        SkillAction::Continuous(
            action
                .iter()
                .zip(ACTION_LOW.iter().zip(&ACTION_HIGH))
                .map(|(&x, (&l, &h))| if x.is_nan() { 0.0 } else { x.clamp(l, h) })
                .collect(),
        )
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
    fn is_done(&self) -> bool {
        valves::Episode::is_done(self)
    }
    fn is_success(&self) -> bool {
        valves::Episode::is_success(self)
    }
    fn wrong_end(&self) -> bool {
        self.outcome() == Outcome::WrongValve
    }
    fn steps(&self) -> usize {
        valves::Episode::steps(self)
    }
}

impl World for Valves {
    const NAME: &'static str = "valves";
    const DEMO_FORMAT: &'static str = "firl-valves-demos";
    const RECORDER: &'static str = "instructor-bang-bang";

    type Task = TaskSpec;
    type Episode = valves::Episode;
    type Start = Start;

    /// Every valve is always in the square (the ones not in `order` are the distractors), so
    /// `distractors` must be 0.
    fn ordered_task(order: Vec<Color>, distractors: usize) -> Result<TaskSpec, String> {
        if distractors != 0 {
            return Err(format!(
                "distractors: the valves world always has all {} valves (got {distractors})",
                VALVES.len()
            ));
        }
        if order.is_empty() {
            return Err("order: name at least one valve".into());
        }
        for (k, c) in order.iter().enumerate() {
            if !VALVES.contains(c) {
                return Err(format!("order: the valves world has no {c} valve"));
            }
            if order[..k].contains(c) {
                return Err(format!("order: {c} appears twice"));
            }
        }
        Ok(TaskSpec::turn_valves(order))
    }
    fn order(task: &TaskSpec) -> Vec<Color> {
        task.order.clone()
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
