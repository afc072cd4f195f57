//! v1 skill versions and what they carry: the observation spec, the action spec and the
//! network config.

use super::V;
use crate::policy::{self, MlpConfig};
use crate::records as domain;
use serde::{Deserialize, Serialize};
use std::collections::BTreeMap;

/// `versions` tree: one immutable skill version; its weights live in the blob store.
#[derive(Clone, Debug, Serialize, Deserialize)]
pub struct SkillVersion {
    /// 1, or 2 on the versions migration 2 rewrote (the same shape).
    pub v: u32,
    pub name: String,
    pub version: u32,
    pub description: String,
    pub labels: BTreeMap<String, String>,
    pub observation: ObservationSpec,
    pub action: ActionSpec,
    pub network: Network,
    pub weights_sha256: String,
    pub weights_bytes: u64,
    pub deprecated: bool,
    pub created_ms: u64,
    /// Absent in versions stored before breaking changes were recorded.
    #[serde(default)]
    pub breaking: bool,
}

#[derive(Clone, Debug, Serialize, Deserialize)]
pub struct ObservationSpec {
    pub kind: ObservationKind,
    pub shape: Vec<usize>,
    pub scale: Vec<f32>,
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub offset: Vec<f32>,
    /// Added after v1 shipped: absent in versions stored before observation specs had a
    /// clamp bound (and in every version without one), so their bytes are unchanged.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub clip: Option<f32>,
}

/// Stored by name. Versions written before the kind was an enum may hold any name ("custom",
/// an environment's id): those were free-form float vectors, so they read as `box`.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(from = "String", into = "String")]
pub enum ObservationKind {
    Minigrid,
    MinigridDoorMemory,
    MinigridUnseenCells,
    Box,
}

impl ObservationKind {
    const NAMES: [(ObservationKind, &'static str); 4] = [
        (ObservationKind::Minigrid, "minigrid-egocentric"),
        (
            ObservationKind::MinigridDoorMemory,
            "minigrid-egocentric+door-memory",
        ),
        (
            ObservationKind::MinigridUnseenCells,
            "minigrid-egocentric+door-memory+unseen-cells",
        ),
        (ObservationKind::Box, "box"),
    ];
}

impl From<String> for ObservationKind {
    fn from(name: String) -> Self {
        Self::NAMES
            .iter()
            .find(|(_, n)| *n == name)
            .map_or(ObservationKind::Box, |(k, _)| *k)
    }
}

impl From<ObservationKind> for String {
    fn from(kind: ObservationKind) -> Self {
        let (_, name) = ObservationKind::NAMES
            .iter()
            .find(|(k, _)| *k == kind)
            .expect("every kind has a name");
        name.to_string()
    }
}

impl From<ObservationKind> for policy::ObservationKind {
    fn from(k: ObservationKind) -> Self {
        match k {
            ObservationKind::Minigrid => Self::Minigrid,
            ObservationKind::MinigridDoorMemory => Self::MinigridDoorMemory,
            ObservationKind::MinigridUnseenCells => Self::MinigridUnseenCells,
            ObservationKind::Box => Self::Box,
        }
    }
}

impl From<policy::ObservationKind> for ObservationKind {
    fn from(k: policy::ObservationKind) -> Self {
        use policy::ObservationKind as D;
        match k {
            D::Minigrid => Self::Minigrid,
            D::MinigridDoorMemory => Self::MinigridDoorMemory,
            D::MinigridUnseenCells => Self::MinigridUnseenCells,
            D::Box => Self::Box,
        }
    }
}

impl From<ObservationSpec> for policy::ObservationSpec {
    fn from(o: ObservationSpec) -> Self {
        let ObservationSpec {
            kind,
            shape,
            scale,
            offset,
            clip,
        } = o;
        policy::ObservationSpec {
            kind: kind.into(),
            shape,
            scale,
            offset,
            clip,
        }
    }
}

impl From<&policy::ObservationSpec> for ObservationSpec {
    fn from(o: &policy::ObservationSpec) -> Self {
        let policy::ObservationSpec {
            kind,
            shape,
            scale,
            offset,
            clip,
        } = o;
        ObservationSpec {
            kind: (*kind).into(),
            shape: shape.clone(),
            scale: scale.clone(),
            offset: offset.clone(),
            clip: *clip,
        }
    }
}

#[derive(Clone, Debug, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum ActionSpec {
    Discrete {
        n: usize,
    },
    Continuous {
        low: Vec<f32>,
        high: Vec<f32>,
        #[serde(default, skip_serializing_if = "std::ops::Not::not")]
        tanh_squash: bool,
    },
}

