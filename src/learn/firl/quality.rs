//! The fit report: how well the pool and the fitted controller explain the demonstrations,
//! per demonstration, per stage and overall, and the quality gate that refuses a fit whose
//! report says its controller cannot be trusted.
//!
//! A demonstration's *decisive* steps are those whose reward stands out: above the median
//! reward of its demonstration (with sparse rewards, the rewarded steps; with a constant
//! reward every step, none; with a step cost and a bonus, the bonuses). A *stage* is a run of
//! steps that ends at a decisive step or at the demonstration's end: in the door tasks, the
//! walk to one door and its toggle, i.e. one value of the door flags the controller reads.
//! A good pool has, for every stage, one skill that explains the stage's actions: its *stage
//! evidence* is the mean per-step log-likelihood ratio of the demonstrated actions under that
//! skill ([`super::evidence`]), and the controller runs a skill that takes the decisive
//! action. Argmax agreement alone does not separate a complete pool from one missing a
//! stage's skill (a demonstrator often takes another of several equally short paths; a wrong
//! skill may walk the same corridor): in `firl gate-check` the decisive-step check refuses
//! every pool with a gap, and the evidence check names the stages the skills contradict.

use super::evidence::{PoolEvidence, RuleSource};
use super::matching::MatchTable;
use crate::policy::action::SkillAction;
use serde::{Deserialize, Serialize};

/// Most unmatched runs a report keeps (the longest first); `unmatched_runs_total` counts all.
pub const MAX_REPORTED_RUNS: usize = 16;
/// Most stages a report keeps (the weakest, in order); `stages_total` counts all. A stored
/// report stays small whatever the demonstrations' rewards (a bonus every other step makes
/// a stage of every two steps).
pub const MAX_REPORTED_STAGES: usize = 64;

/// The fit report of one controller version.
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct FitQuality {
    /// `discrete`, `threshold` or `graded`.
    pub indicator: String,
    /// ε of the continuous indicator (range units; 0 for discrete actions).
    pub epsilon: f32,
    /// How the indicator and ε were chosen: `discrete`, `explicit`, or `automatic` with the
    /// estimated spread (see `learn::firl::evidence`).
    pub epsilon_rule: String,
    pub overall: DemoQuality,
    pub demos: Vec<DemoQuality>,
    /// The stages of the demonstrations, in order: all of them, or the
    /// [`MAX_REPORTED_STAGES`] with the least evidence.
    pub stages: Vec<StageQuality>,
    pub stages_total: u32,
    /// Runs of consecutive steps no skill matches, longest first (at most
    /// [`MAX_REPORTED_RUNS`]).
    pub unmatched_runs: Vec<UnmatchedRun>,
    pub unmatched_runs_total: u32,
    /// Decisive steps the fitted controller's skill does not match (at most
    /// [`MAX_REPORTED_RUNS`], in order; each a run of one step), with the skill nearest the
    /// demonstrated action there.
    pub decisive_misses: Vec<UnmatchedRun>,
    /// With two or more demonstrations: the agreement on each demonstration of a controller
    /// fitted without it (and without the rest of its fold beyond
    /// [`super::agent::MAX_HELD_OUT_FOLDS`] demonstrations), over all their steps (None with
    /// one demonstration).
    pub leave_one_out_agreement: Option<f64>,
    pub gate: GateVerdict,
}

/// Step counts and agreement of one demonstration (or of all: `demo_id` 0).
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct DemoQuality {
    pub demo_id: u64,
    pub steps: u32,
    /// Steps some skill matches under the indicator.
    pub covered: u32,
    /// Steps more than one skill matches (the step alone does not say which skill to run).
    pub ambiguous: u32,
    /// Fraction of steps where the fitted controller's skill matches the demonstrator.
    pub agreement: f64,
    /// Fraction of decisive steps (module docs) where it does.
    pub decisive_agreement: f64,
    /// The agreement on this demonstration of a controller fitted without it (and without
    /// the rest of its fold beyond [`super::agent::MAX_HELD_OUT_FOLDS`] demonstrations).
    pub leave_one_out_agreement: Option<f64>,
}

#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct StageQuality {
    pub demo_id: u64,
    /// First and last step (indices within the demonstration, inclusive).
    pub first_step: u32,
    pub last_step: u32,
    /// The skill that explains the stage best and its stage evidence (nats per step).
    pub best_skill: String,
    pub evidence: f64,
    /// Fraction of the stage's steps the best skill matches.
    pub matched: f64,
}

