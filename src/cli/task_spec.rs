//! The JSON task spec file that `firl task create --spec` reads and `firl task show --json`
//! prints (its `spec` field), with its pool entries `NAME` / `NAME@N`, and its conversions to
//! and from the wire's `TaskSpec`.

use crate::api::v1 as pb;
use clap::ValueEnum;
use serde::{Deserialize, Serialize};

/// A pool entry: `version` 0 follows the latest version.
#[derive(Serialize, Deserialize, Clone, Debug, PartialEq)]
#[serde(deny_unknown_fields)]
pub struct SkillRefView {
    pub name: String,
    #[serde(default)]
    pub version: u32,
}

impl std::fmt::Display for SkillRefView {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self.version {
            0 => write!(f, "{}", self.name),
            v => write!(f, "{}@{v}", self.name),
        }
    }
}

/// `NAME` (follow the latest version) or `NAME@N` (pin version N ≥ 1).
pub fn parse_skill_ref(s: &str) -> Result<SkillRefView, String> {
    let (name, version) = match s.split_once('@') {
        None => (s, 0),
        Some((name, v)) => match v.parse::<u32>() {
            Ok(n) if n > 0 => (name, n),
            _ => {
                return Err(format!(
                    "{s:?}: expected NAME or NAME@VERSION (VERSION ≥ 1)"
                ));
            }
        },
    };
    if name.is_empty() {
        return Err(format!("{s:?}: no skill name"));
    }
    Ok(SkillRefView {
        name: name.into(),
        version,
    })
}

/// A pool entry in a spec file: `"open-red"`, `"open-red@2"` or `{"name": …, "version": …}`.
#[derive(Deserialize)]
#[serde(untagged)]
enum PoolEntry {
    Text(String),
    Ref(SkillRefView),
}

fn pool_entries<'de, D: serde::Deserializer<'de>>(d: D) -> Result<Vec<SkillRefView>, D::Error> {
    Vec::<PoolEntry>::deserialize(d)?
        .into_iter()
        .map(|e| match e {
            PoolEntry::Text(s) => parse_skill_ref(&s).map_err(serde::de::Error::custom),
            PoolEntry::Ref(r) => Ok(r),
        })
        .collect()
}

/// The task spec file and the `spec` of `task show --json`.
#[derive(Serialize, Deserialize, Clone, Debug, PartialEq)]
#[serde(deny_unknown_fields)]
pub struct TaskSpecView {
    pub name: String,
    #[serde(default)]
    pub description: String,
    #[serde(deserialize_with = "pool_entries")]
    pub pool: Vec<SkillRefView>,
    #[serde(default)]
    pub input: InputJson,
    #[serde(default)]
    pub fit: FitJson,
    #[serde(default)]
    pub auto_refit: bool,
    #[serde(default)]
    pub rollout: RolloutJson,
    #[serde(default)]
    pub learn_from_corrections: bool,
}

/// How new controller versions go live; absent fields: the server's defaults.
#[derive(Serialize, Deserialize, Clone, Debug, PartialEq, Default)]
#[serde(deny_unknown_fields, default)]
pub struct RolloutJson {
    pub mode: RolloutModeJson,
    pub canary_share: Option<f64>,
    pub min_episodes: Option<u32>,
    pub max_episodes: Option<u32>,
    pub margin: Option<f64>,
}

#[derive(Serialize, Deserialize, ValueEnum, Clone, Copy, Debug, PartialEq, Default)]
#[serde(rename_all = "kebab-case")]
pub enum RolloutModeJson {
    /// Every fitted controller that passes the gate goes live at once.
    #[default]
    Immediate,
    /// A share of new episodes acts with the candidate; the canary rule promotes or rolls it
    /// back from reported outcomes.
    Canary,
    /// The candidate decides beside the live version on live steps; an operator promotes it.
    Shadow,
}

impl From<&RolloutJson> for pb::RolloutPolicy {
    fn from(r: &RolloutJson) -> pb::RolloutPolicy {
        pb::RolloutPolicy {
            mode: match r.mode {
                RolloutModeJson::Immediate => pb::RolloutMode::Immediate,
                RolloutModeJson::Canary => pb::RolloutMode::Canary,
                RolloutModeJson::Shadow => pb::RolloutMode::Shadow,
            } as i32,
            canary_share: r.canary_share,
            min_episodes: r.min_episodes,
            max_episodes: r.max_episodes,
            margin: r.margin,
        }
    }
}

