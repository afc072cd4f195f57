//! v1 of what safe promotion stores: a task's rollout policy and state (added to v1 tasks
//! after v1 shipped, written only when not the defaults, so earlier tasks keep their bytes),
//! and the `outcomes` tree's per-version episode counts.

use super::V;
use crate::records as domain;
use crate::records::outcomes as domain_outcomes;
use crate::records::rollout as domain_rollout;
use serde::{Deserialize, Serialize};

#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Mode {
    Immediate,
    Canary,
    Shadow,
}

#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default)]
pub struct Rollout {
    pub mode: Mode,
    pub canary_share: f64,
    pub min_episodes: u32,
    pub max_episodes: u32,
    pub margin: f64,
}

/// Frozen v1 defaults (later defaults of the service do not reinterpret stored tasks).
impl Default for Rollout {
    fn default() -> Self {
        Rollout {
            mode: Mode::Immediate,
            canary_share: 0.1,
            min_episodes: 30,
            max_episodes: 1000,
            margin: 0.05,
        }
    }
}

impl Rollout {
    pub fn is_default(&self) -> bool {
        *self == Rollout::default()
    }
}

#[derive(Clone, Copy, Debug, Default, PartialEq, Serialize, Deserialize)]
#[serde(default)]
pub struct Counts {
    pub episodes: u64,
    pub successes: u64,
    pub return_sum: f64,
    pub steps_sum: u64,
    pub shadow_steps: u64,
    pub shadow_agreed: u64,
}

#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Decision {
    pub at_ms: u64,
    /// "candidate", "promoted", "rolled_back" or "superseded".
    pub kind: String,
    pub version: u32,
    pub by: String,
    pub reason: String,
}

#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
#[serde(default)]
pub struct RolloutState {
    pub candidate: u32,
    pub rejected: Vec<u32>,
    pub baseline: Counts,
    pub decisions: Vec<Decision>,
}

impl RolloutState {
    pub fn is_empty(&self) -> bool {
        *self == RolloutState::default()
    }
}

/// `outcomes` tree: one controller version's episode outcomes.
#[derive(Clone, Debug, Serialize, Deserialize)]
pub struct Outcome {
    pub v: u32,
    pub task: String,
    pub version: u32,
    pub counts: Counts,
}

impl From<Counts> for domain_outcomes::OutcomeCounts {
    fn from(c: Counts) -> Self {
        let Counts {
            episodes,
            successes,
            return_sum,
            steps_sum,
            shadow_steps,
            shadow_agreed,
        } = c;
        domain_outcomes::OutcomeCounts {
            episodes,
            successes,
            return_sum,
            steps_sum,
            shadow_steps,
            shadow_agreed,
        }
    }
}

impl From<&domain_outcomes::OutcomeCounts> for Counts {
    fn from(c: &domain_outcomes::OutcomeCounts) -> Self {
        let domain_outcomes::OutcomeCounts {
            episodes,
            successes,
            return_sum,
            steps_sum,
            shadow_steps,
            shadow_agreed,
        } = *c;
        Counts {
            episodes,
            successes,
            return_sum,
            steps_sum,
            shadow_steps,
            shadow_agreed,
        }
    }
}

impl From<Outcome> for domain::OutcomeRecord {
    fn from(o: Outcome) -> Self {
        let Outcome {
            v: _,
            task,
            version,
            counts,
        } = o;
        domain::OutcomeRecord {
            task,
            version,
            counts: counts.into(),
        }
    }
}

impl From<&domain::OutcomeRecord> for Outcome {
    fn from(o: &domain::OutcomeRecord) -> Self {
        Outcome {
            v: V,
            task: o.task.clone(),
            version: o.version,
            counts: (&o.counts).into(),
        }
    }
}

impl From<Rollout> for domain_rollout::RolloutPolicy {
    fn from(r: Rollout) -> Self {
        use domain_rollout::RolloutMode as M;
        let Rollout {
            mode,
            canary_share,
            min_episodes,
            max_episodes,
            margin,
        } = r;
        domain_rollout::RolloutPolicy {
            mode: match mode {
                Mode::Immediate => M::Immediate,
                Mode::Canary => M::Canary,
                Mode::Shadow => M::Shadow,
            },
            canary_share,
            min_episodes,
            max_episodes,
            margin,
        }
    }
}

impl From<&domain_rollout::RolloutPolicy> for Rollout {
    fn from(r: &domain_rollout::RolloutPolicy) -> Self {
        use domain_rollout::RolloutMode as M;
        let domain_rollout::RolloutPolicy {
            mode,
            canary_share,
            min_episodes,
            max_episodes,
            margin,
        } = r;
        Rollout {
            mode: match mode {
                M::Immediate => Mode::Immediate,
                M::Canary => Mode::Canary,
                M::Shadow => Mode::Shadow,
            },
            canary_share: *canary_share,
            min_episodes: *min_episodes,
            max_episodes: *max_episodes,
            margin: *margin,
        }
    }
}

fn kind_from_stored(kind: &str) -> Result<domain_rollout::DecisionKind, String> {
    use domain_rollout::DecisionKind as K;
    [K::Candidate, K::Promoted, K::RolledBack, K::Superseded]
        .into_iter()
        .find(|k| k.name() == kind)
        .ok_or_else(|| format!("rollout decision kind {kind:?} is not one firl writes"))
}

impl TryFrom<RolloutState> for domain_rollout::RolloutState {
    type Error = String;
    fn try_from(s: RolloutState) -> Result<Self, String> {
        let RolloutState {
            candidate,
            rejected,
            baseline,
            decisions,
        } = s;
        Ok(domain_rollout::RolloutState {
            candidate,
            rejected,
            baseline: baseline.into(),
            decisions: decisions
                .into_iter()
                .map(|d| {
                    let Decision {
                        at_ms,
                        kind,
                        version,
                        by,
                        reason,
                    } = d;
                    Ok(domain_rollout::RolloutDecision {
                        at_ms,
                        kind: kind_from_stored(&kind)?,
                        version,
                        by,
                        reason,
                    })
                })
                .collect::<Result<_, String>>()?,
        })
    }
}

impl From<&domain_rollout::RolloutState> for RolloutState {
    fn from(s: &domain_rollout::RolloutState) -> Self {
        let domain_rollout::RolloutState {
            candidate,
            rejected,
            baseline,
            decisions,
        } = s;
        RolloutState {
            candidate: *candidate,
            rejected: rejected.clone(),
            baseline: baseline.into(),
            decisions: decisions
                .iter()
                .map(|d| Decision {
                    at_ms: d.at_ms,
                    kind: d.kind.name().into(),
                    version: d.version,
                    by: d.by.clone(),
                    reason: d.reason.clone(),
                })
                .collect(),
        }
    }
}
