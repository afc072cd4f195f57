//! v1 demonstrations and their steps (inline in the record, or a blob of the same JSON).

use super::V;
use crate::demo::DemoStep;
use crate::env::OBS_LEN;
use crate::env::memory::{MEMORY_LEN, UNSEEN_LEN};
use crate::policy::{Observation, SkillAction};
use crate::records as domain;
use serde::{Deserialize, Serialize};

/// `demos` tree: one demonstration of a task.
#[derive(Clone, Debug, Serialize, Deserialize)]
pub struct Demo {
    pub v: u32,
    pub task: String,
    pub id: u64,
    pub description: String,
    pub feature_names: Vec<String>,
    pub total_reward: f32,
    pub steps_count: u32,
    /// Inline when small, else `None` and `steps_blob` names the blob holding them.
    pub steps: Option<Vec<Step>>,
    pub steps_blob: Option<String>,
    pub created_ms: u64,
    /// Added after v1 shipped: written only for correction demonstrations.
    #[serde(default, skip_serializing_if = "std::ops::Not::not")]
    pub correction: bool,
}

/// One step. A grid step holds `obs` (the 147-value image) with the agent's record when it
/// was tracked (`door_memory`, then `unseen_cells`); a float step holds `values`. A discrete
/// action is `action`; a continuous one is `continuous_action` (with `action` 0).
#[derive(Clone, Debug, Serialize, Deserialize)]
pub struct Step {
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub obs: Vec<u8>,
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub values: Vec<f32>,
    pub minimal_obs: Vec<f32>,
    pub features: Vec<f32>,
    #[serde(default)]
    pub action: u32,
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub continuous_action: Vec<f32>,
    pub reward: f32,
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub door_memory: Vec<i32>,
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub unseen_cells: Vec<i32>,
}

fn optional_array<const N: usize>(field: &str, values: &[i32]) -> Result<Option<[i32; N]>, String> {
    if values.is_empty() {
        return Ok(None);
    }
    values
        .try_into()
        .map(Some)
        .map_err(|_| format!("{field}: {} values, expected {N} or none", values.len()))
}

impl TryFrom<Step> for DemoStep {
    type Error = String;

    fn try_from(s: Step) -> Result<DemoStep, String> {
        let Step {
            obs,
            values,
            minimal_obs,
            features,
            action,
            continuous_action,
            reward,
            door_memory,
            unseen_cells,
        } = s;
        let observation = match (obs.is_empty(), values.is_empty()) {
            (false, true) => Observation::Grid {
                image: obs.as_slice().try_into().map_err(|_| {
                    format!("obs: {} values, a MiniGrid image has {OBS_LEN}", obs.len())
                })?,
                door_memory: optional_array::<MEMORY_LEN>("door_memory", &door_memory)?,
                unseen_cells: optional_array::<UNSEEN_LEN>("unseen_cells", &unseen_cells)?,
            },
            (true, false) if door_memory.is_empty() && unseen_cells.is_empty() => {
                Observation::Vector(values)
            }
            _ => return Err("a step holds either obs (with its memory) or values".into()),
        };
        let action = if continuous_action.is_empty() {
            SkillAction::Discrete(action as usize)
        } else {
            SkillAction::Continuous(continuous_action)
        };
        Ok(DemoStep {
            observation,
            minimal_obs,
            features,
            action,
            reward,
        })
    }
}

impl From<&DemoStep> for Step {
    fn from(s: &DemoStep) -> Step {
        let DemoStep {
            observation,
            minimal_obs,
            features,
            action,
            reward,
        } = s;
        let (obs, values, door_memory, unseen_cells) = match observation {
            Observation::Grid {
                image,
                door_memory,
                unseen_cells,
            } => (
                image.to_vec(),
                Vec::new(),
                door_memory.map_or(Vec::new(), |m| m.to_vec()),
                unseen_cells.map_or(Vec::new(), |m| m.to_vec()),
            ),
            Observation::Vector(v) => (Vec::new(), v.clone(), Vec::new(), Vec::new()),
        };
        let (action, continuous_action) = match action {
            SkillAction::Discrete(a) => (*a as u32, Vec::new()),
            SkillAction::Continuous(a) => (0, a.clone()),
        };
        Step {
            obs,
            values,
            minimal_obs: minimal_obs.clone(),
            features: features.clone(),
            action,
            continuous_action,
            reward: *reward,
            door_memory,
            unseen_cells,
        }
    }
}

/// Steps read back, the first bad one named by its index.
pub(in crate::store) fn steps_from_stored(steps: Vec<Step>) -> Result<Vec<DemoStep>, String> {
    steps
        .into_iter()
        .enumerate()
        .map(|(i, s)| DemoStep::try_from(s).map_err(|e| format!("steps[{i}].{e}")))
        .collect()
}

impl TryFrom<Demo> for domain::DemoRecord {
    type Error = String;

    fn try_from(d: Demo) -> Result<Self, String> {
        let Demo {
            v: _,
            task,
            id,
            description,
            feature_names,
            total_reward,
            steps_count,
            steps,
            steps_blob,
            created_ms,
            correction,
        } = d;
        Ok(domain::DemoRecord {
            task,
            id,
            description,
            feature_names,
            total_reward,
            steps_count,
            steps: steps.map(steps_from_stored).transpose()?,
            steps_blob,
            created_ms,
            correction,
        })
    }
}

impl From<&domain::DemoRecord> for Demo {
    fn from(d: &domain::DemoRecord) -> Self {
        let domain::DemoRecord {
            task,
            id,
            description,
            feature_names,
            total_reward,
            steps_count,
            steps,
            steps_blob,
            created_ms,
            correction,
        } = d;
        Demo {
            v: V,
            task: task.clone(),
            id: *id,
            description: description.clone(),
            feature_names: feature_names.clone(),
            total_reward: *total_reward,
            steps_count: *steps_count,
            steps: steps
                .as_ref()
                .map(|steps| steps.iter().map(Step::from).collect()),
            steps_blob: steps_blob.clone(),
            created_ms: *created_ms,
            correction: *correction,
        }
    }
}