impl From<ActionSpec> for policy::ActionSpec {
    fn from(a: ActionSpec) -> Self {
        match a {
            ActionSpec::Discrete { n } => Self::Discrete { n },
            ActionSpec::Continuous {
                low,
                high,
                tanh_squash,
            } => Self::Continuous {
                low,
                high,
                tanh_squash,
            },
        }
    }
}

impl From<&policy::ActionSpec> for ActionSpec {
    fn from(a: &policy::ActionSpec) -> Self {
        match a {
            policy::ActionSpec::Discrete { n } => Self::Discrete { n: *n },
            policy::ActionSpec::Continuous {
                low,
                high,
                tanh_squash,
            } => Self::Continuous {
                low: low.clone(),
                high: high.clone(),
                tanh_squash: *tanh_squash,
            },
        }
    }
}

/// A skill network's config (what burn's `MlpConfig` serialised: both fields required).
#[derive(Clone, Debug, Serialize, Deserialize)]
pub struct Network {
    pub sizes: Vec<usize>,
    pub activation: Activation,
}

#[derive(Clone, Copy, Debug, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Activation {
    Tanh,
    Relu,
}

impl From<Network> for MlpConfig {
    fn from(n: Network) -> Self {
        let Network { sizes, activation } = n;
        MlpConfig {
            sizes,
            activation: match activation {
                Activation::Tanh => policy::Activation::Tanh,
                Activation::Relu => policy::Activation::Relu,
            },
        }
    }
}

impl From<&MlpConfig> for Network {
    fn from(c: &MlpConfig) -> Self {
        let MlpConfig { sizes, activation } = c;
        Network {
            sizes: sizes.clone(),
            activation: match activation {
                policy::Activation::Tanh => Activation::Tanh,
                policy::Activation::Relu => Activation::Relu,
            },
        }
    }
}

impl From<SkillVersion> for domain::SkillVersionRecord {
    fn from(s: SkillVersion) -> Self {
        let SkillVersion {
            v: _,
            name,
            version,
            description,
            labels,
            observation,
            action,
            network,
            weights_sha256,
            weights_bytes,
            deprecated,
            created_ms,
            breaking,
        } = s;
        domain::SkillVersionRecord {
            name,
            version,
            description,
            labels,
            observation: observation.into(),
            action: action.into(),
            network: network.into(),
            weights_sha256,
            weights_bytes,
            deprecated,
            created_ms,
            breaking,
        }
    }
}

impl From<&domain::SkillVersionRecord> for SkillVersion {
    fn from(s: &domain::SkillVersionRecord) -> Self {
        let domain::SkillVersionRecord {
            name,
            version,
            description,
            labels,
            observation,
            action,
            network,
            weights_sha256,
            weights_bytes,
            deprecated,
            created_ms,
            breaking,
        } = s;
        SkillVersion {
            v: V,
            name: name.clone(),
            version: *version,
            description: description.clone(),
            labels: labels.clone(),
            observation: observation.into(),
            action: action.into(),
            network: network.into(),
            weights_sha256: weights_sha256.clone(),
            weights_bytes: *weights_bytes,
            deprecated: *deprecated,
            created_ms: *created_ms,
            breaking: *breaking,
        }
    }
}
