//! Demonstrations: steps checked against the task's pool at upload, stored inline or as a
//! blob.

use super::error::{ServiceResult, invalid, not_found, shown};
use super::library::Library;
use super::tasks::PoolSpec;
use super::values::{MAX_STEP_VALUES, check_step_values};
use crate::demo::DemoStep;
use crate::env::OBS_LEN;
use crate::env::memory::MemoryInputs;
use crate::learn::firl::InputChoice;
use crate::policy::{InputLayout, MAX_ABS_REWARD, SkillAction, within};
use crate::records::*;

/// A header's feature names: at most one per feature value a step may send, each 1 to
/// [`MAX_NAME_LEN`](super::names::MAX_NAME_LEN) bytes without control characters.
fn check_feature_names(names: &[String]) -> ServiceResult<()> {
    if names.len() > MAX_STEP_VALUES {
        return Err(invalid(format!(
            "header.feature_names: {} names; at most {MAX_STEP_VALUES}",
            names.len()
        )));
    }
    let bad = |n: &String| {
        n.is_empty() || n.len() > super::names::MAX_NAME_LEN || n.chars().any(char::is_control)
    };
    match names.iter().position(bad) {
        Some(i) => Err(invalid(format!(
            "header.feature_names[{i}]: {} must be 1-{} bytes without control characters",
            super::error::shown(&names[i]),
            super::names::MAX_NAME_LEN
        ))),
        None => Ok(()),
    }
}

/// One demonstration step as a client sends it, before it is checked against the task's pool.
#[derive(Clone, Debug, PartialEq)]
pub struct RawStep {
    pub observation: Vec<f32>,
    pub minimal: Vec<f32>,
    pub features: Vec<f32>,
    pub action: u32,
    pub continuous_action: Vec<f32>,
    pub reward: f32,
}

impl From<&DemoStep> for RawStep {
    fn from(s: &DemoStep) -> RawStep {
        let (action, continuous_action) = s.action.clone().into_wire();
        RawStep {
            observation: s.observation.to_values(),
            minimal: s.minimal_obs.clone(),
            features: s.features.clone(),
            action,
            continuous_action,
            reward: s.reward,
        }
    }
}

impl PoolSpec {
    /// Decodes and checks one demonstration step (`field` names it in errors).
    pub fn demo_step(&self, field: &str, s: RawStep) -> ServiceResult<DemoStep> {
        // A grid image alone is completed after all steps are decoded (`complete_demo`).
        let layout = match self.layout {
            InputLayout::Grid(_) if s.observation.len() == OBS_LEN => {
                InputLayout::Grid(MemoryInputs::None)
            }
            layout => layout,
        };
        let observation = layout
            .decode(&format!("{field}.observation"), &s.observation)
            .map_err(invalid)?;
        check_step_values(&format!("{field}.minimal"), &s.minimal)?;
        check_step_values(&format!("{field}.features"), &s.features)?;
        if !within(s.reward, MAX_ABS_REWARD) {
            return Err(invalid(format!(
                "{field}.reward: {} is not finite or beyond ±{MAX_ABS_REWARD:e}",
                s.reward
            )));
        }
        let action = if s.continuous_action.is_empty() {
            SkillAction::Discrete(s.action as usize)
        } else if s.action != 0 {
            return Err(invalid(format!(
                "{field}.action: {} sent beside continuous_action; send one of them",
                s.action
            )));
        } else {
            SkillAction::Continuous(s.continuous_action)
        };
        self.action.check(field, &action).map_err(invalid)?;
        Ok(DemoStep {
            observation,
            minimal_obs: s.minimal,
            features: s.features,
            action,
            reward: s.reward,
        })
    }
}

fn reads_features(task: &TaskRecord) -> bool {
    matches!(
        task.input,
        InputChoice::Named { .. } | InputChoice::Automatic { .. }
    )
}

impl Library {
    /// Stores a demonstration after checking every step against the task's pool: the
    /// observation against what its skills read, the action against how they act. Grid steps
    /// that send only the image get the door memory and unseen-cell counts computed in a
    /// grid of side `grid_size` (0: 9; `session::complete_demo`).
    pub async fn add_demo(
        &self,
        task: &str,
        description: String,
        feature_names: Vec<String>,
        grid_size: u32,
        steps: Vec<RawStep>,
    ) -> ServiceResult<DemoRecord> {
        self.insert_demo(task, description, feature_names, grid_size, steps, false)
            .await
    }

    /// Stores the steps an ActStream session kept from a person's takeover to the episode's
    /// successful end as a correction demonstration, checked like any upload.
    pub async fn add_correction(
        &self,
        task: &str,
        description: String,
        steps: Vec<RawStep>,
    ) -> ServiceResult<DemoRecord> {
        self.insert_demo(task, description, Vec::new(), 0, steps, true)
            .await
    }

