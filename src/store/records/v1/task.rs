//! v1 tasks and what they carry: the controller's input choice and the FIRL fit options.

use super::rollout::{Rollout, RolloutState};
use super::{SkillRef, V, refs_from_stored, refs_to_stored};
use crate::learn::firl as domain_firl;
use crate::records as domain;
use serde::{Deserialize, Serialize};

/// `tasks` tree: a task's pool, options and current controller.
#[derive(Clone, Debug, Serialize, Deserialize)]
pub struct Task {
    pub v: u32,
    pub name: String,
    pub description: String,
    pub pool: Vec<SkillRef>,
    pub input: InputChoice,
    pub options: FirlOptions,
    pub auto_refit: bool,
    pub controller_version: u32,
    pub created_ms: u64,
    pub updated_ms: u64,
    /// Absent in tasks stored before the service recorded what it changed on its own.
    #[serde(default)]
    pub notices: Vec<String>,
    /// Added after v1 shipped: written only when not the immediate default.
    #[serde(default, skip_serializing_if = "Rollout::is_default")]
    pub rollout: Rollout,
    /// Added after v1 shipped: written only once a rollout left a trace.
    #[serde(default, skip_serializing_if = "RolloutState::is_empty")]
    pub rollout_state: RolloutState,
    /// Added after v1 shipped: written only when on.
    #[serde(default, skip_serializing_if = "std::ops::Not::not")]
    pub learn_from_corrections: bool,
}

#[derive(Clone, Debug, Serialize, Deserialize)]
#[serde(rename_all = "snake_case", tag = "kind")]
pub enum InputChoice {
    Minimal,
    Full,
    Named { names: Vec<String> },
    Automatic { max_features: usize },
}

/// Missing fields read as v1's defaults (frozen here: later defaults of `learn/` do not
/// reinterpret stored tasks).
#[derive(Clone, Debug, Serialize, Deserialize)]
#[serde(default)]
pub struct FirlOptions {
    pub input: InputChoice,
    pub weighting: StepWeighting,
    pub fit: FitConfig,
}

impl Default for FirlOptions {
    fn default() -> Self {
        FirlOptions {
            input: InputChoice::Minimal,
            weighting: StepWeighting::Reward,
            fit: FitConfig::default(),
        }
    }
}

#[derive(Clone, Copy, Debug, Serialize, Deserialize)]
#[serde(rename_all = "snake_case", tag = "kind")]
pub enum StepWeighting {
    Uniform,
    Reward,
    PositiveReward,
    Affine { lambda: f32 },
    ReturnToGo { gamma: f32 },
}

#[derive(Clone, Debug, Serialize, Deserialize)]
#[serde(default)]
pub struct FitConfig {
    pub hidden: Vec<usize>,
    pub learning_rate: f64,
    pub max_epochs: usize,
    pub patience: usize,
    pub min_delta: f64,
    pub target_loss: f64,
    pub seed: u64,
    /// 0: the automatic rule (written only since fit reports; v1 before never held 0).
    pub action_epsilon: f32,
    /// `null`: the indicator follows ε's rule (written only since fit reports).
    pub action_match: Option<MatchKernel>,
    /// Added after v1 shipped: the quality gate's thresholds, written only when they differ
    /// from these defaults (so tasks stored before keep their bytes and read these).
    #[serde(skip_serializing_if = "Gate::is_default")]
    pub gate: Gate,
}

#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default)]
pub struct Gate {
    pub min_stage_evidence: f64,
    pub min_coverage: f64,
    pub min_decisive_agreement: f64,
    pub min_agreement: f64,
}

impl Default for Gate {
    fn default() -> Self {
        Gate {
            min_stage_evidence: -1.0,
            min_coverage: 0.5,
            min_decisive_agreement: 1.0,
            min_agreement: 0.5,
        }
    }
}

impl Gate {
    fn is_default(&self) -> bool {
        *self == Gate::default()
    }
}

impl Default for FitConfig {
    fn default() -> Self {
        FitConfig {
            hidden: vec![32],
            learning_rate: 0.02,
            max_epochs: 2000,
            patience: 50,
            min_delta: 1e-3,
            target_loss: 1e-4,
            seed: 0,
            action_epsilon: 0.1,
            action_match: Some(MatchKernel::Threshold),
            gate: Gate::default(),
        }
    }
}

#[derive(Clone, Copy, Debug, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum MatchKernel {
    Threshold,
    Graded,
}

impl From<InputChoice> for domain_firl::InputChoice {
    fn from(i: InputChoice) -> Self {
        match i {
            InputChoice::Minimal => Self::Minimal,
            InputChoice::Full => Self::Full,
            InputChoice::Named { names } => Self::Named { names },
            InputChoice::Automatic { max_features } => Self::Automatic { max_features },
        }
    }
}

impl From<&domain_firl::InputChoice> for InputChoice {
    fn from(i: &domain_firl::InputChoice) -> Self {
        use domain_firl::InputChoice as D;
        match i {
            D::Minimal => Self::Minimal,
            D::Full => Self::Full,
            D::Named { names } => Self::Named {
                names: names.clone(),
            },
            D::Automatic { max_features } => Self::Automatic {
                max_features: *max_features,
            },
        }
    }
}

impl From<StepWeighting> for domain_firl::StepWeighting {
    fn from(w: StepWeighting) -> Self {
        match w {
            StepWeighting::Uniform => Self::Uniform,
            StepWeighting::Reward => Self::Reward,
            StepWeighting::PositiveReward => Self::PositiveReward,
            StepWeighting::Affine { lambda } => Self::Affine { lambda },
            StepWeighting::ReturnToGo { gamma } => Self::ReturnToGo { gamma },
        }
    }
}

