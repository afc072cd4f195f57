//! What the pool's skills say about each demonstration step, computed once per fit: each
//! skill's action, how likely the skill finds the demonstrated action, and (for continuous
//! actions) the match rule chosen from the distances when the task leaves ε to the service.
//!
//! # The automatic match rule (continuous actions, ε not given)
//! The controller picks one skill per stage (`super::quality`: the steps up to a decisive,
//! rewarded step), so what the indicator must do is tell, in each stage, the skill the
//! demonstrator was doing from the others. ε is chosen to do that best: with the graded
//! indicator `I = max(0, 1 − d/ε)`, each skill's loss-weighted mean indicator over a stage
//! (the weights `c_t` of the task's loss, so ε suits the steps the loss looks at), and the
//! stage's *margin* between its best and second-best skill, ε maximises the mean margin
//! over stages. A stage that ends at a decisive step counts only when its best skill matches
//! that step (the controller must take the decisive action: the press, the toggle), else it
//! counts 0. A radius below every distance matches nothing (margin 0); one far above all of
//! them scores every skill near 1 (margin → 0); in between, the margin peaks where the
//! demonstrated stage's skill matches and the others do not, whatever the demonstrator's
//! own gain, noise or bang-bang style and whatever the action scales (distances are in
//! units of each action range). Candidates are 200 quantiles of all the step-to-skill
//! distances, at most [`MAX_AUTO_EPSILON`]; ties go to the smaller ε.
//!
//! # Likelihood of a demonstrated action
//! A discrete skill's policy is the softmax of its logits, so `π_i(a^d_t | o_t)` is read off
//! directly. A continuous skill package stores the mean of its policy, not its spread (SB3
//! and PyTorch uploads carry no `log_std`), so the spread comes from the match rule: the
//! demonstrated action is modelled as the skill's action plus isotropic Gaussian noise in
//! range units (`ActionSpec::distance`) whose 95% ball has radius ε (`σ = ε / √χ²_D(0.95)`,
//! `D` action dimensions, Wilson–Hilferty quantiles). Each step's evidence for skill `i` is
//! a log-likelihood ratio of the demonstrated action under skill `i`: for `n` discrete
//! actions against a policy acting uniformly at random (`log(n · π)`); for continuous ones
//! against the pool's average skill (the mixture of their Gaussians), because a uniform
//! density over the box is no fixed yardstick (with a wide ε even a perfect match is less
//! dense than it). Ratios are floored at 1% (`MIN_PROBABILITY`).

use super::matching::{ActionMatch, MatchKernel, MatchTable};
use crate::policy::Skill;
use crate::policy::action::{ActionSpec, SkillAction};
use crate::policy::mlp::argmax;

/// The smallest ε the automatic rule returns (range units): a demonstration recorded by the
/// pool's own skills has nearest distances of 0.
pub const MIN_AUTO_EPSILON: f32 = 1e-3;

/// The largest: one whole action range. A skill a whole range away in one dimension does the
/// opposite there (twists −1 where the demonstrator twists +1), which no radius should call
/// the same action; with ε ≤ 1 the graded indicator of such a pair is 0.
pub const MAX_AUTO_EPSILON: f32 = 1.0;

/// Floor on a skill's probability (density, for continuous actions) of the demonstrated
/// action: a step the skill rules out (below 1%) costs `log(n · 0.01)` whatever its exact
/// probability, so a stage's evidence says on how many steps the skill contradicts the
/// demonstrator, not how confidently it does on a few (a demonstrator who takes another of
/// several equally short paths meets a skill confident in its own).
pub const MIN_PROBABILITY: f32 = 1e-2;

/// A stage's steps (indices into the concatenated steps, inclusive) and whether its last
/// step is decisive (`super::quality::decisive`) rather than a demonstration's end.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct StageSpan {
    pub first: usize,
    pub last: usize,
    pub ends_decisive: bool,
}

/// How the continuous match rule was chosen.
#[derive(Clone, Debug, PartialEq)]
pub enum RuleSource {
    /// Discrete actions: equality, no ε.
    Discrete,
    /// The task's own ε (and indicator).
    Explicit,
    /// The automatic rule of the module docs; `margin` is the mean stage margin it reached.
    Automatic { margin: f32 },
}

/// The pool's view of the demonstration steps (concatenated over demonstrations).
#[derive(Clone, Debug)]
pub struct PoolEvidence {
    pub steps: usize,
    pub skills: usize,
    /// `actions[i][t]`: skill `i`'s action on step `t`.
    pub actions: Vec<Vec<SkillAction>>,
    /// `[t * skills + i]`: the log-likelihood ratio of the demonstrated action under skill
    /// `i` against the uniform policy (module docs), in nats.
    pub log_ratio: Vec<f32>,
    /// `[t * skills + i]`: discrete: `1 − π_i(a^d_t)`, the probability the skill acts
    /// otherwise; continuous: the distance in range units.
    pub distance: Vec<f32>,
    pub rule: ActionMatch,
    pub source: RuleSource,
}

