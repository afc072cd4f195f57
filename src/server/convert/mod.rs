//! Conversions between `firl.v1` messages and the domain records, with input validation that
//! names the offending field.

use crate::api::v1 as pb;
use crate::env::OBS_MAX;
use crate::learn::firl::quality::{self, FitQuality};
use crate::learn::firl::{FirlOptions, InputChoice, MatchKernel, StepWeighting};
use crate::policy::sb3::Sb3Policy;
use crate::policy::{
    ActionSpec, Activation, LayerWeights, MlpConfig, ObservationKind, ObservationSpec,
};
use crate::records::*;
use crate::service::error::{ServiceError, ServiceResult, invalid, shown};
use crate::service::library::RawStep;

mod rollout;
pub use rollout::{episode_report, episode_stats, pb_rollout_policy, rollout_policy};

pub fn timestamp(ms: u64) -> Option<prost_types::Timestamp> {
    (ms > 0).then(|| prost_types::Timestamp {
        seconds: (ms / 1000) as i64,
        nanos: ((ms % 1000) * 1_000_000) as i32,
    })
}

pub fn skill_version(r: &SkillVersionRecord) -> pb::SkillVersion {
    pb::SkillVersion {
        name: r.name.clone(),
        version: r.version,
        description: r.description.clone(),
        labels: r.labels.clone().into_iter().collect(),
        observation: Some(pb::ObservationSpec {
            kind: r.observation.kind.name().into(),
            shape: r.observation.shape.iter().map(|&s| s as u32).collect(),
            scale: r.observation.scale.clone(),
            offset: r.observation.offset.clone(),
            clip: r.observation.clip.unwrap_or(0.0),
        }),
        action: Some(action_spec(&r.action)),
        network: Some(pb::NetworkConfig {
            sizes: r.network.sizes.iter().map(|&s| s as u32).collect(),
            activation: match r.network.activation {
                Activation::Tanh => "tanh".into(),
                Activation::Relu => "relu".into(),
            },
        }),
        weights_sha256: r.weights_sha256.clone(),
        weights_bytes: r.weights_bytes,
        deprecated: r.deprecated,
        created: timestamp(r.created_ms),
    }
}

use crate::api::wire::action_spec;

/// A manifest's observation spec, checked on its own (`ObservationSpec::validate`).
pub fn observation_spec(o: Option<&pb::ObservationSpec>) -> ServiceResult<ObservationSpec> {
    let pb::ObservationSpec {
        kind,
        shape,
        scale,
        offset,
        clip,
    } = o.ok_or_else(|| invalid("manifest.observation: required"))?;
    // 0 (the proto's default) declares no bound; anything else is checked by `validate`.
    let clip = (*clip != 0.0).then_some(*clip);
    let kind = ObservationKind::parse(kind).ok_or_else(|| {
        invalid(format!(
            "manifest.observation.kind: {} is not one of {:?}",
            shown(kind),
            ObservationKind::ALL.map(ObservationKind::name)
        ))
    })?;
    let shape: Vec<usize> = shape.iter().map(|&s| s as usize).collect();
    let spec = match kind.memory() {
        // The memory kinds fix their scale; clients need not spell out its 171 or 175 divisors.
        Some(memory) if !memory.is_empty() && scale.is_empty() && offset.is_empty() => {
            ObservationSpec {
                shape,
                clip,
                ..ObservationSpec::with_memory(memory)
            }
        }
        _ => ObservationSpec {
            kind,
            scale: match (scale.is_empty(), kind) {
                (true, ObservationKind::Minigrid) => OBS_MAX.to_vec(),
                (true, _) => vec![1.0],
                (false, _) => scale.clone(),
            },
            offset: offset.clone(),
            clip,
            shape,
        },
    };
    spec.validate()
        .map_err(|e| invalid(format!("manifest.observation.{e}")))?;
    Ok(spec)
}

