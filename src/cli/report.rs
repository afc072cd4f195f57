//! The fit report as the operator CLI shows it: read from the wire (`pb::FitReport`) into the
//! domain's [`FitQuality`] (its `--json` shape) and drawn as lines for `firl task show` and
//! `firl fit`.

use crate::api::v1 as pb;
use crate::learn::firl::quality::{
    DemoQuality, FitQuality, GateVerdict, StageQuality, UnmatchedRun,
};

fn demo(d: pb::DemoQuality) -> DemoQuality {
    let pb::DemoQuality {
        demo_id,
        steps,
        covered,
        ambiguous,
        agreement,
        decisive_agreement,
        leave_one_out_agreement,
    } = d;
    DemoQuality {
        demo_id,
        steps,
        covered,
        ambiguous,
        agreement,
        decisive_agreement,
        leave_one_out_agreement,
    }
}

impl From<pb::FitReport> for FitQuality {
    fn from(r: pb::FitReport) -> FitQuality {
        let pb::FitReport {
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
        let run = |u: pb::UnmatchedRun| UnmatchedRun {
            demo_id: u.demo_id,
            first_step: u.first_step,
            last_step: u.last_step,
            action: u.action,
            nearest_skill: u.nearest_skill,
            distance: u.distance,
        };
        let gate = gate.unwrap_or_default();
        FitQuality {
            indicator,
            epsilon,
            epsilon_rule,
            overall: demo(overall.unwrap_or_default()),
            demos: demos.into_iter().map(demo).collect(),
            stages: stages
                .into_iter()
                .map(|s| StageQuality {
                    demo_id: s.demo_id,
                    first_step: s.first_step,
                    last_step: s.last_step,
                    best_skill: s.best_skill,
                    evidence: s.evidence,
                    matched: s.matched,
                })
                .collect(),
            stages_total,
            unmatched_runs: unmatched_runs.into_iter().map(run).collect(),
            unmatched_runs_total,
            decisive_misses: decisive_misses.into_iter().map(run).collect(),
            leave_one_out_agreement,
            gate: GateVerdict {
                passed: gate.passed,
                forced: gate.forced,
                reasons: gate.reasons,
            },
        }
    }
}

fn pct(a: u32, b: u32) -> f64 {
    100.0 * f64::from(a) / f64::from(b.max(1))
}

/// `(field, text)` lines of a report for the CLI's field tables.
pub fn report_fields(r: &FitQuality) -> Vec<(&'static str, String)> {
    let o = &r.overall;
    let mut out = vec![
        (
            "gate",
            match (r.gate.passed, r.gate.forced) {
                (true, _) => "passed".to_string(),
                (false, true) => format!("refused, forced live: {}", r.gate.reasons.join("; ")),
                (false, false) => format!("refused: {}", r.gate.reasons.join("; ")),
            },
        ),
        (
            "indicator",
            if r.indicator == "discrete" {
                "discrete (equal actions)".to_string()
            } else {
                format!("{} ε {:.4} ({})", r.indicator, r.epsilon, r.epsilon_rule)
            },
        ),
        (
            "steps",
            format!(
                "{} in {} demonstration(s): {:.1}% covered by some skill, {:.1}% ambiguous; the controller agrees on {:.1}% ({:.1}% of rewarded steps){}",
                o.steps,
                r.demos.len(),
                pct(o.covered, o.steps),
                pct(o.ambiguous, o.steps),
                100.0 * o.agreement,
                100.0 * o.decisive_agreement,
                r.leave_one_out_agreement
                    .map(|l| format!(", {:.1}% leaving each demonstration out", 100.0 * l))
                    .unwrap_or_default()
            ),
        ),
    ];
    if let Some(s) = r
        .stages
        .iter()
        .min_by(|a, b| a.evidence.total_cmp(&b.evidence))
    {
        out.push((
            "worst stage",
            format!(
                "demonstration {} steps {}-{}: best skill {}, evidence {:.2} nats/step, matches {:.0}% ({} stages)",
                s.demo_id,
                s.first_step,
                s.last_step,
                s.best_skill,
                s.evidence,
                100.0 * s.matched,
                r.stages_total
            ),
        ));
    }
    for u in r.unmatched_runs.iter().take(3) {
        out.push((
            "unmatched",
            format!(
                "demonstration {} steps {}-{}, action {}: nearest {} at {:.3}",
                u.demo_id, u.first_step, u.last_step, u.action, u.nearest_skill, u.distance
            ),
        ));
    }
    if r.unmatched_runs_total as usize > r.unmatched_runs.len().min(3) {
        out.push((
            "unmatched",
            format!("{} runs in all (--json lists them)", r.unmatched_runs_total),
        ));
    }
    out
}