impl PoolEvidence {
    /// Queries every skill once on every step and chooses the match rule: `epsilon` and
    /// `kernel` when given, else the automatic rule, which reads the `stages` and the loss's
    /// per-step weights.
    // Long (~100 lines): one query of every skill on every step, then the match rule read
    // from those same distances; split, the distances would be passed around or recomputed.
    pub fn build(
        pool: &[&Skill],
        observations: &[&crate::policy::Observation],
        demo_actions: &[SkillAction],
        stages: &[StageSpan],
        step_weights: &[f32],
        epsilon: Option<f32>,
        kernel: Option<MatchKernel>,
    ) -> PoolEvidence {
        let spec = pool[0].package.meta.action.clone();
        let steps = demo_actions.len();
        let skills = pool.len();
        let mut actions = Vec::with_capacity(skills);
        let mut distance = vec![0f32; steps * skills];
        let mut log_ratio = vec![0f32; steps * skills];
        for (i, skill) in pool.iter().enumerate() {
            let outputs = skill.outputs(observations);
            let width = spec.output_len();
            for (t, row) in outputs.chunks_exact(width).enumerate() {
                if let (ActionSpec::Discrete { n }, SkillAction::Discrete(a)) =
                    (&spec, &demo_actions[t])
                {
                    let p = softmax_at(row, *a).max(MIN_PROBABILITY);
                    distance[t * skills + i] = 1.0 - p;
                    log_ratio[t * skills + i] = (p * *n as f32).ln();
                }
            }
            actions.push(skill.actions_from_outputs(&outputs));
        }
        let (rule, source) = match &spec {
            ActionSpec::Discrete { .. } => (ActionMatch::Discrete, RuleSource::Discrete),
            ActionSpec::Continuous { low, .. } => {
                for t in 0..steps {
                    for i in 0..skills {
                        distance[t * skills + i] = spec
                            .distance(&actions[i][t], &demo_actions[t])
                            .unwrap_or(f32::INFINITY);
                    }
                }
                let dims = low.len();
                let (epsilon, rule) = match epsilon {
                    Some(e) => (
                        e,
                        (
                            ActionMatch::for_actions(&spec, e, kernel.unwrap_or_default()),
                            RuleSource::Explicit,
                        ),
                    ),
                    None => {
                        let (e, margin) =
                            automatic_epsilon(&distance, skills, stages, step_weights);
                        (
                            e,
                            (
                                ActionMatch::for_actions(
                                    &spec,
                                    e,
                                    kernel.unwrap_or(MatchKernel::Graded),
                                ),
                                RuleSource::Automatic { margin },
                            ),
                        )
                    }
                };
                let sigma = epsilon / chi_square_quantile(dims, 0.95).sqrt();
                for t in 0..steps {
                    let row = &distance[t * skills..(t + 1) * skills];
                    let log_density: Vec<f32> = row
                        .iter()
                        .map(|d| gaussian_log_density(*d, sigma, dims))
                        .collect();
                    // log of the pool's mean density, by log-sum-exp (densities underflow).
                    let top = log_density
                        .iter()
                        .copied()
                        .fold(f32::NEG_INFINITY, f32::max);
                    let pool = top
                        + (log_density.iter().map(|l| (l - top).exp()).sum::<f32>()
                            / skills as f32)
                            .ln();
                    for (i, l) in log_density.iter().enumerate() {
                        log_ratio[t * skills + i] = if pool.is_finite() {
                            (l - pool).max(MIN_PROBABILITY.ln())
                        } else {
                            0.0
                        };
                    }
                }
                rule
            }
        };
        PoolEvidence {
            steps,
            skills,
            actions,
            log_ratio,
            distance,
            rule,
            source,
        }
    }

    /// The match table under the chosen rule.
    pub fn match_table(&self, demo_actions: &[SkillAction]) -> MatchTable {
        MatchTable::build(&self.rule, &self.actions, demo_actions)
    }

    pub fn log_ratio_row(&self, t: usize) -> &[f32] {
        &self.log_ratio[t * self.skills..(t + 1) * self.skills]
    }

    pub fn distance_row(&self, t: usize) -> &[f32] {
        &self.distance[t * self.skills..(t + 1) * self.skills]
    }

    /// The skill closest to the demonstrated action on step `t` and its distance.
    pub fn nearest(&self, t: usize) -> (usize, f32) {
        let row = self.distance_row(t);
        let negated: Vec<f32> = row.iter().map(|d| -d).collect();
        let i = argmax(&negated);
        (i, row[i])
    }