impl From<pb::RolloutPolicy> for RolloutJson {
    fn from(r: pb::RolloutPolicy) -> RolloutJson {
        RolloutJson {
            mode: match pb::RolloutMode::try_from(r.mode) {
                Ok(pb::RolloutMode::Canary) => RolloutModeJson::Canary,
                Ok(pb::RolloutMode::Shadow) => RolloutModeJson::Shadow,
                _ => RolloutModeJson::Immediate,
            },
            canary_share: r.canary_share,
            min_episodes: r.min_episodes,
            max_episodes: r.max_episodes,
            margin: r.margin,
        }
    }
}

/// `"minimal"`, `"full"`, `{"features": [names]}` or `{"automatic": max_features}`.
#[derive(Serialize, Deserialize, Clone, Debug, PartialEq, Default)]
#[serde(rename_all = "snake_case")]
pub enum InputJson {
    #[default]
    Minimal,
    Full,
    Features(Vec<String>),
    Automatic(u32),
}

/// Fit options; 0 (or absent) means the server's default.
#[derive(Serialize, Deserialize, Clone, Debug, PartialEq, Default)]
#[serde(deny_unknown_fields, default)]
pub struct FitJson {
    pub loss: LossJson,
    pub hidden: Vec<u32>,
    pub learning_rate: f64,
    pub max_epochs: u32,
    pub seed: u64,
    pub action_epsilon: f32,
    pub action_match: MatchJson,
    pub gate: GateJson,
}

/// The quality gate's thresholds; absent: the server's defaults.
#[derive(Serialize, Deserialize, Clone, Debug, PartialEq, Default)]
#[serde(deny_unknown_fields, default)]
pub struct GateJson {
    pub min_stage_evidence: Option<f64>,
    pub min_coverage: Option<f64>,
    pub min_decisive_agreement: Option<f64>,
    pub min_agreement: Option<f64>,
}

#[derive(Serialize, Deserialize, ValueEnum, Clone, Copy, Debug, PartialEq, Default)]
#[serde(rename_all = "kebab-case")]
pub enum LossJson {
    /// L: every step weighs 1.
    Plain,
    /// L': each step weighs its reward (the paper's reward-augmented loss).
    #[default]
    Reward,
    /// max(r, 0) per step.
    PositiveReward,
    /// Discounted return to go (γ 0.9) per step.
    ReturnToGo,
}

#[derive(Serialize, Deserialize, ValueEnum, Clone, Copy, Debug, PartialEq, Default)]
#[serde(rename_all = "kebab-case")]
pub enum MatchJson {
    /// Graded with the automatic ε, threshold with an explicit one.
    #[default]
    Automatic,
    Threshold,
    Graded,
}

impl From<&FitJson> for pb::FitConfig {
    fn from(f: &FitJson) -> pb::FitConfig {
        pb::FitConfig {
            loss: match f.loss {
                LossJson::Plain => pb::Loss::Plain,
                LossJson::Reward => pb::Loss::RewardAugmented,
                LossJson::PositiveReward => pb::Loss::PositiveReward,
                LossJson::ReturnToGo => pb::Loss::ReturnToGo,
            } as i32,
            hidden: f.hidden.clone(),
            learning_rate: f.learning_rate,
            max_epochs: f.max_epochs,
            seed: f.seed,
            action_epsilon: f.action_epsilon,
            action_match: match f.action_match {
                MatchJson::Automatic => pb::ActionMatch::Unspecified,
                MatchJson::Threshold => pb::ActionMatch::Threshold,
                MatchJson::Graded => pb::ActionMatch::Graded,
            } as i32,
            gate: Some(pb::QualityGate {
                min_stage_evidence: f.gate.min_stage_evidence,
                min_coverage: f.gate.min_coverage,
                min_decisive_agreement: f.gate.min_decisive_agreement,
                min_agreement: f.gate.min_agreement,
            }),
        }
    }
}

