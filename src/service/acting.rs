//! Acting: a loaded controller with its pool decides for a batch of steps; a step's values
//! are decoded here once (with the episode's record when the server keeps one), and unary
//! Act's step (its `session_state` opened, the step decided, the record sealed again) runs
//! here behind the handler. ActStream's sessions are in [`super::act_stream`].

use super::demos::check_step_values;
use super::error::{ServiceError, ServiceResult, invalid};
use super::library::Library;
use super::names::check_optional_name;
use super::session::EpisodeRecord;
use super::session_keys::SessionKeys;
use crate::env::OBS_LEN;
use crate::env::memory::MemoryInputs;
use crate::learn::firl::{ControllerInput, FirlModel};
use crate::policy::{InputLayout, Observation, Skill, SkillAction};
use crate::records::ControllerRecord;
use std::future::Future;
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
fn image_only(values: &[f32]) -> bool {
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

/// A unary Act request as the domain reads it.
#[derive(Clone, Copy, Debug)]
pub struct ActStep<'a> {
    pub task: &'a str,
    /// 0: the episode's route, else the live version.
    pub controller_version: u32,
    pub episode_id: &'a str,
    /// The sealed record of the episode so far (empty: none).
    pub session_state: &'a [u8],
    pub grid_size: u32,
    pub executed_action: Option<u32>,
    pub observation: Option<StepValues<'a>>,
}

/// What a step decided, by which controller, and (unary Act) the episode's record sealed
/// for the next step (empty when the skills read no record).
pub struct Acted {
    pub live: Arc<LiveController>,
    pub decision: Decision,
    pub session_state: Vec<u8>,
}

impl Library {
    /// A batch of `n` observations (ActBatch, ActSkill): at least one, at most `max_batch`.
    pub fn check_batch(&self, n: usize) -> ServiceResult<()> {
        if n == 0 {
            return Err(invalid("observations: at least one is needed"));
        }
        if n > self.limits.max_batch {
            return Err(ServiceError::ResourceExhausted(format!(
                "observations: {n} exceed the batch limit of {}",
                self.limits.max_batch
            )));
        }
        Ok(())
    }

    /// Unary Act: opens the step's `session_state`, picks its controller, decodes the step
    /// once (continuing the episode's record), has `decide` decide it (the server's slots and
    /// threads; its errors are the caller's `E`), and seals the record again.
    pub async fn act<E, F, Fut>(
        &self,
        keys: &SessionKeys,
        step: ActStep<'_>,
        decide: F,
    ) -> Result<Acted, E>
    where
        E: From<ServiceError>,
        F: FnOnce(Arc<LiveController>, Vec<ActInput>) -> Fut,
        Fut: Future<Output = Result<Vec<Decision>, E>>,
    {
        let sealed = if step.session_state.is_empty() {
            None
        } else {
            Some(keys.open(step.task, step.session_state)?)
        };
        let live = self.act_controller(&step, sealed.as_ref().map(|(v, _)| *v))?;
        let mut record = act_record(&live, &step, sealed.map(|(_, record)| record))?;
        let continued = record.as_mut().map(|rec| (rec, step.executed_action));
        let input = live.input("observation", step.observation, continued)?;
        let decision = decide(live.clone(), vec![input]).await?.remove(0);
        let session_state = match record {
            Some(mut record) => {
                record.returned(&decision.action);
                keys.seal(step.task, live.record.version, &record)
            }
            None => Vec::new(),
        };
        Ok(Acted {
            live,
            decision,
            session_state,
        })
    }

    /// The controller a unary Act step uses: the version its `session_state` was sealed for
    /// (an episode keeps its version, as in ActStream), else the one asked for, else the
    /// episode's route or the live one.
    fn act_controller(
        &self,
        step: &ActStep,
        sealed_for: Option<u32>,
    ) -> ServiceResult<Arc<LiveController>> {
        check_optional_name("episode_id", step.episode_id)?;
        if let Some(version) = sealed_for {
            if step.controller_version != 0 && step.controller_version != version {
                return Err(invalid(format!(
                    "session_state: sealed for controller version {version}, but controller_version asks for {}; an episode keeps its version (send none to start a new one)",
                    step.controller_version
                )));
            }
            return self.live_controller(step.task, version);
        }
        if step.controller_version == 0 && !step.episode_id.is_empty() {
            return self.episode_controller(step.task, step.episode_id.as_bytes());
        }
        self.live_controller(step.task, step.controller_version)
    }
}

/// The record a unary Act step continues: none when the skills read none or the client sends
/// the record itself; else the one opened from `session_state`, or a new episode's.
fn act_record(
    live: &LiveController,
    step: &ActStep,
    sealed: Option<EpisodeRecord>,
) -> ServiceResult<Option<EpisodeRecord>> {
    if !live.reads_record() {
        if sealed.is_some() {
            return Err(invalid(
                "session_state: the task's skills read no door memory or unseen cells, so Act keeps no session state; send none",
            ));
        }
        return Ok(None);
    }
    match sealed {
        Some(record) => Ok(Some(record)),
        None if !step.observation.is_some_and(|o| image_only(o.observation)) => Ok(None),
        None => EpisodeRecord::start(step.grid_size).map(Some),
    }
}