impl From<domain_firl::StepWeighting> for StepWeighting {
    fn from(w: domain_firl::StepWeighting) -> Self {
        use domain_firl::StepWeighting as D;
        match w {
            D::Uniform => Self::Uniform,
            D::Reward => Self::Reward,
            D::PositiveReward => Self::PositiveReward,
            D::Affine { lambda } => Self::Affine { lambda },
            D::ReturnToGo { gamma } => Self::ReturnToGo { gamma },
        }
    }
}

impl From<MatchKernel> for domain_firl::MatchKernel {
    fn from(k: MatchKernel) -> Self {
        match k {
            MatchKernel::Threshold => Self::Threshold,
            MatchKernel::Graded => Self::Graded,
        }
    }
}

impl From<domain_firl::MatchKernel> for MatchKernel {
    fn from(k: domain_firl::MatchKernel) -> Self {
        match k {
            domain_firl::MatchKernel::Threshold => Self::Threshold,
            domain_firl::MatchKernel::Graded => Self::Graded,
        }
    }
}

impl From<FitConfig> for domain_firl::FitConfig {
    fn from(f: FitConfig) -> Self {
        let FitConfig {
            hidden,
            learning_rate,
            max_epochs,
            patience,
            min_delta,
            target_loss,
            seed,
            action_epsilon,
            action_match,
            gate,
        } = f;
        let Gate {
            min_stage_evidence,
            min_coverage,
            min_decisive_agreement,
            min_agreement,
        } = gate;
        domain_firl::FitConfig {
            hidden,
            learning_rate,
            max_epochs,
            patience,
            min_delta,
            target_loss,
            seed,
            action_epsilon: (action_epsilon != 0.0).then_some(action_epsilon),
            action_match: action_match.map(Into::into),
            gate: domain_firl::GateThresholds {
                min_stage_evidence,
                min_coverage,
                min_decisive_agreement,
                min_agreement,
            },
        }
    }
}

impl From<&domain_firl::FitConfig> for FitConfig {
    fn from(f: &domain_firl::FitConfig) -> Self {
        let domain_firl::FitConfig {
            hidden,
            learning_rate,
            max_epochs,
            patience,
            min_delta,
            target_loss,
            seed,
            action_epsilon,
            action_match,
            gate,
        } = f;
        let domain_firl::GateThresholds {
            min_stage_evidence,
            min_coverage,
            min_decisive_agreement,
            min_agreement,
        } = gate;
        FitConfig {
            hidden: hidden.clone(),
            learning_rate: *learning_rate,
            max_epochs: *max_epochs,
            patience: *patience,
            min_delta: *min_delta,
            target_loss: *target_loss,
            seed: *seed,
            action_epsilon: action_epsilon.unwrap_or(0.0),
            action_match: action_match.map(Into::into),
            gate: Gate {
                min_stage_evidence: *min_stage_evidence,
                min_coverage: *min_coverage,
                min_decisive_agreement: *min_decisive_agreement,
                min_agreement: *min_agreement,
            },
        }
    }
}

impl From<FirlOptions> for domain_firl::FirlOptions {
    fn from(o: FirlOptions) -> Self {
        let FirlOptions {
            input,
            weighting,
            fit,
        } = o;
        domain_firl::FirlOptions {
            input: input.into(),
            weighting: weighting.into(),
            fit: fit.into(),
        }
    }
}

impl From<&domain_firl::FirlOptions> for FirlOptions {
    fn from(o: &domain_firl::FirlOptions) -> Self {
        let domain_firl::FirlOptions {
            input,
            weighting,
            fit,
        } = o;
        FirlOptions {
            input: input.into(),
            weighting: (*weighting).into(),
            fit: fit.into(),
        }
    }
}

impl TryFrom<Task> for domain::TaskRecord {
    type Error = String;
    fn try_from(t: Task) -> Result<Self, String> {
        let Task {
            v: _,
            name,
            description,
            pool,
            input,
            options,
            auto_refit,
            controller_version,
            created_ms,
            updated_ms,
            notices,
            rollout,
            rollout_state,
            learn_from_corrections,
        } = t;
        Ok(domain::TaskRecord {
            name,
            description,
            pool: refs_from_stored(pool),
            input: input.into(),
            options: options.into(),
            auto_refit,
            controller_version,
            created_ms,
            updated_ms,
            notices,
            rollout: rollout.into(),
            rollout_state: rollout_state.try_into()?,
            learn_from_corrections,
        })
    }
}

impl From<&domain::TaskRecord> for Task {
    fn from(t: &domain::TaskRecord) -> Self {
        let domain::TaskRecord {
            name,
            description,
            pool,
            input,
            options,
            auto_refit,
            controller_version,
            created_ms,
            updated_ms,
            notices,
            rollout,
            rollout_state,
            learn_from_corrections,
        } = t;
        Task {
            v: V,
            name: name.clone(),
            description: description.clone(),
            pool: refs_to_stored(pool),
            input: input.into(),
            options: options.into(),
            auto_refit: *auto_refit,
            controller_version: *controller_version,
            created_ms: *created_ms,
            updated_ms: *updated_ms,
            notices: notices.clone(),
            rollout: rollout.into(),
            rollout_state: rollout_state.into(),
            learn_from_corrections: *learn_from_corrections,
        }
    }
}