    async fn insert_demo(
        &self,
        task: &str,
        description: String,
        feature_names: Vec<String>,
        grid_size: u32,
        steps: Vec<RawStep>,
        correction: bool,
    ) -> ServiceResult<DemoRecord> {
        let t = self.task(task)?;
        super::text::check_description("header.description", &description)?;
        check_feature_names(&feature_names)?;
        if steps.is_empty() {
            return Err(invalid("steps: a demonstration needs at least one step"));
        }
        self.limits.check_demo_steps(steps.len())?;
        let pool = self.check_pool(&t.pool)?;
        let mut steps: Vec<DemoStep> = steps
            .into_iter()
            .enumerate()
            .map(|(i, s)| pool.demo_step(&format!("steps[{i}]"), s))
            .collect::<ServiceResult<_>>()?;
        if matches!(pool.layout, InputLayout::Grid(_)) {
            super::session::complete_demo(&mut steps, grid_size)?;
        }
        self.check_controller_inputs(&t, &feature_names, &steps)?;
        if feature_names.is_empty() && !reads_features(&t) {
            // Unnamed features the controller does not read could never be read by anything:
            // they are not stored (named ones are kept, for tasks that read them later).
            for s in &mut steps {
                s.features.clear();
            }
        }
        let id = self.store.next_demo_id(task)?;
        let total_reward = steps.iter().map(|s| s.reward).sum();
        let steps_count = steps.len() as u32;
        let (inline, blob) = self.store.place_demo_steps(steps)?;
        let record = DemoRecord {
            task: task.into(),
            id,
            description,
            feature_names,
            total_reward,
            steps_count,
            steps: inline,
            steps_blob: blob,
            created_ms: now_ms(),
            correction,
        };
        self.store.put_demo(&record)?;
        self.store.durable().await?;
        Ok(record)
    }

    /// Checks what the task's controller reads, so a stored demonstration can never make
    /// a later fit fail: every step sends as many minimal values as the others and as the
    /// task's stored demonstrations (at least one when the controller reads `s^m`), and as
    /// many features as the header names (the grid's named features when the controller reads
    /// features).
    fn check_controller_inputs(
        &self,
        task: &TaskRecord,
        feature_names: &[String],
        steps: &[DemoStep],
    ) -> ServiceResult<()> {
        let minimal = steps[0].minimal_obs.len();
        if let Some(i) = steps.iter().position(|s| s.minimal_obs.len() != minimal) {
            return Err(invalid(format!(
                "steps[{i}].minimal: {} values, but steps[0] has {minimal}; every step sends the same minimal observation",
                steps[i].minimal_obs.len()
            )));
        }
        if matches!(task.input, InputChoice::Minimal) {
            if minimal == 0 {
                return Err(invalid(
                    "steps[0].minimal: empty; the task's controller reads the minimal observation s^m, so send it with every step",
                ));
            }
            // The first alone: every stored one was checked against it when it came.
            if let Some(stored) = self.store.first_demo(&task.name)?.as_ref() {
                let have = self
                    .demo_steps(stored)?
                    .first()
                    .map_or(minimal, |s| s.minimal_obs.len());
                if have != minimal {
                    return Err(invalid(format!(
                        "steps[0].minimal: {minimal} values, but the task's stored demonstrations send {have}"
                    )));
                }
            }
        }
        let reads_features = reads_features(task);
        let expected = if reads_features {
            crate::env::FEATURE_NAMES.len()
        } else if !feature_names.is_empty() {
            feature_names.len()
        } else {
            steps[0].features.len()
        };
        if reads_features
            && !feature_names.is_empty()
            && feature_names
                .iter()
                .map(String::as_str)
                .ne(crate::env::FEATURE_NAMES)
        {
            return Err(invalid(format!(
                "header.feature_names: {}; the task's controller reads the named features {:?}, in that order",
                shown(feature_names),
                crate::env::FEATURE_NAMES
            )));
        }
        if let Some(i) = steps.iter().position(|s| s.features.len() != expected) {
            return Err(invalid(format!(
                "steps[{i}].features: {} values, expected {expected} ({})",
                steps[i].features.len(),
                if reads_features {
                    "the named features the task's controller reads"
                } else if !feature_names.is_empty() {
                    "one per header.feature_names"
                } else {
                    "as many as steps[0]"
                }
            )));
        }
        Ok(())
    }

    pub fn demos(&self, task: &str) -> ServiceResult<Vec<DemoRecord>> {
        self.task(task)?;
        Ok(self.store.demos(task)?)
    }

    /// The demonstrations a fit of `task` uses: corrections only when it learns from them.
    pub fn fit_demos(&self, task: &TaskRecord) -> ServiceResult<Vec<DemoRecord>> {
        Ok(self
            .demos(&task.name)?
            .into_iter()
            .filter(|d| task.learn_from_corrections || !d.correction)
            .collect())
    }

    /// Why `task` has nothing to fit on, or `None` when it has.
    pub fn nothing_to_fit(&self, task: &TaskRecord) -> ServiceResult<Option<String>> {
        let all = self.demos(&task.name)?;
        if all
            .iter()
            .any(|d| task.learn_from_corrections || !d.correction)
        {
            return Ok(None);
        }
        // Every stored demonstration is a correction here.
        let corrections = all.len();
        Ok(Some(if corrections == 0 {
            format!(
                "task {} has no demonstrations; upload one first",
                shown(&task.name)
            )
        } else {
            format!(
                "task {} has only correction demonstrations ({corrections}), which fits use when the task's learn_from_corrections is on; upload a demonstration or turn it on",
                shown(&task.name)
            )
        }))
    }

    pub fn demo_steps(&self, d: &DemoRecord) -> ServiceResult<Vec<DemoStep>> {
        Ok(self.store.demo_steps(d)?)
    }

    pub async fn delete_demo(&self, task: &str, id: u64) -> ServiceResult<()> {
        self.task(task)?;
        if !self.store.remove_demo(task, id)? {
            return Err(not_found(format!(
                "id: task {} has no demonstration {id}",
                shown(task)
            )));
        }
        self.store.durable().await?;
        Ok(())
    }
}
