//! Conversions between `firl.v1` messages and the domain records, with input validation that
//! names the offending field.

use crate::api::v1 as pb;
use crate::demo::DemoStep;
use crate::env::OBS_LEN;
use crate::env::memory::{MEMORY_LEN, MEMORY_PER_COLOR, UNSEEN_LEN};
use crate::learn::firl::{FirlOptions, InputChoice, StepWeighting};
use crate::policy::skill::{ActionSpec, DOOR_MEMORY_KIND, ObservationSpec, UNSEEN_CELLS_KIND};
use crate::policy::{Activation, MlpConfig};
use crate::service::error::{ServiceResult, invalid};
use crate::service::records::*;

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
            kind: r.observation.kind.clone(),
            shape: r.observation.shape.iter().map(|&s| s as u32).collect(),
            scale: r.observation.scale.clone(),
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

fn action_spec(a: &ActionSpec) -> pb::ActionSpec {
    use pb::action_spec::Kind;
    pb::ActionSpec {
        kind: Some(match a {
            ActionSpec::Discrete { n } => Kind::Discrete(pb::DiscreteActions { n: *n as u32 }),
            ActionSpec::Continuous { low, high } => Kind::Continuous(pb::ContinuousActions {
                low: low.clone(),
                high: high.clone(),
            }),
        }),
    }
}

pub fn observation_spec(o: Option<&pb::ObservationSpec>) -> ServiceResult<ObservationSpec> {
    let o = o.ok_or_else(|| invalid("manifest.observation: required"))?;
    if o.shape.is_empty() || o.shape.contains(&0) {
        return Err(invalid(
            "manifest.observation.shape: needs at least one dimension, none zero",
        ));
    }
    if o.scale.iter().any(|s| !s.is_finite() || *s == 0.0) {
        return Err(invalid(
            "manifest.observation.scale: values must be finite and non-zero",
        ));
    }
    if (o.kind == DOOR_MEMORY_KIND || o.kind == UNSEEN_CELLS_KIND) && o.scale.is_empty() {
        // The kind fixes the scale; clients need not spell out its 171 or 175 divisors.
        let fixed = if o.kind == DOOR_MEMORY_KIND {
            ObservationSpec::minigrid_with_door_memory()
        } else {
            ObservationSpec::minigrid_with_unseen_cells()
        };
        return Ok(ObservationSpec {
            shape: o.shape.iter().map(|&s| s as usize).collect(),
            ..fixed
        });
    }
    Ok(ObservationSpec {
        kind: if o.kind.is_empty() {
            "custom".into()
        } else {
            o.kind.clone()
        },
        shape: o.shape.iter().map(|&s| s as usize).collect(),
        scale: if o.scale.is_empty() {
            vec![1.0]
        } else {
            o.scale.clone()
        },
    })
}

pub fn parse_action_spec(a: Option<&pb::ActionSpec>) -> ServiceResult<ActionSpec> {
    use pb::action_spec::Kind;
    match a.and_then(|a| a.kind.as_ref()) {
        Some(Kind::Discrete(d)) if d.n > 0 => Ok(ActionSpec::Discrete { n: d.n as usize }),
        Some(Kind::Discrete(_)) => Err(invalid("manifest.action.discrete.n: must be at least 1")),
        Some(Kind::Continuous(c)) => {
            if c.low.is_empty() || c.low.len() != c.high.len() {
                return Err(invalid(
                    "manifest.action.continuous: low and high need the same non-zero length",
                ));
            }
            if c.low
                .iter()
                .zip(&c.high)
                .any(|(l, h)| !(l.is_finite() && h.is_finite() && l <= h))
            {
                return Err(invalid(
                    "manifest.action.continuous: bounds must be finite with low <= high",
                ));
            }
            Ok(ActionSpec::Continuous {
                low: c.low.clone(),
                high: c.high.clone(),
            })
        }
        None => Err(invalid(
            "manifest.action: required (discrete or continuous)",
        )),
    }
}