impl From<&TaskSpecView> for pb::TaskSpec {
    fn from(s: &TaskSpecView) -> pb::TaskSpec {
        use pb::observation_selection::Kind;
        pb::TaskSpec {
            name: s.name.clone(),
            description: s.description.clone(),
            pool: s
                .pool
                .iter()
                .map(|r| pb::SkillRef {
                    name: r.name.clone(),
                    version: r.version,
                })
                .collect(),
            observation: Some(pb::ObservationSelection {
                kind: Some(match &s.input {
                    InputJson::Minimal => Kind::Minimal(true),
                    InputJson::Full => Kind::Full(true),
                    InputJson::Features(names) => Kind::Features(pb::FeatureNames {
                        names: names.clone(),
                    }),
                    InputJson::Automatic(n) => Kind::AutomaticMaxFeatures(*n),
                }),
            }),
            fit: Some(pb::FitConfig::from(&s.fit)),
            auto_refit: s.auto_refit,
            rollout: Some(pb::RolloutPolicy::from(&s.rollout)),
            learn_from_corrections: s.learn_from_corrections,
        }
    }
}

impl From<pb::TaskSpec> for TaskSpecView {
    fn from(s: pb::TaskSpec) -> TaskSpecView {
        use pb::observation_selection::Kind;
        let pb::TaskSpec {
            name,
            description,
            pool,
            observation,
            fit,
            auto_refit,
            rollout,
            learn_from_corrections,
        } = s;
        let fit = fit.unwrap_or_default();
        TaskSpecView {
            name,
            description,
            pool: pool.into_iter().map(skill_ref_view).collect(),
            input: match observation.and_then(|o| o.kind) {
                None | Some(Kind::Minimal(_)) => InputJson::Minimal,
                Some(Kind::Full(_)) => InputJson::Full,
                Some(Kind::Features(f)) => InputJson::Features(f.names),
                Some(Kind::AutomaticMaxFeatures(n)) => InputJson::Automatic(n),
            },
            fit: FitJson {
                loss: match pb::Loss::try_from(fit.loss) {
                    Ok(pb::Loss::Plain) => LossJson::Plain,
                    Ok(pb::Loss::PositiveReward) => LossJson::PositiveReward,
                    Ok(pb::Loss::ReturnToGo) => LossJson::ReturnToGo,
                    _ => LossJson::Reward,
                },
                hidden: fit.hidden,
                learning_rate: fit.learning_rate,
                max_epochs: fit.max_epochs,
                seed: fit.seed,
                action_epsilon: fit.action_epsilon,
                action_match: match pb::ActionMatch::try_from(fit.action_match) {
                    Ok(pb::ActionMatch::Graded) => MatchJson::Graded,
                    Ok(pb::ActionMatch::Threshold) => MatchJson::Threshold,
                    _ => MatchJson::Automatic,
                },
                gate: fit
                    .gate
                    .map(|g| GateJson {
                        min_stage_evidence: g.min_stage_evidence,
                        min_coverage: g.min_coverage,
                        min_decisive_agreement: g.min_decisive_agreement,
                        min_agreement: g.min_agreement,
                    })
                    .unwrap_or_default(),
            },
            auto_refit,
            rollout: rollout.map(RolloutJson::from).unwrap_or_default(),
            learn_from_corrections,
        }
    }
}

pub fn skill_ref_view(r: pb::SkillRef) -> SkillRefView {
    SkillRefView {
        name: r.name,
        version: r.version,
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn skill_refs_read_names_and_pins() {
        assert_eq!(parse_skill_ref("open-red").unwrap().version, 0);
        assert_eq!(parse_skill_ref("open-red@3").unwrap().version, 3);
        for bad in ["open-red@0", "open-red@", "@2", "open-red@x"] {
            assert!(parse_skill_ref(bad).is_err(), "{bad}");
        }
    }

    #[test]
    fn a_spec_file_round_trips_through_the_wire_form() {
        let text = r#"{"name": "doors", "pool": ["open-red", "open-blue@2", {"name": "open-yellow"}],
            "input": {"features": ["door_open.red"]}, "fit": {"loss": "plain", "max_epochs": 300},
            "auto_refit": true, "rollout": {"mode": "canary", "min_episodes": 20}}"#;
        let spec: TaskSpecView = serde_json::from_str(text).unwrap();
        assert_eq!(spec.pool[1], parse_skill_ref("open-blue@2").unwrap());
        let back = TaskSpecView::from(pb::TaskSpec::from(&spec));
        assert_eq!(back, spec);
        let printed = serde_json::to_string(&spec).unwrap();
        assert_eq!(
            serde_json::from_str::<TaskSpecView>(&printed).unwrap(),
            spec
        );
        let err = serde_json::from_str::<TaskSpecView>(r#"{"name": "x", "pool": [], "fitt": {}}"#)
            .unwrap_err();
        assert!(err.to_string().contains("fitt"), "{err}");
    }
}