#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct UnmatchedRun {
    pub demo_id: u64,
    pub first_step: u32,
    pub last_step: u32,
    /// The demonstrated action on the run's first step (`3`, or `[0.5, -1, 1]`).
    pub action: String,
    /// The skill nearest to the demonstrated actions over the run and its mean distance
    /// (continuous: range units; discrete: the probability it acts otherwise).
    pub nearest_skill: String,
    pub distance: f32,
}

/// What the gate decided.
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct GateVerdict {
    pub passed: bool,
    /// The fit was kept although the gate refused it (StartFit's `force`).
    pub forced: bool,
    /// Why it refused (empty when passed), worst first.
    pub reasons: Vec<String>,
}

/// The gate's thresholds (a task's fit options; defaults in [`GateThresholds::default`]).
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default)]
pub struct GateThresholds {
    /// Every stage's best skill must explain its actions at least this much better than the
    /// baseline (a uniformly random policy for discrete skills, the pool's average skill for
    /// continuous ones; nats per step).
    pub min_stage_evidence: f64,
    /// Fraction of all steps some skill must match.
    pub min_coverage: f64,
    /// Fraction of decisive steps (module docs) the fitted controller must match.
    pub min_decisive_agreement: f64,
    /// Fraction of all steps the fitted controller must match.
    pub min_agreement: f64,
}

impl Default for GateThresholds {
    fn default() -> Self {
        GateThresholds {
            min_stage_evidence: DEFAULT_MIN_STAGE_EVIDENCE,
            min_coverage: DEFAULT_MIN_COVERAGE,
            min_decisive_agreement: DEFAULT_MIN_DECISIVE_AGREEMENT,
            min_agreement: DEFAULT_MIN_AGREEMENT,
        }
    }
}

/// A stage is refused when even its best skill finds the demonstrated actions less likely
/// than the baseline does by a factor e per step: the skills contradict the stage. (Below 0,
/// "no better than the baseline", because a demonstrator who takes other equally short paths
/// than a skill costs it evidence; honest stages in `firl gate-check` reach 0.10 or more.)
pub const DEFAULT_MIN_STAGE_EVIDENCE: f64 = -1.0;
pub const DEFAULT_MIN_COVERAGE: f64 = 0.5;
pub const DEFAULT_MIN_DECISIVE_AGREEMENT: f64 = 1.0;
/// A controller that agrees with the demonstrator on fewer than half the steps does not
/// imitate the demonstration, whatever it does on the decisive ones.
pub const DEFAULT_MIN_AGREEMENT: f64 = 0.5;

/// Everything the report is computed from.
pub struct ReportInputs<'a> {
    pub evidence: &'a PoolEvidence,
    pub table: &'a MatchTable,
    pub demo_ids: &'a [u64],
    pub demo_lengths: &'a [usize],
    pub rewards: &'a [f32],
    pub demo_actions: &'a [SkillAction],
    pub skill_names: &'a [String],
    /// The fitted controller's greedy skill on every step.
    pub chosen: &'a [usize],
}

/// Which steps are decisive (module docs), over the concatenated steps.
pub fn decisive(rewards: &[f32], demo_lengths: &[usize]) -> Vec<bool> {
    let mut out = Vec::with_capacity(rewards.len());
    let mut start = 0;
    for &len in demo_lengths {
        let own = &rewards[start..start + len];
        let mut sorted: Vec<f32> = own.to_vec();
        sorted.sort_by(f32::total_cmp);
        let median = match len {
            0 => 0.0,
            _ if len % 2 == 1 => sorted[len / 2],
            _ => 0.5 * (sorted[len / 2 - 1] + sorted[len / 2]),
        };
        out.extend(own.iter().map(|r| *r > median));
        start += len;
    }
    out
}

/// The stages of demonstrations of these lengths: `(demo, first, last)` with indices into
/// the concatenated steps.
pub fn stages(rewards: &[f32], demo_lengths: &[usize]) -> Vec<(usize, usize, usize)> {
    let decisive = decisive(rewards, demo_lengths);
    let mut out = Vec::new();
    let mut start = 0;
    for (d, &len) in demo_lengths.iter().enumerate() {
        let mut first = start;
        for (t, &ends) in decisive.iter().enumerate().skip(start).take(len) {
            if ends || t + 1 == start + len {
                out.push((d, first, t));
                first = t + 1;
            }
        }
        start += len;
    }
    out
}

