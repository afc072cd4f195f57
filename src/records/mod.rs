//! The library's records: what skills, tasks, demonstrations, controllers, jobs, outcomes and
//! rollouts are, as the service's logic (`crate::service`) works with them and the store
//! (`crate::store`) keeps them; both stand on this module, neither on the other's types. They
//! are not the stored format: the store keeps its own frozen, versioned types
//! (`crate::store::records`) and converts them to and from these, so a change here is a
//! compile error there until the stored form decides what to do with it.

pub mod outcomes;
pub mod rollout;

use crate::demo::DemoStep;
use crate::learn::firl::{ControllerInput, FirlOptions, FitQuality, InputChoice};
use crate::policy::skill::{ActionSpec, ObservationSpec};
use crate::policy::{LayerWeights, MlpConfig};
pub use outcomes::OutcomeCounts;
pub use rollout::{RolloutPolicy, RolloutState};
use std::collections::BTreeMap;

pub fn now_ms() -> u64 {
    std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)
        .map_or(0, |d| d.as_millis() as u64)
}

/// A skill's latest version number.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct SkillHead {
    pub name: String,
    pub latest: u32,
}

/// One immutable skill version; its weights live in the blob store.
#[derive(Clone, Debug, PartialEq)]
pub struct SkillVersionRecord {
    pub name: String,
    pub version: u32,
    pub description: String,
    pub labels: BTreeMap<String, String>,
    pub observation: ObservationSpec,
    pub action: ActionSpec,
    pub network: MlpConfig,
    /// SHA-256 of the firl safetensors encoding (the blob's address).
    pub weights_sha256: String,
    pub weights_bytes: u64,
    pub deprecated: bool,
    pub created_ms: u64,
    /// Stored as a breaking change: it reads or acts otherwise than the version before it.
    pub breaking: bool,
}

#[derive(Clone, Debug, PartialEq, Eq)]
pub struct SkillRefRecord {
    pub name: String,
    /// 0: follow the latest non-deprecated version.
    pub version: u32,
}

#[derive(Clone, Debug, PartialEq)]
pub struct TaskRecord {
    pub name: String,
    pub description: String,
    pub pool: Vec<SkillRefRecord>,
    pub input: InputChoice,
    pub options: FirlOptions,
    pub auto_refit: bool,
    pub controller_version: u32,
    pub created_ms: u64,
    pub updated_ms: u64,
    /// What the service changed on its own and why (e.g. a pool entry pinned before a
    /// breaking skill version), oldest first.
    pub notices: Vec<String>,
    /// How new controller versions go live.
    pub rollout: RolloutPolicy,
    /// The candidate, rejected versions and decisions of that rollout.
    pub rollout_state: RolloutState,
    /// Whether fits use the correction demonstrations sessions kept after takeovers.
    pub learn_from_corrections: bool,
}

/// One controller version's episode outcomes (`outcomes` tree).
#[derive(Clone, Debug, PartialEq)]
pub struct OutcomeRecord {
    pub task: String,
    pub version: u32,
    pub counts: OutcomeCounts,
}

#[derive(Clone, Debug, PartialEq)]
pub struct DemoRecord {
    pub task: String,
    pub id: u64,
    pub description: String,
    pub feature_names: Vec<String>,
    pub total_reward: f32,
    pub steps_count: u32,
    /// Steps inline when small, else the blob holding them (`Store::place_demo_steps`).
    pub steps: Option<Vec<DemoStep>>,
    pub steps_blob: Option<String>,
    pub created_ms: u64,
    /// Kept by an ActStream session from a person's takeover to the episode's successful end
    /// (used by fits only when the task learns from corrections).
    pub correction: bool,
}

#[derive(Clone, Debug, PartialEq)]
pub struct ControllerRecord {
    pub task: String,
    pub version: u32,
    /// Pinned skill versions, in pool order.
    pub skills: Vec<SkillRefRecord>,
    pub input: ControllerInput,
    pub hidden: Vec<usize>,
    pub layers: Vec<LayerWeights>,
    pub selected_features: Vec<String>,
    pub final_loss: f64,
    pub matched_fraction: f64,
    pub epochs: u32,
    pub job_id: u64,
    pub created_ms: u64,
    /// The fit report (None for controllers fitted before firl kept reports).
    pub report: Option<FitQuality>,
}

#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum JobStateRecord {
    Queued,
    Running,
    Succeeded,
    Failed,
    Cancelled,
}

impl JobStateRecord {
    pub fn is_final(self) -> bool {
        matches!(self, Self::Succeeded | Self::Failed | Self::Cancelled)
    }
}

#[derive(Clone, Debug, PartialEq)]
pub struct JobRecord {
    pub id: u64,
    pub task: String,
    pub state: JobStateRecord,
    pub epoch: u32,
    pub loss: f64,
    pub controller_version: u32,
    pub error: String,
    pub trigger: String,
    pub created_ms: u64,
    pub finished_ms: u64,
    /// Keep the controller even when the quality gate refuses it.
    pub force: bool,
    /// The fit report once the fit ran (the new controller's, or the refused one's).
    pub report: Option<FitQuality>,
}
