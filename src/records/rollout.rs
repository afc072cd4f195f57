//! A task's rollout as the library keeps it: its policy, where its versions stand and the
//! decisions made (the rule that makes them: `crate::service::rollout`).

use super::outcomes::OutcomeCounts;

#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub enum RolloutMode {
    #[default]
    Immediate,
    Canary,
    Shadow,
}

impl RolloutMode {
    pub fn name(self) -> &'static str {
        match self {
            RolloutMode::Immediate => "immediate",
            RolloutMode::Canary => "canary",
            RolloutMode::Shadow => "shadow",
        }
    }
}

/// A task's rollout policy.
#[derive(Clone, Debug, PartialEq)]
pub struct RolloutPolicy {
    pub mode: RolloutMode,
    /// Canary: the share of new episodes that go to the candidate, in (0, 1].
    pub canary_share: f64,
    /// Canary: episodes the candidate and the live version each need before the rule looks.
    pub min_episodes: u32,
    /// Canary: the candidate's episode budget; still undecided there, it is rolled back.
    pub max_episodes: u32,
    /// Canary: how much lower the candidate's success rate may be and still count as not
    /// worse (a non-inferiority margin, in success-rate points: 0.05 is 5 points).
    pub margin: f64,
}

impl Default for RolloutPolicy {
    fn default() -> Self {
        RolloutPolicy {
            mode: RolloutMode::Immediate,
            canary_share: 0.1,
            min_episodes: 30,
            max_episodes: 1000,
            margin: 0.05,
        }
    }
}

/// What a decision did.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum DecisionKind {
    /// A fitted version became the candidate.
    Candidate,
    /// A version became live.
    Promoted,
    /// The candidate (or a live version an operator rolled back) was rejected.
    RolledBack,
    /// A candidate was replaced by a newer fit before it was decided.
    Superseded,
}

impl DecisionKind {
    pub fn name(self) -> &'static str {
        match self {
            DecisionKind::Candidate => "candidate",
            DecisionKind::Promoted => "promoted",
            DecisionKind::RolledBack => "rolled_back",
            DecisionKind::Superseded => "superseded",
        }
    }
}

/// One rollout decision, with who made it and its figures.
#[derive(Clone, Debug, PartialEq)]
pub struct RolloutDecision {
    pub at_ms: u64,
    pub kind: DecisionKind,
    pub version: u32,
    /// "rule", "operator" or "fit".
    pub by: String,
    pub reason: String,
}

/// Where a task's versions stand in its rollout.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct RolloutState {
    /// The candidate version (0: none).
    pub candidate: u32,
    pub rejected: Vec<u32>,
    /// The live version's counts when the candidate arrived: the rule compares what both
    /// got since then.
    pub baseline: OutcomeCounts,
    /// Latest last, at most [`MAX_DECISIONS`].
    pub decisions: Vec<RolloutDecision>,
}
