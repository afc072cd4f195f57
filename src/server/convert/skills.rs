//! Skills on the wire: versions, observation and action specs, networks, references.

use super::timestamp;
use crate::api::v1 as pb;
use crate::env::OBS_MAX;
use crate::policy::sb3::Sb3Policy;
use crate::policy::{
    ActionSpec, Activation, LayerWeights, MlpConfig, ObservationKind, ObservationSpec,
};
use crate::records::*;
use crate::service::error::{ServiceError, ServiceResult, invalid, shown};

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
