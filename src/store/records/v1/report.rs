//! Fit reports as controllers and jobs store them: an optional field added to v1 after it
//! shipped (absent in records written before, and then not written, so those records keep
//! their bytes). Frozen like the rest of v1: a change to `learn::firl::quality` does not
//! reinterpret stored reports.

use crate::learn::firl::quality as domain;
use serde::{Deserialize, Serialize};

#[derive(Clone, Debug, Serialize, Deserialize)]
pub struct Report {
    pub indicator: String,
    pub epsilon: f32,
    pub epsilon_rule: String,
    pub overall: DemoQuality,
    pub demos: Vec<DemoQuality>,
    pub stages: Vec<StageQuality>,
    pub stages_total: u32,
    pub unmatched_runs: Vec<UnmatchedRun>,
    pub unmatched_runs_total: u32,
    pub decisive_misses: Vec<UnmatchedRun>,
    pub leave_one_out_agreement: Option<f64>,
    pub gate: GateVerdict,
}

#[derive(Clone, Debug, Serialize, Deserialize)]
pub struct DemoQuality {
    pub demo_id: u64,
    pub steps: u32,
    pub covered: u32,
    pub ambiguous: u32,
    pub agreement: f64,
    pub decisive_agreement: f64,
    pub leave_one_out_agreement: Option<f64>,
}

#[derive(Clone, Debug, Serialize, Deserialize)]
pub struct StageQuality {
    pub demo_id: u64,
    pub first_step: u32,
    pub last_step: u32,
    pub best_skill: String,
    pub evidence: f64,
    pub matched: f64,
}

#[derive(Clone, Debug, Serialize, Deserialize)]
pub struct UnmatchedRun {
    pub demo_id: u64,
    pub first_step: u32,
    pub last_step: u32,
    pub action: String,
    pub nearest_skill: String,
    pub distance: f32,
}

#[derive(Clone, Debug, Serialize, Deserialize)]
pub struct GateVerdict {
    pub passed: bool,
    pub forced: bool,
    pub reasons: Vec<String>,
}

impl From<Report> for domain::FitQuality {
    fn from(r: Report) -> Self {
        let Report {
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
        let GateVerdict {
            passed,
            forced,
            reasons,
        } = gate;
        domain::FitQuality {
            indicator,
            epsilon,
            epsilon_rule,
            overall: overall.into(),
            demos: demos.into_iter().map(Into::into).collect(),
            stages: stages.into_iter().map(Into::into).collect(),
            stages_total,
            unmatched_runs: unmatched_runs.into_iter().map(Into::into).collect(),
            unmatched_runs_total,
            decisive_misses: decisive_misses.into_iter().map(Into::into).collect(),
            leave_one_out_agreement,
            gate: domain::GateVerdict {
                passed,
                forced,
                reasons,
            },
        }
    }
}

impl From<&domain::FitQuality> for Report {
    fn from(r: &domain::FitQuality) -> Self {
        let domain::FitQuality {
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
        let domain::GateVerdict {
            passed,
            forced,
            reasons,
        } = gate;
        Report {
            indicator: indicator.clone(),
            epsilon: *epsilon,
            epsilon_rule: epsilon_rule.clone(),
            overall: overall.into(),
            demos: demos.iter().map(Into::into).collect(),
            stages: stages.iter().map(Into::into).collect(),
            stages_total: *stages_total,
            unmatched_runs: unmatched_runs.iter().map(Into::into).collect(),
            unmatched_runs_total: *unmatched_runs_total,
            decisive_misses: decisive_misses.iter().map(Into::into).collect(),
            leave_one_out_agreement: *leave_one_out_agreement,
            gate: GateVerdict {
                passed: *passed,
                forced: *forced,
                reasons: reasons.clone(),
            },
        }
    }
}

impl From<DemoQuality> for domain::DemoQuality {
    fn from(d: DemoQuality) -> Self {
        let DemoQuality {
            demo_id,
            steps,
            covered,
            ambiguous,
            agreement,
            decisive_agreement,
            leave_one_out_agreement,
        } = d;
        domain::DemoQuality {
            demo_id,
            steps,
            covered,
            ambiguous,
            agreement,
            decisive_agreement,
            leave_one_out_agreement,
        }
    }
}

impl From<&domain::DemoQuality> for DemoQuality {
    fn from(d: &domain::DemoQuality) -> Self {
        let domain::DemoQuality {
            demo_id,
            steps,
            covered,
            ambiguous,
            agreement,
            decisive_agreement,
            leave_one_out_agreement,
        } = d;
        DemoQuality {
            demo_id: *demo_id,
            steps: *steps,
            covered: *covered,
            ambiguous: *ambiguous,
            agreement: *agreement,
            decisive_agreement: *decisive_agreement,
            leave_one_out_agreement: *leave_one_out_agreement,
        }
    }
}

impl From<StageQuality> for domain::StageQuality {
    fn from(s: StageQuality) -> Self {
        let StageQuality {
            demo_id,
            first_step,
            last_step,
            best_skill,
            evidence,
            matched,
        } = s;
        domain::StageQuality {
            demo_id,
            first_step,
            last_step,
            best_skill,
            evidence,
            matched,
        }
    }
}

impl From<&domain::StageQuality> for StageQuality {
    fn from(s: &domain::StageQuality) -> Self {
        let domain::StageQuality {
            demo_id,
            first_step,
            last_step,
            best_skill,
            evidence,
            matched,
        } = s;
        StageQuality {
            demo_id: *demo_id,
            first_step: *first_step,
            last_step: *last_step,
            best_skill: best_skill.clone(),
            evidence: *evidence,
            matched: *matched,
        }
    }
}

impl From<UnmatchedRun> for domain::UnmatchedRun {
    fn from(r: UnmatchedRun) -> Self {
        let UnmatchedRun {
            demo_id,
            first_step,
            last_step,
            action,
            nearest_skill,
            distance,
        } = r;
        domain::UnmatchedRun {
            demo_id,
            first_step,
            last_step,
            action,
            nearest_skill,
            distance,
        }
    }
}

impl From<&domain::UnmatchedRun> for UnmatchedRun {
    fn from(r: &domain::UnmatchedRun) -> Self {
        let domain::UnmatchedRun {
            demo_id,
            first_step,
            last_step,
            action,
            nearest_skill,
            distance,
        } = r;
        UnmatchedRun {
            demo_id: *demo_id,
            first_step: *first_step,
            last_step: *last_step,
            action: action.clone(),
            nearest_skill: nearest_skill.clone(),
            distance: *distance,
        }
    }
}