/// The best skill of steps `first..=last` by mean evidence, and that mean.
pub fn best_skill(evidence: &PoolEvidence, first: usize, last: usize) -> (usize, f64) {
    let n = (last + 1 - first) as f64;
    (0..evidence.skills)
        .map(|i| {
            let sum: f64 = (first..=last)
                .map(|t| f64::from(evidence.log_ratio_row(t)[i]))
                .sum();
            (i, sum / n)
        })
        .fold(
            (0, f64::NEG_INFINITY),
            |best, c| {
                if c.1 > best.1 { c } else { best }
            },
        )
}

fn format_action(a: &SkillAction) -> String {
    match a {
        SkillAction::Discrete(a) => a.to_string(),
        SkillAction::Continuous(v) => format!(
            "[{}]",
            v.iter()
                .map(|x| format!("{x:.3}"))
                .collect::<Vec<_>>()
                .join(", ")
        ),
    }
}

fn fraction(a: u32, b: u32) -> f64 {
    if b == 0 {
        1.0
    } else {
        f64::from(a) / f64::from(b)
    }
}

/// The report (without leave-one-out figures and the gate's verdict, which need refits and
/// thresholds: [`FitQuality::judge`]).
// Long (~140 lines): one pass over the demonstrated steps fills every field of the report;
// split, each part would walk the steps again or pass the same dozen tallies around.
pub fn report(inputs: &ReportInputs) -> FitQuality {
    let ReportInputs {
        evidence,
        table,
        demo_ids,
        demo_lengths,
        rewards,
        demo_actions,
        skill_names,
        chosen,
    } = inputs;
    let k = table.skills;
    let decisive = decisive(rewards, demo_lengths);
    let mut demos = Vec::new();
    let mut runs = Vec::new();
    let mut misses = Vec::new();
    let mut start = 0;
    for (d, &len) in demo_lengths.iter().enumerate() {
        let id = demo_ids[d];
        let mut q = DemoQuality {
            demo_id: id,
            steps: len as u32,
            ..DemoQuality::default()
        };
        let (mut agree, mut decisive_steps, mut decisive_agree) = (0u32, 0u32, 0u32);
        let mut run_start = None;
        for t in start..start + len {
            let matches = (0..k).filter(|&i| table.is_match(t, i)).count();
            q.covered += (matches > 0) as u32;
            q.ambiguous += (matches > 1) as u32;
            let ok = table.is_match(t, chosen[t]);
            agree += ok as u32;
            if decisive[t] {
                decisive_steps += 1;
                decisive_agree += ok as u32;
                if !ok && misses.len() < MAX_REPORTED_RUNS {
                    misses.push(unmatched_run(
                        evidence,
                        id,
                        start,
                        t,
                        t,
                        demo_actions,
                        skill_names,
                    ));
                }
            }
            match (matches > 0, run_start) {
                (false, None) => run_start = Some(t),
                (true, Some(s)) => {
                    runs.push(unmatched_run(
                        evidence,
                        id,
                        start,
                        s,
                        t - 1,
                        demo_actions,
                        skill_names,
                    ));
                    run_start = None;
                }
                _ => {}
            }
        }
        if let Some(s) = run_start {
            runs.push(unmatched_run(
                evidence,
                id,
                start,
                s,
                start + len - 1,
                demo_actions,
                skill_names,
            ));
        }
        q.agreement = fraction(agree, q.steps);
        q.decisive_agreement = fraction(decisive_agree, decisive_steps);
        demos.push((q, agree, decisive_steps, decisive_agree));
        start += len;
    }
    let sum = |f: fn(&(DemoQuality, u32, u32, u32)) -> u32| demos.iter().map(f).sum::<u32>();
    let (steps, agree, decisive_steps, decisive_agree) =
        (sum(|d| d.0.steps), sum(|d| d.1), sum(|d| d.2), sum(|d| d.3));
    let overall = DemoQuality {
        demo_id: 0,
        steps,
        covered: sum(|d| d.0.covered),
        ambiguous: sum(|d| d.0.ambiguous),
        agreement: fraction(agree, steps),
        decisive_agreement: fraction(decisive_agree, decisive_steps),
        leave_one_out_agreement: None,
    };
    let mut stage_list: Vec<StageQuality> = stages(rewards, demo_lengths)
        .into_iter()
        .map(|(d, first, last)| {
            let offset: usize = demo_lengths[..d].iter().sum();
            let (best, mean) = best_skill(evidence, first, last);
            let matched = (first..=last).filter(|&t| table.is_match(t, best)).count();
            StageQuality {
                demo_id: demo_ids[d],
                first_step: (first - offset) as u32,
                last_step: (last - offset) as u32,
                best_skill: skill_names[best].clone(),
                evidence: mean,
                matched: matched as f64 / (last + 1 - first) as f64,
            }
        })
        .collect();
    let stages_total = stage_list.len() as u32;
    if stage_list.len() > MAX_REPORTED_STAGES {
        let mut order: Vec<usize> = (0..stage_list.len()).collect();
        order.sort_by(|&a, &b| stage_list[a].evidence.total_cmp(&stage_list[b].evidence));
        let mut keep: Vec<usize> = order[..MAX_REPORTED_STAGES].to_vec();
        keep.sort_unstable();
        stage_list = keep.into_iter().map(|i| stage_list[i].clone()).collect();
    }
    let total_runs = runs.len() as u32;
    runs.sort_by_key(|r: &UnmatchedRun| std::cmp::Reverse(r.last_step - r.first_step));
    runs.truncate(MAX_REPORTED_RUNS);
    let epsilon_rule = match &evidence.source {
        RuleSource::Discrete => "discrete".to_string(),
        RuleSource::Explicit => "explicit".to_string(),
        RuleSource::Automatic { margin } => format!(
            "automatic: the ε that best tells each stage's skill from the others (mean stage margin {margin:.3})"
        ),
    };
    FitQuality {
        indicator: evidence.indicator().to_string(),
        epsilon: evidence.epsilon(),
        epsilon_rule,
        overall,
        demos: demos.into_iter().map(|d| d.0).collect(),
        stages: stage_list,
        stages_total,
        unmatched_runs: runs,
        unmatched_runs_total: total_runs,
        decisive_misses: misses,
        leave_one_out_agreement: None,
        gate: GateVerdict::default(),
    }
}

