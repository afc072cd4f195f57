//! How a task and its rollout look: the `--json` views and tables of `task show|list` and of
//! the rollout commands, which print the task they changed.

use super::output::{fields_table, or_dash, rows_table, time};
use super::remote::RemoteArgs;
use super::report::report_fields;
use super::task_spec::InputJson;
use super::task_spec::{SkillRefView, TaskSpecView, skill_ref_view};
use crate::api::v1 as pb;
use crate::learn::firl::FitQuality;
use anyhow::Result;
use clap::ValueEnum;
use serde::Serialize;

/// `--json` form of a version's outcomes.
#[derive(Serialize, Debug, Clone, PartialEq)]
pub struct StatsView {
    pub episodes: u64,
    pub successes: u64,
    pub success_rate: f64,
    /// The 95% Wilson interval on the success rate.
    pub success_interval: [f64; 2],
    pub mean_return: f64,
    pub mean_steps: f64,
    pub shadow_steps: u64,
    pub shadow_agreed: u64,
}

impl From<pb::EpisodeStats> for StatsView {
    fn from(s: pb::EpisodeStats) -> StatsView {
        StatsView {
            episodes: s.episodes,
            successes: s.successes,
            success_rate: s.success_rate,
            success_interval: [s.success_low, s.success_high],
            mean_return: s.mean_return,
            mean_steps: s.mean_steps,
            shadow_steps: s.shadow_steps,
            shadow_agreed: s.shadow_agreed,
        }
    }
}

impl StatsView {
    /// One line: "7/10 successes (70.0%, 95% 39.7–89.2%), mean return 0.61, 23.4 steps".
    pub fn text(&self) -> String {
        if self.episodes == 0 {
            return "no episodes reported".into();
        }
        let mut s = format!(
            "{}/{} successes ({:.1}%, 95% {:.1}–{:.1}%), mean return {:.3}, {:.1} steps",
            self.successes,
            self.episodes,
            100.0 * self.success_rate,
            100.0 * self.success_interval[0],
            100.0 * self.success_interval[1],
            self.mean_return,
            self.mean_steps
        );
        if self.shadow_steps > 0 {
            s += &format!(
                "; shadow agreement {}/{} steps",
                self.shadow_agreed, self.shadow_steps
            );
        }
        s
    }
}

/// `--json` form of one rollout decision.
#[derive(Serialize, Debug, Clone, PartialEq)]
pub struct DecisionView {
    pub at: Option<String>,
    pub kind: String,
    pub version: u32,
    pub by: String,
    pub reason: String,
}

impl From<pb::RolloutDecision> for DecisionView {
    fn from(d: pb::RolloutDecision) -> DecisionView {
        DecisionView {
            at: time(d.at.as_ref()),
            kind: d.kind,
            version: d.version,
            by: d.by,
            reason: d.reason,
        }
    }
}

/// `--json` form of a task; `controller` is its current controller (`task show`; null in
/// `task list` and before the first fit).
#[derive(Serialize, Debug)]
pub struct TaskView {
    pub spec: TaskSpecView,
    pub controller_version: u32,
    pub created: Option<String>,
    pub updated: Option<String>,
    pub notices: Vec<String>,
    /// The controller being rolled out beside the live one (0: none).
    pub candidate_version: u32,
    pub rejected_versions: Vec<u32>,
    /// The latest rollout decisions, oldest first.
    pub decisions: Vec<DecisionView>,
    pub controller: Option<ControllerView>,
}

#[derive(Serialize, Debug)]
pub struct ControllerView {
    pub version: u32,
    /// The skill versions it was fitted against.
    pub skills: Vec<SkillRefView>,
    pub features: Vec<String>,
    pub final_loss: f64,
    pub matched_fraction: f64,
    pub epochs: u32,
    pub job_id: String,
    pub created: Option<String>,
    /// The fit report (null for controllers fitted before firl kept reports).
    pub report: Option<FitQuality>,
    /// "live", "candidate", "rejected" or "retired".
    pub role: String,
    pub outcomes: StatsView,
}

impl From<pb::Controller> for ControllerView {
    fn from(c: pb::Controller) -> ControllerView {
        ControllerView {
            version: c.version,
            skills: c.skills.into_iter().map(skill_ref_view).collect(),
            features: c.features,
            final_loss: c.final_loss,
            matched_fraction: c.matched_fraction,
            epochs: c.epochs,
            job_id: c.job_id,
            created: time(c.created.as_ref()),
            report: c.report.map(FitQuality::from),
            role: c.role,
            outcomes: c.outcomes.unwrap_or_default().into(),
        }
    }
}

