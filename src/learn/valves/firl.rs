//! FIRL in the valves world with the service's defaults: one instructor demonstration and
//! `FirlOptions::default()` (the paper's reward-augmented loss `L'`, and no ε:
//! `FitConfig::action_epsilon: None`, `action_match: None`, the automatic graded rule of
//! `learn::firl::evidence`). The controller reads `s^m` (the turned flags in task order)
//! and the heaviest skill acts.

use super::skills::Eval;
use crate::demo::DemoStep;
use crate::learn::firl::agent::pool_evidence;
use crate::learn::firl::play::evaluate_controller;
use crate::learn::firl::quality;
use crate::learn::firl::{FirlModel, FirlOptions, StepWeighting, fit_model};
use crate::policy::Skill;
use crate::valves::instructor;
use crate::valves::world::{TaskSpec, valve_index};
use anyhow::{Result, ensure};

/// The loss of the valves world's fits: the service's default.
pub const WEIGHTING: StepWeighting = StepWeighting::Reward;
/// First seed of demonstration episodes (held-out evaluations start at `skills::EVAL_SEED`).
pub const DEMO_SEED: u64 = 1_000;

/// The service's default options.
pub fn options() -> FirlOptions {
    FirlOptions::default()
}

/// One instructor demonstration of `spec` on the layout of `seed` (it must succeed).
pub fn demonstration(spec: &TaskSpec, seed: u64) -> Result<Vec<DemoStep>> {
    let start = spec.generate(seed);
    let (end, actions) = instructor::demonstrate(start.clone());
    ensure!(
        end.is_success(),
        "the instructor did not solve seed {seed}: {:?}",
        end.outcome()
    );
    let actions: Vec<Vec<f32>> = actions.iter().map(|a| a.to_vec()).collect();
    Ok(crate::demo::record_episode::<crate::world::Valves>(start, seed, &actions).steps)
}

/// Fits with [`options`] from one demonstration and judges the fit report with the default
/// gate (not forced).
pub fn fit_default(pool: &[&Skill], steps: &[DemoStep]) -> Result<FirlModel> {
    let opts = options();
    let mut model = fit_model(pool, &[steps], &opts)?;
    model.quality.judge(&opts.fit.gate, false);
    Ok(model)
}

/// Greedy success of FIRL on `episodes` episodes of `spec` from `seed`.
pub fn evaluate_firl(
    pool: &[&Skill],
    model: &FirlModel,
    spec: &TaskSpec,
    episodes: usize,
    seed: u64,
) -> Eval {
    let order: Vec<usize> = spec.order.iter().map(|&c| valve_index(c)).collect();
    // s^m from the rows: valve v's turned flag is value 3v + 2.
    let minimal = |row: &[f32]| order.iter().map(|&v| row[3 * v + 2]).collect();
    Eval::from(&evaluate_controller(
        pool,
        model,
        minimal,
        |s| spec.generate(s),
        episodes,
        seed,
    ))
}

/// One stage of a demonstration as the pool sees it (the match table summarised).
#[derive(Clone, Debug)]
pub struct StageDistances {
    pub first: usize,
    pub last: usize,
    /// Per skill: mean distance (range units) of the demonstrated actions to the skill's.
    pub mean: Vec<f32>,
    /// Per skill: the mean weighted by the loss's `c_t` (what the automatic ε looks at).
    pub weighted: Vec<f32>,
    /// Per skill: the distance on the stage's last (decisive) step.
    pub decisive: Vec<f32>,
}

/// The distances behind the match table, stage by stage, and the ε the automatic rule picks.
pub fn stage_distances(pool: &[&Skill], steps: &[DemoStep]) -> Result<(f32, Vec<StageDistances>)> {
    let opts = options();
    let (evidence, _) = pool_evidence(pool, &[steps], &opts)?;
    let rewards: Vec<f32> = steps.iter().map(|s| s.reward).collect();
    let c = opts
        .weighting
        .weights(&rewards)
        .map_err(anyhow::Error::msg)?;
    let stages = quality::stages(&rewards, &[steps.len()])
        .into_iter()
        .map(|(_, first, last)| {
            let k = pool.len();
            let (mut mean, mut weighted) = (vec![0f32; k], vec![0f32; k]);
            let total: f32 = c[first..=last].iter().sum();
            for (t, ct) in c.iter().enumerate().take(last + 1).skip(first) {
                for (i, d) in evidence.distance_row(t).iter().enumerate() {
                    mean[i] += d / (last + 1 - first) as f32;
                    weighted[i] += d * ct / total.max(f32::MIN_POSITIVE);
                }
            }
            StageDistances {
                first,
                last,
                mean,
                weighted,
                decisive: evidence.distance_row(last).to_vec(),
            }
        })
        .collect();
    Ok((evidence.epsilon(), stages))
}

/// [`stage_distances`] as text, one line per stage and kind of distance.
pub fn describe_stages(pool: &[&Skill], steps: &[DemoStep]) -> Result<String> {
    let (epsilon, stages) = stage_distances(pool, steps)?;
    let names: Vec<&str> = pool.iter().map(|s| s.name()).collect();
    let mut out = format!("automatic ε {epsilon:.3}; skills {names:?}\n");
    let fmt = |v: &[f32]| {
        v.iter()
            .map(|d| format!("{d:.3}"))
            .collect::<Vec<_>>()
            .join(" ")
    };
    for s in &stages {
        out.push_str(&format!(
            "  steps {:>3}-{:<3} mean [{}]  c-weighted [{}]  decisive step [{}]\n",
            s.first,
            s.last,
            fmt(&s.mean),
            fmt(&s.weighted),
            fmt(&s.decisive)
        ));
    }
    Ok(out)
}

/// The match table step by step: `s^m`, reward, the demonstrated action, and each skill's
/// action with its distance (`*`: matched under the automatic rule).
pub fn describe_steps(pool: &[&Skill], steps: &[DemoStep]) -> Result<String> {
    let opts = options();
    let (evidence, demo_actions) = pool_evidence(pool, &[steps], &opts)?;
    let table = evidence.match_table(&demo_actions);
    let fmt = |a: &[f32]| {
        a.iter()
            .map(|x| format!("{x:>5.2}"))
            .collect::<Vec<_>>()
            .join(" ")
    };
    let mut out = format!(
        "ε {:.3} ({}); per skill {:?}: action, distance\n",
        evidence.epsilon(),
        evidence.indicator(),
        pool.iter().map(|s| s.name()).collect::<Vec<_>>()
    );
    for (t, s) in steps.iter().enumerate() {
        let minimal: String = s
            .minimal_obs
            .iter()
            .map(|v| if *v > 0.5 { '1' } else { '0' })
            .collect();
        let cells: Vec<String> = (0..pool.len())
            .map(|i| {
                let a = evidence.actions[i][t].continuous().unwrap_or(&[]);
                format!(
                    "[{}] {:.3}{}",
                    fmt(a),
                    evidence.distance_row(t)[i],
                    if table.is_match(t, i) { "*" } else { " " }
                )
            })
            .collect();
        out.push_str(&format!(
            "{t:>3} {minimal} {:>4.1} [{}] | {}\n",
            s.reward,
            fmt(s.action.continuous().unwrap_or(&[])),
            cells.join(" | ")
        ));
    }
    Ok(out)
}
