//! Format v1 of every stored record, frozen: these types change only to read what v1 records
//! already hold. Each mirrors, field for field and attribute for attribute, what the service
//! serialised before the store owned its format (commit f07b41b), so the bytes written are the
//! bytes written then (tests/fixtures/store/, tests/it/store_format.rs).

mod controller;
mod demo;
mod report;
mod rollout;
mod skill;
mod task;

pub use controller::{Controller, ControllerInput, Layer};
pub(in crate::store) use demo::steps_from_stored;
pub use demo::{Demo, Step};
pub use report::Report;
pub use rollout::Outcome;
pub use skill::{ActionSpec, Activation, Network, ObservationKind, ObservationSpec, SkillVersion};
pub use task::{FirlOptions, FitConfig, InputChoice, MatchKernel, StepWeighting, Task};

use crate::records as domain;
use serde::{Deserialize, Serialize};

/// The format marker these types write.
const V: u32 = 1;

/// `skills` tree: the latest version number of a skill.
#[derive(Clone, Debug, Serialize, Deserialize)]
pub struct SkillHead {
    pub v: u32,
    pub name: String,
    pub latest: u32,
}

impl From<SkillHead> for domain::SkillHead {
    fn from(s: SkillHead) -> Self {
        let SkillHead { v: _, name, latest } = s;
        domain::SkillHead { name, latest }
    }
}

impl From<&domain::SkillHead> for SkillHead {
    fn from(h: &domain::SkillHead) -> Self {
        let domain::SkillHead { name, latest } = h;
        SkillHead {
            v: V,
            name: name.clone(),
            latest: *latest,
        }
    }
}

/// A reference to a skill version (0: the latest non-deprecated one).
#[derive(Clone, Debug, Serialize, Deserialize)]
pub struct SkillRef {
    pub name: String,
    pub version: u32,
}

impl From<SkillRef> for domain::SkillRefRecord {
    fn from(s: SkillRef) -> Self {
        let SkillRef { name, version } = s;
        domain::SkillRefRecord { name, version }
    }
}

impl From<&domain::SkillRefRecord> for SkillRef {
    fn from(r: &domain::SkillRefRecord) -> Self {
        let domain::SkillRefRecord { name, version } = r;
        SkillRef {
            name: name.clone(),
            version: *version,
        }
    }
}

fn refs_from_stored(refs: Vec<SkillRef>) -> Vec<domain::SkillRefRecord> {
    refs.into_iter().map(Into::into).collect()
}

fn refs_to_stored(refs: &[domain::SkillRefRecord]) -> Vec<SkillRef> {
    refs.iter().map(Into::into).collect()
}

/// `jobs` tree: a fit job.
#[derive(Clone, Debug, Serialize, Deserialize)]
pub struct Job {
    pub v: u32,
    pub id: u64,
    pub task: String,
    pub state: JobState,
    pub epoch: u32,
    pub loss: f64,
    pub controller_version: u32,
    pub error: String,
    pub trigger: String,
    pub created_ms: u64,
    pub finished_ms: u64,
    /// Added after v1 shipped (absent, and then not written, in older jobs): StartFit's
    /// `force`, and the fit report once the fit ran.
    #[serde(default, skip_serializing_if = "std::ops::Not::not")]
    pub force: bool,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub report: Option<Report>,
}

#[derive(Clone, Copy, Debug, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum JobState {
    Queued,
    Running,
    Succeeded,
    Failed,
    Cancelled,
}

impl From<JobState> for domain::JobStateRecord {
    fn from(s: JobState) -> Self {
        match s {
            JobState::Queued => Self::Queued,
            JobState::Running => Self::Running,
            JobState::Succeeded => Self::Succeeded,
            JobState::Failed => Self::Failed,
            JobState::Cancelled => Self::Cancelled,
        }
    }
}

impl From<domain::JobStateRecord> for JobState {
    fn from(s: domain::JobStateRecord) -> Self {
        use domain::JobStateRecord as D;
        match s {
            D::Queued => Self::Queued,
            D::Running => Self::Running,
            D::Succeeded => Self::Succeeded,
            D::Failed => Self::Failed,
            D::Cancelled => Self::Cancelled,
        }
    }
}

impl From<Job> for domain::JobRecord {
    fn from(j: Job) -> Self {
        let Job {
            v: _,
            id,
            task,
            state,
            epoch,
            loss,
            controller_version,
            error,
            trigger,
            created_ms,
            finished_ms,
            force,
            report,
        } = j;
        domain::JobRecord {
            id,
            task,
            state: state.into(),
            epoch,
            loss,
            controller_version,
            error,
            trigger,
            created_ms,
            finished_ms,
            force,
            report: report.map(Into::into),
        }
    }
}

impl From<&domain::JobRecord> for Job {
    fn from(j: &domain::JobRecord) -> Self {
        let domain::JobRecord {
            id,
            task,
            state,
            epoch,
            loss,
            controller_version,
            error,
            trigger,
            created_ms,
            finished_ms,
            force,
            report,
        } = j;
        Job {
            v: V,
            id: *id,
            task: task.clone(),
            state: (*state).into(),
            epoch: *epoch,
            loss: *loss,
            controller_version: *controller_version,
            error: error.clone(),
            trigger: trigger.clone(),
            created_ms: *created_ms,
            finished_ms: *finished_ms,
            force: *force,
            report: report.as_ref().map(Report::from),
        }
    }
}