impl From<pb::Task> for TaskView {
    fn from(t: pb::Task) -> TaskView {
        TaskView {
            spec: t.spec.unwrap_or_default().into(),
            controller_version: t.controller_version,
            created: time(t.created.as_ref()),
            updated: time(t.updated.as_ref()),
            notices: t.notices,
            candidate_version: t.candidate_version,
            rejected_versions: t.rejected_versions,
            decisions: t.decisions.into_iter().map(DecisionView::from).collect(),
            controller: None,
        }
    }
}

pub(super) fn joined<T: ToString>(items: &[T]) -> String {
    items
        .iter()
        .map(ToString::to_string)
        .collect::<Vec<_>>()
        .join(",")
}

fn input_text(i: &InputJson) -> String {
    match i {
        InputJson::Minimal => "minimal".into(),
        InputJson::Full => "full".into(),
        InputJson::Features(names) => format!("features {}", names.join(",")),
        InputJson::Automatic(n) => format!("automatic (at most {n})"),
    }
}

pub(super) fn tasks_table(tasks: &[TaskView]) -> comfy_table::Table {
    let rows = tasks
        .iter()
        .map(|t| {
            vec![
                t.spec.name.clone(),
                joined(&t.spec.pool),
                input_text(&t.spec.input),
                if t.spec.auto_refit { "yes" } else { "no" }.into(),
                t.controller_version.to_string(),
                or_dash(t.updated.clone()),
            ]
        })
        .collect();
    let headers = [
        "name",
        "pool",
        "input",
        "auto-refit",
        "controller",
        "updated",
    ];
    rows_table(&headers, &["controller"], rows)
}

pub(super) fn task_table(t: &TaskView) -> comfy_table::Table {
    let f = &t.spec.fit;
    let mut fields = vec![
        ("name", t.spec.name.clone()),
        ("description", or_dash(Some(t.spec.description.clone()))),
        ("pool", joined(&t.spec.pool)),
        ("input", input_text(&t.spec.input)),
        (
            "fit",
            format!(
                "loss {}, hidden {}, learning rate {}, at most {} epochs, seed {}",
                f.loss
                    .to_possible_value()
                    .map_or("?".into(), |v| v.get_name().to_string()),
                joined(&f.hidden),
                f.learning_rate,
                f.max_epochs,
                f.seed
            ),
        ),
        ("auto-refit", t.spec.auto_refit.to_string()),
        (
            "corrections",
            if t.spec.learn_from_corrections {
                "fits use them"
            } else {
                "kept, not used by fits"
            }
            .into(),
        ),
        ("rollout", rollout_text(&t.spec.rollout)),
        ("controller", t.controller_version.to_string()),
    ];
    if t.candidate_version > 0 {
        fields.push(("candidate", t.candidate_version.to_string()));
    }
    if !t.rejected_versions.is_empty() {
        fields.push(("rejected", joined(&t.rejected_versions)));
    }
    if let Some(c) = &t.controller {
        fields.push((
            "fitted",
            format!(
                "job {}: loss {:.3e}, {:.1}% of steps matched, {} epochs, against {}",
                c.job_id,
                c.final_loss,
                100.0 * c.matched_fraction,
                c.epochs,
                joined(&c.skills)
            ),
        ));
        if let Some(r) = &c.report {
            fields.extend(report_fields(r));
        }
        fields.push(("outcomes", c.outcomes.text()));
    }
    for d in &t.decisions {
        fields.push((
            "decision",
            format!(
                "{} {} controller {} by {}: {}",
                or_dash(d.at.clone()),
                d.kind,
                d.version,
                d.by,
                d.reason
            ),
        ));
    }
    fields.push(("updated", or_dash(t.updated.clone())));
    for n in &t.notices {
        fields.push(("notice", n.clone()));
    }
    fields_table(fields)
}

fn rollout_text(r: &super::task_spec::RolloutJson) -> String {
    use super::task_spec::RolloutModeJson;
    let or = |v: Option<String>| v.unwrap_or_else(|| "default".into());
    match r.mode {
        RolloutModeJson::Immediate => "immediate".into(),
        RolloutModeJson::Shadow => "shadow (an operator promotes)".into(),
        RolloutModeJson::Canary => format!(
            "canary: share {}, at least {} episodes each, budget {}, margin {}",
            or(r.canary_share.map(|v| v.to_string())),
            or(r.min_episodes.map(|v| v.to_string())),
            or(r.max_episodes.map(|v| v.to_string())),
            or(r.margin.map(|v| v.to_string())),
        ),
    }
}

/// Prints a task a rollout command returned.
pub fn show_task(remote: &RemoteArgs, t: pb::Task) -> Result<()> {
    remote.printer().show(&TaskView::from(t), task_table)
}
