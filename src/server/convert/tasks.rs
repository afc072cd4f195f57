//! Tasks on the wire: specs (validated, naming the field), fit settings, tasks.

use super::{pb_rollout_policy, pb_skill_ref, rollout, rollout_policy, skill_ref, timestamp};
use crate::api::v1 as pb;
use crate::learn::firl::{FirlOptions, InputChoice, MatchKernel, StepWeighting};
use crate::records::*;
use crate::service::error::{ServiceResult, invalid, shown};

/// A task's fit settings from the wire, each checked against its documented range (the
/// proto's `FitConfig`); unset fields keep the defaults. Errors name the field relative to
/// the `FitConfig` (callers place them: `spec.fit.` or `fit.`).
// About 100 lines: one range check per FitConfig field, in the proto's order, so each
// field's rule sits beside its message.
pub fn fit_options(fit: Option<&pb::FitConfig>) -> ServiceResult<FirlOptions> {
    let mut options = FirlOptions::default();
    if let Some(fit) = fit {
        options.weighting = match pb::Loss::try_from(fit.loss) {
            Ok(pb::Loss::Unspecified | pb::Loss::RewardAugmented) => StepWeighting::Reward,
            Ok(pb::Loss::Plain) => StepWeighting::Uniform,
            Ok(pb::Loss::PositiveReward) => StepWeighting::PositiveReward,
            Ok(pb::Loss::ReturnToGo) => StepWeighting::ReturnToGo { gamma: 0.9 },
            Err(_) => {
                return Err(invalid(format!("loss: unknown value {}", fit.loss)));
            }
        };
        if !fit.hidden.is_empty() {
            check_hidden(&fit.hidden)?;
            options.fit.hidden = fit.hidden.iter().map(|&h| h as usize).collect();
        }
        if fit.learning_rate != 0.0 {
            let lr = fit.learning_rate;
            if !(lr.is_finite() && lr > 0.0 && lr <= MAX_LEARNING_RATE) {
                return Err(invalid(format!(
                    "learning_rate: {lr} is outside (0, {MAX_LEARNING_RATE}]"
                )));
            }
            options.fit.learning_rate = lr;
        }
        if fit.max_epochs != 0 {
            if fit.max_epochs > MAX_EPOCHS {
                return Err(invalid(format!(
                    "max_epochs: {} is above {MAX_EPOCHS}",
                    fit.max_epochs
                )));
            }
            options.fit.max_epochs = fit.max_epochs as usize;
        }
        options.fit.seed = fit.seed;
        if fit.action_epsilon != 0.0 {
            if !(fit.action_epsilon.is_finite()
                && fit.action_epsilon > 0.0
                && fit.action_epsilon <= MAX_ACTION_EPSILON)
            {
                return Err(invalid(format!(
                    "action_epsilon: {} is outside (0, {MAX_ACTION_EPSILON}]",
                    fit.action_epsilon
                )));
            }
            options.fit.action_epsilon = Some(fit.action_epsilon);
        }
        options.fit.action_match = match pb::ActionMatch::try_from(fit.action_match) {
            Ok(pb::ActionMatch::Unspecified) => None,
            Ok(pb::ActionMatch::Threshold) => Some(MatchKernel::Threshold),
            Ok(pb::ActionMatch::Graded) => Some(MatchKernel::Graded),
            Err(_) => {
                return Err(invalid(format!(
                    "action_match: unknown value {}",
                    fit.action_match
                )));
            }
        };
        if let Some(gate) = &fit.gate {
            let g = &mut options.fit.gate;
            for (field, value, low, high, slot) in [
                (
                    "min_stage_evidence",
                    gate.min_stage_evidence,
                    -10.0,
                    10.0,
                    &mut g.min_stage_evidence,
                ),
                (
                    "min_coverage",
                    gate.min_coverage,
                    0.0,
                    1.0,
                    &mut g.min_coverage,
                ),
                (
                    "min_decisive_agreement",
                    gate.min_decisive_agreement,
                    0.0,
                    1.0,
                    &mut g.min_decisive_agreement,
                ),
                (
                    "min_agreement",
                    gate.min_agreement,
                    0.0,
                    1.0,
                    &mut g.min_agreement,
                ),
            ] {
                let Some(v) = value else { continue };
                if !(v.is_finite() && (low..=high).contains(&v)) {
                    return Err(invalid(format!(
                        "gate.{field}: {v} is outside [{low}, {high}]"
                    )));
                }
                *slot = v;
            }
        }
    }
    Ok(options)
}