fn unmatched_run(
    evidence: &PoolEvidence,
    demo_id: u64,
    offset: usize,
    first: usize,
    last: usize,
    demo_actions: &[SkillAction],
    skill_names: &[String],
) -> UnmatchedRun {
    let n = (last + 1 - first) as f32;
    let (nearest, distance) = (0..evidence.skills)
        .map(|i| {
            let mean = (first..=last)
                .map(|t| evidence.distance_row(t)[i])
                .sum::<f32>()
                / n;
            (i, mean)
        })
        .fold(
            (0, f32::INFINITY),
            |best, c| if c.1 < best.1 { c } else { best },
        );
    UnmatchedRun {
        demo_id,
        first_step: (first - offset) as u32,
        last_step: (last - offset) as u32,
        action: format_action(&demo_actions[first]),
        nearest_skill: skill_names[nearest].clone(),
        distance,
    }
}

impl FitQuality {
    /// Applies the gate: the verdict and its reasons, worst first.
    pub fn judge(&mut self, gate: &GateThresholds, force: bool) {
        let mut reasons = Vec::new();
        let mut weak: Vec<&StageQuality> = self
            .stages
            .iter()
            .filter(|s| s.evidence < gate.min_stage_evidence)
            .collect();
        weak.sort_by(|a, b| a.evidence.total_cmp(&b.evidence));
        let worst_run = self.unmatched_runs.first();
        let run_text = |r: &UnmatchedRun| {
            format!(
                "demonstration {} steps {}-{} (action {}): no skill matches; nearest is {} at distance {:.3}",
                r.demo_id, r.first_step, r.last_step, r.action, r.nearest_skill, r.distance
            )
        };
        let advice = if self.indicator == "discrete" {
            "add or fix a skill for that stage, or force the fit"
        } else {
            "add or fix a skill for that stage, set a larger action_epsilon, or force the fit"
        };
        if let Some(s) = weak.first() {
            let mut text = format!(
                "{} of {} stages are explained by no skill: worst is demonstration {} steps {}-{}, whose best skill {} has evidence {:.2} nats/step (threshold {:.2}) and matches {:.0}% of its steps",
                weak.len(),
                self.stages_total,
                s.demo_id,
                s.first_step,
                s.last_step,
                s.best_skill,
                s.evidence,
                gate.min_stage_evidence,
                100.0 * s.matched
            );
            if let Some(r) = worst_run {
                text.push_str(&format!("; longest unmatched run: {}", run_text(r)));
            }
            reasons.push(format!("{text}; {advice}"));
        }
        let coverage = fraction(self.overall.covered, self.overall.steps);
        if coverage < gate.min_coverage {
            let mut text = format!(
                "only {:.1}% of demonstration steps are matched by some skill under the {} indicator (ε {:.3}; threshold {:.0}%)",
                100.0 * coverage,
                self.indicator,
                self.epsilon,
                100.0 * gate.min_coverage
            );
            if let Some(r) = worst_run {
                text.push_str(&format!("; longest unmatched run: {}", run_text(r)));
            }
            reasons.push(format!("{text}; {advice}"));
        }
        if self.overall.agreement < gate.min_agreement {
            reasons.push(format!(
                "the fitted controller agrees with the demonstrator on only {:.1}% of the steps (threshold {:.0}%); {advice}",
                100.0 * self.overall.agreement,
                100.0 * gate.min_agreement
            ));
        }
        if self.overall.decisive_agreement < gate.min_decisive_agreement {
            let first = self.decisive_misses.first().map_or(String::new(), |m| {
                format!(
                    ": demonstration {} step {} (action {}) is matched by no skill the controller can run there; nearest is {} at distance {:.3}",
                    m.demo_id, m.first_step, m.action, m.nearest_skill, m.distance
                )
            });
            reasons.push(format!(
                "the fitted controller matches only {:.1}% of the decisive (rewarded) steps (threshold {:.0}%){first}; {advice}",
                100.0 * self.overall.decisive_agreement,
                100.0 * gate.min_decisive_agreement
            ));
        }
        self.gate = GateVerdict {
            passed: reasons.is_empty(),
            forced: force && !reasons.is_empty(),
            reasons,
        };
    }