pub fn network(n: Option<&pb::NetworkConfig>) -> ServiceResult<MlpConfig> {
    let n = n.ok_or_else(|| invalid("manifest.network: required"))?;
    let activation = match n.activation.as_str() {
        "" | "tanh" => Activation::Tanh,
        "relu" => Activation::Relu,
        other => {
            return Err(invalid(format!(
                "manifest.network.activation: {other:?} is not tanh or relu"
            )));
        }
    };
    let cfg =
        MlpConfig::new(n.sizes.iter().map(|&s| s as usize).collect()).with_activation(activation);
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

pub fn task_record(spec: &pb::TaskSpec) -> ServiceResult<TaskRecord> {
    use pb::observation_selection::Kind;
    let input = match spec.observation.as_ref().and_then(|o| o.kind.as_ref()) {
        None | Some(Kind::Minimal(_)) => InputChoice::Minimal,
        Some(Kind::Full(_)) => InputChoice::Full,
        Some(Kind::Features(f)) => {
            for (i, n) in f.names.iter().enumerate() {
                if !crate::env::FEATURE_NAMES.contains(&n.as_str()) {
                    return Err(invalid(format!(
                        "spec.observation.features.names[{i}]: unknown feature {n:?}; known: {:?}",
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
    let mut options = FirlOptions::default();
    if let Some(fit) = &spec.fit {
        options.weighting = match pb::Loss::try_from(fit.loss) {
            Ok(pb::Loss::Unspecified | pb::Loss::RewardAugmented) => StepWeighting::Reward,
            Ok(pb::Loss::Plain) => StepWeighting::Uniform,
            Ok(pb::Loss::PositiveReward) => StepWeighting::PositiveReward,
            Ok(pb::Loss::ReturnToGo) => StepWeighting::ReturnToGo { gamma: 0.9 },
            Err(_) => {
                return Err(invalid(format!(
                    "spec.fit.loss: unknown value {}",
                    fit.loss
                )));
            }
        };
        if !fit.hidden.is_empty() {
            if fit.hidden.iter().any(|&h| h == 0 || h > 4096) {
                return Err(invalid("spec.fit.hidden: widths must be 1..=4096"));
            }
            options.fit.hidden = fit.hidden.iter().map(|&h| h as usize).collect();
        }
        if fit.learning_rate != 0.0 {
            if !(fit.learning_rate.is_finite() && fit.learning_rate > 0.0) {
                return Err(invalid("spec.fit.learning_rate: must be positive"));
            }
            options.fit.learning_rate = fit.learning_rate;
        }
        if fit.max_epochs != 0 {
            options.fit.max_epochs = fit.max_epochs.min(100_000) as usize;
        }
        options.fit.seed = fit.seed;
    }
    Ok(TaskRecord {
        v: 1,
        name: spec.name.clone(),
        description: spec.description.clone(),
        pool: spec.pool.iter().map(skill_ref).collect(),
        input,
        options,
        auto_refit: spec.auto_refit,
        controller_version: 0,
        created_ms: now_ms(),
        updated_ms: now_ms(),
    })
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
            }),
            auto_refit: t.auto_refit,
        }),
        controller_version: t.controller_version,
        created: timestamp(t.created_ms),
        updated: timestamp(t.updated_ms),
    }
}

/// A MiniGrid observation sent as floats: 147 finite integers in 0..=255.
pub fn raw_obs(field: &str, values: &[f32]) -> ServiceResult<[u8; OBS_LEN]> {
    if values.len() != OBS_LEN {
        return Err(invalid(format!(
            "{field}: {} values, expected {OBS_LEN}",
            values.len()
        )));
    }
    let mut out = [0u8; OBS_LEN];
    for (i, (&v, o)) in values.iter().zip(out.iter_mut()).enumerate() {
        if !v.is_finite() || !(0.0..=255.0).contains(&v) || v.fract() != 0.0 {
            return Err(invalid(format!(
                "{field}[{i}]: {v} is not a MiniGrid value (an integer 0..=255)"
            )));
        }
        *o = v as u8;
    }
    Ok(out)
}

/// One step's observation as clients send it: MiniGrid's 147 image values, followed, for a
/// pool whose skills read the agent's record, by the 24 raw door-memory values and, for
/// unseen-cell skills, the 4 raw unseen-cell counts (`env::memory`).
#[derive(Clone, Debug, PartialEq)]
pub struct ClientObs {
    pub image: [u8; OBS_LEN],
    /// Empty when the client sent the image only.
    pub door_memory: Vec<i32>,
    /// Empty unless the client sent the counts too.
    pub unseen_cells: Vec<i32>,
}

impl ClientObs {
    /// Everything the client sent after the image (0, 24 or 28 values).
    pub fn memory(&self) -> Vec<i32> {
        [self.door_memory.as_slice(), &self.unseen_cells].concat()
    }
}

/// Parses 147 image values, 147 + 24 (image, then door memory: per colour known and open as
/// 0/1, the offsets ahead and right as integers of at most 31 cells) or 147 + 24 + 4 (then
/// the unseen-cell counts, whole numbers of at most 4096).
pub fn client_obs(field: &str, values: &[f32]) -> ServiceResult<ClientObs> {
    let with_memory = OBS_LEN + MEMORY_LEN;
    let with_unseen = with_memory + UNSEEN_LEN;
    if ![OBS_LEN, with_memory, with_unseen].contains(&values.len()) {
        return Err(invalid(format!(
            "{field}: {} values, expected {OBS_LEN} (the MiniGrid image), {with_memory} (the image, then the door memory) or {with_unseen} (then the unseen-cell counts)",
            values.len()
        )));
    }
    let image = raw_obs(field, &values[..OBS_LEN])?;
    let mut door_memory = Vec::with_capacity(MEMORY_LEN);
    let mut unseen_cells = Vec::with_capacity(UNSEEN_LEN);
    for (k, &v) in values.iter().enumerate().skip(OBS_LEN) {
        let whole = v.is_finite() && v.fract() == 0.0;
        if k >= with_memory {
            if !(whole && (0.0..=4096.0).contains(&v)) {
                return Err(invalid(format!(
                    "{field}[{k}]: {v} is not an unseen-cell count (a whole number from 0 to 4096)"
                )));
            }
            unseen_cells.push(v as i32);
            continue;
        }
        let flag = (k - OBS_LEN) % MEMORY_PER_COLOR < 2;
        let ok = whole
            && if flag {
                v == 0.0 || v == 1.0
            } else {
                v.abs() <= 31.0
            };
        if !ok {
            return Err(invalid(format!(
                "{field}[{k}]: {v} is not a door-memory value ({})",
                if flag {
                    "known and open are 0 or 1"
                } else {
                    "offsets are integers of at most 31 cells"
                }
            )));
        }
        door_memory.push(v as i32);
    }
    Ok(ClientObs {
        image,
        door_memory,
        unseen_cells,
    })
}

pub fn finite(field: &str, values: &[f32]) -> ServiceResult<()> {
    match values.iter().position(|v| !v.is_finite()) {
        Some(i) => Err(invalid(format!(
            "{field}[{i}]: {} is not finite",
            values[i]
        ))),
        None => Ok(()),
    }
}

pub fn demo_step(i: usize, s: &pb::DemoStep) -> ServiceResult<DemoStep> {
    let obs = client_obs(&format!("steps[{i}].observation"), &s.observation)?;
    finite(&format!("steps[{i}].minimal"), &s.minimal)?;
    finite(&format!("steps[{i}].features"), &s.features)?;
    if !s.reward.is_finite() {
        return Err(invalid(format!(
            "steps[{i}].reward: {} is not finite",
            s.reward
        )));
    }
    if !s.continuous_action.is_empty() {
        return Err(invalid(format!(
            "steps[{i}].continuous_action: the built-in pool is discrete"
        )));
    }
    let action = u8::try_from(s.action)
        .map_err(|_| invalid(format!("steps[{i}].action: {} is out of range", s.action)))?;
    Ok(DemoStep {
        obs: obs.image.to_vec(),
        minimal_obs: s.minimal.clone(),
        features: s.features.clone(),
        action,
        reward: s.reward,
        door_memory: obs.door_memory,
        unseen_cells: obs.unseen_cells,
    })
}

pub fn pb_demo_step(s: &DemoStep) -> pb::DemoStep {
    pb::DemoStep {
        observation: s
            .obs
            .iter()
            .map(|&v| f32::from(v))
            .chain(s.door_memory.iter().map(|&v| v as f32))
            // The counts follow the door memory on the wire, so they travel only with it.
            .chain(
                (s.door_memory.len() == MEMORY_LEN)
                    .then_some(&s.unseen_cells)
                    .into_iter()
                    .flatten()
                    .map(|&v| v as f32),
            )
            .collect(),
        minimal: s.minimal_obs.clone(),
        features: s.features.clone(),
        action: u32::from(s.action),
        continuous_action: Vec::new(),
        reward: s.reward,
    }
}

pub fn demo(d: &DemoRecord) -> pb::Demonstration {
    pb::Demonstration {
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
    }
}

pub fn controller(c: &ControllerRecord) -> pb::Controller {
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
    }
}

pub fn job_id(field: &str, id: &str) -> ServiceResult<u64> {
    id.parse()
        .map_err(|_| invalid(format!("{field}: {id:?} is not a job id")))
}