pub fn parse_action_spec(a: Option<&pb::ActionSpec>) -> ServiceResult<ActionSpec> {
    use pb::action_spec::Kind;
    let spec = match a.and_then(|a| a.kind.as_ref()) {
        Some(Kind::Discrete(pb::DiscreteActions { n })) => ActionSpec::Discrete { n: *n as usize },
        Some(Kind::Continuous(pb::ContinuousActions {
            low,
            high,
            tanh_squash,
        })) => ActionSpec::Continuous {
            low: low.clone(),
            high: high.clone(),
            tanh_squash: *tanh_squash,
        },
        None => {
            return Err(invalid(
                "manifest.action: required (discrete or continuous)",
            ));
        }
    };
    spec.validate()
        .map_err(|e| invalid(format!("manifest.action.{e}")))?;
    Ok(spec)
}

/// A manifest's network config; empty sizes are read from the uploaded layers, an empty
/// activation is `default_activation`.
pub fn network(
    n: Option<&pb::NetworkConfig>,
    layers: &[LayerWeights],
    default_activation: Activation,
) -> ServiceResult<MlpConfig> {
    let pb::NetworkConfig { sizes, activation } =
        n.ok_or_else(|| invalid("manifest.network: required"))?;
    let activation = match activation.as_str() {
        "" => default_activation,
        "tanh" => Activation::Tanh,
        "relu" => Activation::Relu,
        other => {
            return Err(invalid(format!(
                "manifest.network.activation: {} is not tanh or relu",
                shown(other)
            )));
        }
    };
    let sizes: Vec<usize> = if sizes.is_empty() {
        layers
            .first()
            .map(|l| l.inputs)
            .into_iter()
            .chain(layers.iter().map(|l| l.outputs))
            .collect()
    } else {
        sizes.iter().map(|&s| s as usize).collect()
    };
    let cfg = MlpConfig::new(sizes).with_activation(activation);
    cfg.validate()
        .map_err(|e| invalid(format!("manifest.network.sizes: {e}")))?;
    Ok(cfg)
}

pub fn skill_ref(r: &pb::SkillRef) -> SkillRefRecord {
    SkillRefRecord {
        name: r.name.clone(),
        version: r.version,
    }
}

pub fn pb_skill_ref(r: &SkillRefRecord) -> pb::SkillRef {
    pb::SkillRef {
        name: r.name.clone(),
        version: r.version,
    }
}

/// A task's fit settings from the wire, each checked against its documented range (the
/// proto's `FitConfig`); unset fields keep the defaults. Errors name the field relative to
/// the `FitConfig` (callers place them: `spec.fit.` or `fit.`).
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

/// A demonstration step as sent; it is checked against the task's pool by the library.
pub fn raw_step(s: &pb::DemoStep) -> RawStep {
    let pb::DemoStep {
        observation,
        minimal,
        features,
        action,
        continuous_action,
        reward,
    } = s;
    RawStep {
        observation: observation.clone(),
        minimal: minimal.clone(),
        features: features.clone(),
        action: *action,
        continuous_action: continuous_action.clone(),
        reward: *reward,
    }
}

pub use crate::api::wire::demo_step as pb_demo_step;

pub fn demo(d: &DemoRecord) -> pb::Demonstration {
    pb::Demonstration {
        correction: d.correction,
        task: d.task.clone(),
        id: d.id,
        steps: d.steps_count,
        total_reward: d.total_reward,
        description: d.description.clone(),
        created: timestamp(d.created_ms),
    }
}

pub fn job(j: &JobRecord) -> pb::Job {
    let state = match j.state {
        JobStateRecord::Queued => pb::JobState::Queued,
        JobStateRecord::Running => pb::JobState::Running,
        JobStateRecord::Succeeded => pb::JobState::Succeeded,
        JobStateRecord::Failed => pb::JobState::Failed,
        JobStateRecord::Cancelled => pb::JobState::Cancelled,
    };
    pb::Job {
        id: j.id.to_string(),
        task: j.task.clone(),
        state: state as i32,
        epoch: j.epoch,
        loss: j.loss,
        controller_version: j.controller_version,
        error: j.error.clone(),
        trigger: j.trigger.clone(),
        created: timestamp(j.created_ms),
        finished: timestamp(j.finished_ms),
        report: j.report.as_ref().map(fit_report),
        force: j.force,
    }
}