    /// ε of the rule (0 for discrete actions).
    pub fn epsilon(&self) -> f32 {
        match &self.rule {
            ActionMatch::Discrete => 0.0,
            ActionMatch::Continuous { epsilon, .. } => *epsilon,
        }
    }

    /// The indicator's name: `discrete`, `threshold` or `graded`.
    pub fn indicator(&self) -> &'static str {
        match &self.rule {
            ActionMatch::Discrete => "discrete",
            ActionMatch::Continuous { kernel, .. } => kernel.name(),
        }
    }
}

fn softmax_at(logits: &[f32], a: usize) -> f32 {
    let max = logits.iter().copied().fold(f32::NEG_INFINITY, f32::max);
    let sum: f32 = logits.iter().map(|l| (l - max).exp()).sum();
    ((logits[a] - max).exp() / sum).clamp(0.0, 1.0)
}

/// The automatic ε of the module docs and the mean stage margin it reaches.
fn automatic_epsilon(
    distance: &[f32],
    skills: usize,
    stages: &[StageSpan],
    step_weights: &[f32],
) -> (f32, f32) {
    let mut all: Vec<f32> = distance.iter().copied().filter(|d| d.is_finite()).collect();
    all.sort_by(f32::total_cmp);
    if all.is_empty() {
        return (MIN_AUTO_EPSILON, 0.0);
    }
    let mut candidates: Vec<f32> = (1..=200)
        .map(|q| {
            all[((q * all.len()) / 200).saturating_sub(1)].clamp(MIN_AUTO_EPSILON, MAX_AUTO_EPSILON)
        })
        .collect();
    candidates.dedup();
    let mut best = (candidates[0], f32::NEG_INFINITY);
    for &e in &candidates {
        let margin = mean_stage_margin(distance, skills, stages, step_weights, e);
        if margin > best.1 + 1e-6 {
            best = (e, margin);
        }
    }
    best
}

/// The mean over stages (those the loss weighs at all) of the gap between the best and the
/// second-best skill's weighted mean graded indicator at radius `epsilon`.
fn mean_stage_margin(
    distance: &[f32],
    skills: usize,
    stages: &[StageSpan],
    step_weights: &[f32],
    epsilon: f32,
) -> f32 {
    let (mut sum, mut counted) = (0f32, 0usize);
    let mut means = vec![0f32; skills];
    for &StageSpan {
        first,
        last,
        ends_decisive,
    } in stages
    {
        let total: f32 = step_weights[first..=last].iter().sum();
        if total <= 0.0 {
            continue;
        }
        means.iter_mut().for_each(|m| *m = 0.0);
        for t in first..=last {
            let c = step_weights[t] / total;
            for (i, m) in means.iter_mut().enumerate() {
                *m += c * MatchKernel::Graded.value(distance[t * skills + i], epsilon);
            }
        }
        let (mut top, mut second, mut best) = (0f32, 0f32, None);
        for (i, &m) in means.iter().enumerate() {
            if m > top {
                (top, second, best) = (m, top, Some(i));
            } else if m > second {
                second = m;
            }
        }
        let takes_decisive = best.is_some_and(|i| {
            !ends_decisive || MatchKernel::Graded.value(distance[last * skills + i], epsilon) > 0.0
        });
        if takes_decisive {
            sum += top - second;
        }
        counted += 1;
    }
    if counted == 0 {
        0.0
    } else {
        sum / counted as f32
    }
}

/// The `p` quantile of the chi-square distribution with `dims` degrees of freedom: exact
/// for 1 (`z²` at `(1 + p)/2`) and 2 (`−2 ln(1 − p)`), Wilson–Hilferty above
/// (`D (1 − 2/(9D) + z_p √(2/(9D)))³`, within 1% there).
pub fn chi_square_quantile(dims: usize, p: f64) -> f32 {
    match dims {
        0 | 1 => standard_normal_quantile(0.5 + p / 2.0).powi(2) as f32,
        2 => (-2.0 * (1.0 - p).ln()) as f32,
        _ => {
            let z = standard_normal_quantile(p);
            let d = dims as f64;
            let c = 2.0 / (9.0 * d);
            (d * (1.0 - c + z * c.sqrt()).powi(3)) as f32
        }
    }
}

