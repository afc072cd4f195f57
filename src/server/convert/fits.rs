//! Demonstrations, jobs, fit reports and controllers on the wire.

use super::{episode_stats, pb_skill_ref, timestamp};
use crate::api::v1 as pb;
use crate::learn::firl::quality::{self, FitQuality};
use crate::records::*;
use crate::service::RawStep;
use crate::service::error::{ServiceResult, invalid, shown};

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