pub fn fit_report(r: &FitQuality) -> pb::FitReport {
    let FitQuality {
        indicator,
        epsilon,
        epsilon_rule,
        overall,
        demos,
        stages,
        stages_total,
        unmatched_runs,
        unmatched_runs_total,
        decisive_misses,
        leave_one_out_agreement,
        gate,
    } = r;
    let run = |u: &quality::UnmatchedRun| pb::UnmatchedRun {
        demo_id: u.demo_id,
        first_step: u.first_step,
        last_step: u.last_step,
        action: u.action.clone(),
        nearest_skill: u.nearest_skill.clone(),
        distance: u.distance,
    };
    let demo = |d: &quality::DemoQuality| pb::DemoQuality {
        demo_id: d.demo_id,
        steps: d.steps,
        covered: d.covered,
        ambiguous: d.ambiguous,
        agreement: d.agreement,
        decisive_agreement: d.decisive_agreement,
        leave_one_out_agreement: d.leave_one_out_agreement,
    };
    pb::FitReport {
        indicator: indicator.clone(),
        epsilon: *epsilon,
        epsilon_rule: epsilon_rule.clone(),
        overall: Some(demo(overall)),
        demos: demos.iter().map(demo).collect(),
        stages: stages
            .iter()
            .map(|s| pb::StageQuality {
                demo_id: s.demo_id,
                first_step: s.first_step,
                last_step: s.last_step,
                best_skill: s.best_skill.clone(),
                evidence: s.evidence,
                matched: s.matched,
            })
            .collect(),
        stages_total: *stages_total,
        unmatched_runs: unmatched_runs.iter().map(run).collect(),
        unmatched_runs_total: *unmatched_runs_total,
        decisive_misses: decisive_misses.iter().map(run).collect(),
        leave_one_out_agreement: *leave_one_out_agreement,
        gate: Some(pb::GateVerdict {
            passed: gate.passed,
            forced: gate.forced,
            reasons: gate.reasons.clone(),
        }),
    }
}

/// A controller reply with its outcomes and its role in the task.
pub fn controller(
    c: &ControllerRecord,
    outcomes: &crate::service::outcomes::OutcomeCounts,
    role: crate::service::rollout::Role,
) -> pb::Controller {
    pb::Controller {
        task: c.task.clone(),
        version: c.version,
        skills: c.skills.iter().map(pb_skill_ref).collect(),
        features: c.selected_features.clone(),
        final_loss: c.final_loss,
        matched_fraction: c.matched_fraction,
        epochs: c.epochs,
        job_id: c.job_id.to_string(),
        created: timestamp(c.created_ms),
        report: c.report.as_ref().map(fit_report),
        outcomes: Some(episode_stats(outcomes)),
        role: role.name().into(),
    }
}

pub fn job_id(field: &str, id: &str) -> ServiceResult<u64> {
    id.parse()
        .map_err(|_| invalid(format!("{field}: {} is not a job id", shown(id))))
}

/// An SB3 actor's action is what SB3's `predict` returns only with the matching output step:
/// SAC and TD3 squash with tanh, DQN is discrete.
pub fn check_sb3_action(policy: Sb3Policy, action: &ActionSpec) -> Result<(), ServiceError> {
    match (policy, action) {
        (Sb3Policy::Dqn, ActionSpec::Continuous { .. }) => Err(invalid(
            "manifest.action: a DQN policy has discrete actions",
        )),
        (Sb3Policy::Sac | Sb3Policy::Td3, ActionSpec::Discrete { .. }) => Err(invalid(format!(
            "manifest.action: a {} actor has continuous actions",
            policy.name()
        ))),
        (_, ActionSpec::Continuous { tanh_squash, .. }) if *tanh_squash != policy.squashes() => {
            Err(invalid(format!(
                "manifest.action.continuous.tanh_squash: a {} actor {}, so set it to {}",
                policy.name(),
                if policy.squashes() {
                    "squashes its output with tanh before rescaling it to the bounds"
                } else {
                    "outputs the mean, which SB3 clips to the bounds"
                },
                policy.squashes()
            )))
        }
        _ => Ok(()),
    }
}