/// Acklam's rational approximation of the standard normal quantile (|error| < 1.2e-9).
pub fn standard_normal_quantile(p: f64) -> f64 {
    const A: [f64; 6] = [
        -3.969_683_028_665_376e1,
        2.209_460_984_245_205e2,
        -2.759_285_104_469_687e2,
        1.383_577_518_672_69e2,
        -3.066_479_806_614_716e1,
        2.506_628_277_459_239,
    ];
    const B: [f64; 5] = [
        -5.447_609_879_822_406e1,
        1.615_858_368_580_409e2,
        -1.556_989_798_598_866e2,
        6.680_131_188_771_972e1,
        -1.328_068_155_288_572e1,
    ];
    const C: [f64; 6] = [
        -7.784_894_002_430_293e-3,
        -3.223_964_580_411_365e-1,
        -2.400_758_277_161_838,
        -2.549_732_539_343_734,
        4.374_664_141_464_968,
        2.938_163_982_698_783,
    ];
    const D: [f64; 4] = [
        7.784_695_709_041_462e-3,
        3.224_671_290_700_398e-1,
        2.445_134_137_142_996,
        3.754_408_661_907_416,
    ];
    let p = p.clamp(1e-12, 1.0 - 1e-12);
    let tail = |q: f64| {
        (((((C[0] * q + C[1]) * q + C[2]) * q + C[3]) * q + C[4]) * q + C[5])
            / ((((D[0] * q + D[1]) * q + D[2]) * q + D[3]) * q + 1.0)
    };
    if p < 0.02425 {
        tail((-2.0 * p.ln()).sqrt())
    } else if p > 1.0 - 0.02425 {
        -tail((-2.0 * (1.0 - p).ln()).sqrt())
    } else {
        let q = p - 0.5;
        let r = q * q;
        (((((A[0] * r + A[1]) * r + A[2]) * r + A[3]) * r + A[4]) * r + A[5]) * q
            / (((((B[0] * r + B[1]) * r + B[2]) * r + B[3]) * r + B[4]) * r + 1.0)
    }
}

/// Log-density at distance `d` of an isotropic Gaussian with spread `sigma` in `dims`
/// dimensions (range units).
fn gaussian_log_density(d: f32, sigma: f32, dims: usize) -> f32 {
    if !d.is_finite() {
        return f32::NEG_INFINITY;
    }
    let s2 = sigma * sigma;
    -d * d / (2.0 * s2) - 0.5 * dims as f32 * (std::f32::consts::TAU * s2).ln()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn chi_square_quantiles_match_the_tables() {
        // Tables: χ²_1(0.95) = 3.841, χ²_2(0.95) = 5.991, χ²_3(0.95) = 7.815, χ²_3(0.5) =
        // 2.366, χ²_10(0.95) = 18.307.
        for (d, p, want) in [
            (1, 0.95, 3.841),
            (2, 0.95, 5.991),
            (3, 0.95, 7.815),
            (3, 0.5, 2.366),
            (10, 0.95, 18.307),
        ] {
            let got = chi_square_quantile(d, p);
            assert!(
                (got - want).abs() / want < 0.01,
                "χ²_{d}({p}) = {got}, want {want}"
            );
        }
    }

    #[test]
    fn softmax_probability() {
        let p = softmax_at(&[0.0, (3.0f32).ln()], 1);
        assert!((p - 0.75).abs() < 1e-6);
    }

    #[test]
    fn the_automatic_epsilon_separates_each_stage_from_the_other_skills() {
        // Two stages of two steps, three skills: skill 0 does stage one (at 0.3 from the
        // demonstrated actions), skill 1 stage two (0.35); the others stay 0.8 or more away.
        #[rustfmt::skip]
        let distance = [
            0.30, 0.80, 0.90,
            0.28, 0.85, 0.95,
            0.85, 0.35, 0.90,
            0.90, 0.33, 0.80,
        ];
        // The widest radius at which no other skill matches yet: 0.8.
        let span = |first, last| StageSpan {
            first,
            last,
            ends_decisive: true,
        };
        let stages = [span(0, 1), span(2, 3)];
        let (e, margin) = automatic_epsilon(&distance, 3, &stages, &[1.0; 4]);
        assert!(e > 0.35 && e <= 0.8, "ε {e}");
        let m = mean_stage_margin(&distance, 3, &stages, &[1.0; 4], e);
        assert!(margin > 0.0 && (margin - m).abs() < 1e-6, "{margin} {m}");
        // A radius below every distance or far above all of them separates less.
        for worse in [0.2, 10.0] {
            assert!(mean_stage_margin(&distance, 3, &stages, &[1.0; 4], worse) < margin);
        }
        // Stages the loss does not weigh are left out.
        let (_, none) = automatic_epsilon(&distance, 3, &stages, &[0.0; 4]);
        assert_eq!(none, 0.0);
        // A stage counts only when its best skill matches its decisive step: with the
        // decisive step of stage one at 0.5 from skill 0, ε must reach 0.5.
        let mut far = distance;
        far[3] = 0.5;
        let loss_on_the_end = [0.1, 1.0, 0.1, 1.0];
        let (e, _) = automatic_epsilon(&far, 3, &stages, &loss_on_the_end);
        assert!(e >= 0.5, "ε {e}");
    }
}