    /// The gate's refusal as one message (None when it passed).
    pub fn refusal(&self) -> Option<String> {
        (!self.gate.passed).then(|| format!("quality gate: {}", self.gate.reasons.join("; also ")))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_report_keeps_the_weakest_stages_in_order() {
        use super::super::evidence::RuleSource;
        use super::super::matching::ActionMatch;
        // 200 steps, a bonus every other step: 100 stages; evidence grows with the step.
        let steps = 200;
        let actions = vec![SkillAction::Discrete(0); steps];
        let evidence = PoolEvidence {
            steps,
            skills: 1,
            actions: vec![actions.clone()],
            log_ratio: (0..steps).map(|t| t as f32).collect(),
            distance: vec![0.0; steps],
            rule: ActionMatch::Discrete,
            source: RuleSource::Discrete,
        };
        let table = evidence.match_table(&actions);
        let rewards: Vec<f32> = (0..steps).map(|t| (t % 2) as f32).collect();
        let q = report(&ReportInputs {
            evidence: &evidence,
            table: &table,
            demo_ids: &[9],
            demo_lengths: &[steps],
            rewards: &rewards,
            demo_actions: &actions,
            skill_names: &["only".to_string()],
            chosen: &vec![0; steps],
        });
        assert_eq!(q.stages_total, 100);
        assert_eq!(q.stages.len(), MAX_REPORTED_STAGES);
        let firsts: Vec<u32> = q.stages.iter().map(|s| s.first_step).collect();
        let want: Vec<u32> = (0..MAX_REPORTED_STAGES as u32).map(|k| 2 * k).collect();
        assert_eq!(firsts, want, "the 64 weakest, in order");
        assert_eq!(q.overall.decisive_agreement, 1.0);
    }

    #[test]
    fn stages_end_at_rewards_and_demonstration_ends() {
        let rewards = [0.0, 1.0, 0.0, 0.0, 1.0, 0.0, 0.0, 1.0];
        assert_eq!(
            stages(&rewards, &[5, 3]),
            vec![(0, 0, 1), (0, 2, 4), (1, 5, 7)]
        );
        assert_eq!(stages(&[0.0, 0.0], &[2]), vec![(0, 0, 1)]);
        assert_eq!(stages(&[1.0, 0.0, 0.0], &[3]), vec![(0, 0, 0), (0, 1, 2)]);
        // A constant reward has no decisive step; a step cost with bonuses has the bonuses.
        assert_eq!(decisive(&[1.0; 4], &[4]), vec![false; 4]);
        assert_eq!(
            decisive(&[-0.1, -0.1, 1.0, -0.1, 1.0], &[5]),
            vec![false, false, true, false, true]
        );
        assert_eq!(decisive(&[-1.0, -1.0, 0.0], &[3]), vec![false, false, true]);
    }
}