pub fn task_record(spec: &pb::TaskSpec) -> ServiceResult<TaskRecord> {
    use pb::observation_selection::Kind;
    let input = match spec.observation.as_ref().and_then(|o| o.kind.as_ref()) {
        None | Some(Kind::Minimal(_)) => InputChoice::Minimal,
        Some(Kind::Full(_)) => InputChoice::Full,
        Some(Kind::Features(f)) => {
            for (i, n) in f.names.iter().enumerate() {
                if !crate::env::FEATURE_NAMES.contains(&n.as_str()) {
                    return Err(invalid(format!(
                        "spec.observation.features.names[{i}]: unknown feature {}; known: {:?}",
                        shown(n),
                        crate::env::FEATURE_NAMES
                    )));
                }
            }
            InputChoice::Named {
                names: f.names.clone(),
            }
        }
        Some(Kind::AutomaticMaxFeatures(n)) if *n > 0 => InputChoice::Automatic {
            max_features: *n as usize,
        },
        Some(Kind::AutomaticMaxFeatures(_)) => {
            return Err(invalid(
                "spec.observation.automatic_max_features: must be at least 1",
            ));
        }
    };
    let options = fit_options(spec.fit.as_ref()).map_err(|e| e.under("spec.fit"))?;
    Ok(TaskRecord {
        name: spec.name.clone(),
        description: spec.description.clone(),
        pool: spec.pool.iter().map(skill_ref).collect(),
        input,
        options,
        auto_refit: spec.auto_refit,
        controller_version: 0,
        created_ms: now_ms(),
        updated_ms: now_ms(),
        notices: Vec::new(),
        rollout: rollout_policy(spec.rollout.as_ref(), "spec.rollout.")?,
        rollout_state: Default::default(),
        learn_from_corrections: spec.learn_from_corrections,
    })
}

/// Bounds of a controller's shape and of the fit settings (docs/operations.md "Limits and guarantees"). Adam's step is
/// about the learning rate in every weight, so above 1 no fit converges; a controller reads
/// one observation and weighs at most a pool, so 8 layers of 4,096 and 4M weights between
/// hidden layers (16 MB, 64 MB with Adam's state and gradients) are far beyond any task's need
/// while keeping one fit's memory known before it starts.
pub const MAX_HIDDEN_LAYERS: usize = 8;
pub const MAX_HIDDEN_WIDTH: u32 = 4096;
pub const MAX_HIDDEN_WEIGHTS: u64 = 4 << 20;
pub const MAX_LEARNING_RATE: f64 = 1.0;
pub const MAX_EPOCHS: u32 = 100_000;
pub const MAX_ACTION_EPSILON: f32 = 1e3;

fn check_hidden(hidden: &[u32]) -> ServiceResult<()> {
    if hidden.len() > MAX_HIDDEN_LAYERS {
        return Err(invalid(format!(
            "hidden: {} layers; at most {MAX_HIDDEN_LAYERS}",
            hidden.len()
        )));
    }
    if let Some(i) = hidden.iter().position(|&h| h == 0 || h > MAX_HIDDEN_WIDTH) {
        return Err(invalid(format!(
            "hidden[{i}]: width {} is outside 1..={MAX_HIDDEN_WIDTH}",
            hidden[i]
        )));
    }
    let between: u64 = hidden
        .windows(2)
        .map(|w| u64::from(w[0]) * u64::from(w[1]))
        .sum();
    if between > MAX_HIDDEN_WEIGHTS {
        return Err(invalid(format!(
            "hidden: {between} weights between hidden layers; at most {MAX_HIDDEN_WEIGHTS}"
        )));
    }
    Ok(())
}

pub fn task(t: &TaskRecord) -> pb::Task {
    use pb::observation_selection::Kind;
    let kind = match &t.input {
        InputChoice::Minimal => Kind::Minimal(true),
        InputChoice::Full => Kind::Full(true),
        InputChoice::Named { names } => Kind::Features(pb::FeatureNames {
            names: names.clone(),
        }),
        InputChoice::Automatic { max_features } => Kind::AutomaticMaxFeatures(*max_features as u32),
    };
    let loss = match t.options.weighting {
        StepWeighting::Uniform => pb::Loss::Plain,
        StepWeighting::Reward => pb::Loss::RewardAugmented,
        StepWeighting::PositiveReward => pb::Loss::PositiveReward,
        StepWeighting::ReturnToGo { .. } | StepWeighting::Affine { .. } => pb::Loss::ReturnToGo,
    };
    let (candidate_version, rejected_versions, decisions) =
        rollout::rollout_state(&t.rollout_state);
    pb::Task {
        spec: Some(pb::TaskSpec {
            name: t.name.clone(),
            description: t.description.clone(),
            pool: t.pool.iter().map(pb_skill_ref).collect(),
            observation: Some(pb::ObservationSelection { kind: Some(kind) }),
            fit: Some(pb::FitConfig {
                loss: loss as i32,
                hidden: t.options.fit.hidden.iter().map(|&h| h as u32).collect(),
                learning_rate: t.options.fit.learning_rate,
                max_epochs: t.options.fit.max_epochs as u32,
                seed: t.options.fit.seed,
                action_epsilon: t.options.fit.action_epsilon.unwrap_or(0.0),
                action_match: match t.options.fit.action_match {
                    None => pb::ActionMatch::Unspecified,
                    Some(MatchKernel::Threshold) => pb::ActionMatch::Threshold,
                    Some(MatchKernel::Graded) => pb::ActionMatch::Graded,
                } as i32,
                gate: Some(pb::QualityGate {
                    min_stage_evidence: Some(t.options.fit.gate.min_stage_evidence),
                    min_coverage: Some(t.options.fit.gate.min_coverage),
                    min_decisive_agreement: Some(t.options.fit.gate.min_decisive_agreement),
                    min_agreement: Some(t.options.fit.gate.min_agreement),
                }),
            }),
            auto_refit: t.auto_refit,
            rollout: Some(pb_rollout_policy(&t.rollout)),
            learn_from_corrections: t.learn_from_corrections,
        }),
        controller_version: t.controller_version,
        created: timestamp(t.created_ms),
        updated: timestamp(t.updated_ms),
        notices: t.notices.clone(),
        candidate_version,
        rejected_versions,
        decisions,
    }
}
