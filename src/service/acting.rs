//! Acting: a loaded controller with its pool decides for a batch of steps; a step's values
//! are decoded here once (with the episode's record when the server keeps one), and unary
//! Act's step (its `session_state` opened, the step decided, the record sealed again) runs
//! here behind the handler. ActStream's sessions are in [`super::act_stream`].

use super::error::{ServiceResult, invalid};
use super::session::EpisodeRecord;
use super::values::check_step_values;
use crate::env::OBS_LEN;
use crate::env::memory::MemoryInputs;
use crate::learn::firl::{ControllerInput, FirlModel};
use crate::policy::{InputLayout, Observation, Skill, SkillAction};
use crate::records::ControllerRecord;
use std::sync::Arc;

/// A fitted controller ready to act, with its pool loaded.
pub struct LiveController {
    pub record: ControllerRecord,
    pub model: FirlModel,
    pub pool: Vec<Arc<Skill>>,
    /// What clients send for this pool.
    pub layout: InputLayout,
}

/// One action decision.
pub struct Decision {
    pub action: SkillAction,
    pub skill: usize,
    pub weights: Vec<f32>,
}

/// One step to act on: the observation (decoded by the controller's layout), the minimal
/// observation and the named features the controller may read.
pub struct ActInput {
    pub observation: Observation,
    pub minimal: Vec<f32>,
    pub features: Vec<f32>,
}

/// One step's values as a client sends them: the observation, the minimal observation and
/// the named features.
#[derive(Clone, Copy, Debug)]
pub struct StepValues<'a> {
    pub observation: &'a [f32],
    pub minimal: &'a [f32],
    pub features: &'a [f32],
}

/// Whether a client sent MiniGrid's image alone, leaving the agent's record to the server:
/// the one test of it.
pub(super) fn image_only(values: &[f32]) -> bool {
    values.len() == OBS_LEN
}

impl LiveController {
    /// Decodes a client's observation values by what this controller's skills read.
    pub fn decode(&self, field: &str, values: &[f32]) -> ServiceResult<Observation> {
        self.layout.decode(field, values).map_err(|e| {
            if self.reads_record() && image_only(values) {
                invalid(format!(
                    "{e} (or send just the image in an ActStream session, or in Act with session_state, and the server computes the rest)"
                ))
            } else {
                invalid(e)
            }
        })
    }

    /// Whether this controller's skills read the agent's record after the MiniGrid image
    /// (then sessions keep an [`EpisodeRecord`]).
    pub fn reads_record(&self) -> bool {
        matches!(self.layout, InputLayout::Grid(m) if !m.is_empty())
    }

    /// Decodes one step of an episode whose record the server keeps (so the layout is a
    /// grid's), once: every image is folded into `record`, and when only the 147 image values
    /// are sent, the observation gets the record's door memory and unseen-cell counts.
    fn decode_step(
        &self,
        field: &str,
        values: &[f32],
        record: &mut EpisodeRecord,
        executed: Option<u32>,
    ) -> ServiceResult<Observation> {
        if image_only(values) {
            let sent = InputLayout::Grid(MemoryInputs::None)
                .decode(field, values)
                .map_err(invalid)?;
            let image = sent
                .grid_image()
                .expect("a grid layout decodes a grid image");
            return record.step(field, executed, image);
        }
        // The client sent the record itself: it is used as sent, and a step the server cannot
        // reckon (other actions executed, unannounced) only marks the server's record lost.
        let observation = self.decode(field, values)?;
        let image = *observation
            .grid_image()
            .expect("a controller that reads a record decodes grid images");
        record.follow(field, executed, &image);
        Ok(observation)
    }

    /// One step to act on (`field` names it in errors); with the episode's `record` and the
    /// action executed since its last step, an image alone gets the record's door memory and
    /// unseen-cell counts.
    pub fn input(
        &self,
        field: &str,
        values: Option<StepValues>,
        record: Option<(&mut EpisodeRecord, Option<u32>)>,
    ) -> ServiceResult<ActInput> {
        let StepValues {
            observation,
            minimal,
            features,
        } = values.ok_or_else(|| invalid(format!("{field}: required")))?;
        let values_field = format!("{field}.observation");
        let observation = match record {
            Some((record, executed)) => {
                self.decode_step(&values_field, observation, record, executed)
            }
            None => self.decode(&values_field, observation),
        }?;
        check_step_values(&format!("{field}.minimal"), minimal)?;
        check_step_values(&format!("{field}.features"), features)?;
        Ok(ActInput {
            observation,
            minimal: minimal.to_vec(),
            features: features.to_vec(),
        })
    }

    /// Decides for a batch of steps: the controller weighs the skills on what it reads, and
    /// each chosen skill acts, once per batch, on the observations it was chosen for.
    pub fn decide(&self, inputs: &[ActInput]) -> ServiceResult<Vec<Decision>> {
        let n = inputs.len();
        let mut rows = Vec::with_capacity(n * self.model.input.len());
        for step in inputs {
            let before = rows.len();
            match &self.model.input {
                ControllerInput::Minimal { len } if step.minimal.len() != *len => {
                    return Err(invalid(format!(
                        "observation.minimal: {} values, the controller reads {len}",
                        step.minimal.len()
                    )));
                }
                ControllerInput::Features { indices, .. }
                    if indices.iter().any(|&i| i >= step.features.len()) =>
                {
                    return Err(invalid(format!(
                        "observation.features: {} values, the controller reads named features {:?}",
                        step.features.len(),
                        self.record.selected_features
                    )));
                }
                _ => {}
            }
            self.model
                .input
                .row(&step.observation, &step.minimal, &step.features, &mut rows);
            if rows.len() - before != self.model.input.len() {
                return Err(invalid(format!(
                    "observation.observation: the controller reads the full observation of {} values",
                    self.model.input.len()
                )));
            }
        }
        let w = self.model.weights(&rows, n);
        let k = self.pool.len();
        let choice: Vec<usize> = (0..n)
            .map(|b| crate::policy::argmax(&w[b * k..(b + 1) * k]))
            .collect();
        let mut actions: Vec<Option<SkillAction>> = vec![None; n];
        for (s, skill) in self.pool.iter().enumerate() {
            let members: Vec<usize> = (0..n).filter(|&b| choice[b] == s).collect();
            if members.is_empty() {
                continue;
            }
            let batch: Vec<&Observation> =
                members.iter().map(|&b| &inputs[b].observation).collect();
            for (&b, a) in members.iter().zip(skill.act(&batch)) {
                actions[b] = Some(a);
            }
        }
        Ok(actions
            .into_iter()
            .enumerate()
            .map(|(b, action)| Decision {
                action: action.expect("every step has a chosen skill"),
                skill: choice[b],
                weights: w[b * k..(b + 1) * k].to_vec(),
            })
            .collect())
    }
}

/// A task's versions as acting sees them.
pub struct TaskRouting {
    pub live: std::sync::Arc<LiveController>,
    /// The candidate, with the mode it is rolled out in and the canary share.
    pub candidate: Option<(
        std::sync::Arc<LiveController>,
        crate::records::rollout::RolloutMode,
        f64,
    )>,
}
