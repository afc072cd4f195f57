//! `firl reproduce`: regenerates the paper's evidence (Table 2, the ablation, automatic
//! observation minimization, harder tasks) and writes Markdown, CSV and PNG results.
//!
//! Seeds: run `s` of a configuration records its demonstrations from instructor episode seeds
//! `DEMO_SEED + 10_000·s …`, fits with seed `s`, and is evaluated on held-out episodes
//! `HELD_OUT_SEED + 100_000·s …`, disjoint from every demonstration and training seed.

pub mod buttons;
pub mod gate;
pub mod plots;
pub mod report;
mod table2;

use crate::demo::{Demonstration, record_with_instructor};
use crate::env::instructor::plan_within_limit;
use crate::env::memory::MemoryInputs;
use crate::env::{Color, TaskKind, TaskSpec};
use crate::learn::apex::{self, ApexConfig};
use crate::learn::bc::{BcConfig, train_bc};
use crate::learn::eval::{EvalResult, evaluate};
use crate::learn::firl::fit::FitReport;
use crate::learn::firl::{
    FirlAgent, FirlOptions, InputChoice, Selection, StepWeighting, fit_model,
};
use crate::learn::ppo::{self, GreedyActor, PpoConfig};
use crate::learn::skill_pool::SkillPool;
use crate::policy::Skill;
use anyhow::{Context, Result};
pub use report::Reproduction;
use report::{Table, mean_std, pct, pm};
use serde::Serialize;
use std::path::PathBuf;
pub use table2::table2;

pub const DEMO_SEED: u64 = 2_000_000_000;
pub const HELD_OUT_SEED: u64 = 3_000_000_000;

#[derive(Clone, Debug, Serialize)]
pub struct ReproduceConfig {
    /// The six colour skills: embedded, or a folder `<dir>/<colour>/`.
    pub skills: SkillPool,
    /// Other pools whose FIRL(O+R) result Table 2 shows beside the main one.
    pub compare_skills: Vec<SkillPool>,
    pub out: PathBuf,
    pub seeds: usize,
    pub episodes: usize,
    /// Demonstrations for the ablation: 1..=max_demos.
    pub max_demos: usize,
    pub ppo_steps: u64,
    pub apex_steps: u64,
    pub bc_demos: usize,
    pub quick: bool,
}

impl ReproduceConfig {
    pub fn full(skills: SkillPool, out: PathBuf) -> Self {
        ReproduceConfig {
            skills,
            compare_skills: Vec::new(),
            out,
            seeds: 5,
            episodes: 200,
            max_demos: 5,
            ppo_steps: 300_000,
            apex_steps: 2_400_000,
            bc_demos: 5,
            quick: false,
        }
    }

    /// A CI-sized run: fewer seeds and episodes, short baselines, one harder task.
    pub fn quick(skills: SkillPool, out: PathBuf) -> Self {
        ReproduceConfig {
            seeds: 2,
            episodes: 50,
            max_demos: 2,
            ppo_steps: 20_000,
            apex_steps: 20_000,
            quick: true,
            ..ReproduceConfig::full(skills, out)
        }
    }
}

/// The paper's task: open red, then blue, then yellow on a 9×9 grid.
pub fn paper_task() -> TaskSpec {
    TaskSpec::open_doors(vec![Color::Red, Color::Blue, Color::Yellow])
}

/// The four ablation groups, by their names: O = observation minimization (the controller
/// reads `s^m`, otherwise the full observation), R = reward-augmented loss `L'` (otherwise `L`).
pub fn ablation_variant(minimize: bool, reward: bool) -> FirlOptions {
    FirlOptions {
        input: if minimize {
            InputChoice::Minimal
        } else {
            InputChoice::Full
        },
        weighting: if reward {
            StepWeighting::Reward
        } else {
            StepWeighting::Uniform
        },
        ..FirlOptions::default()
    }
}

pub fn variant_name(minimize: bool, reward: bool) -> &'static str {
    match (minimize, reward) {
        (false, false) => "FIRL(∅)",
        (true, false) => "FIRL(O)",
        (false, true) => "FIRL(R)",
        (true, true) => "FIRL(O+R)",
    }
}

pub fn demos_for(spec: &TaskSpec, count: usize, seed: u64) -> Vec<Demonstration> {
    record_with_instructor(spec, count, DEMO_SEED + 10_000 * seed).demonstrations
}

pub fn held_out_seed(seed: u64) -> u64 {
    HELD_OUT_SEED + 100_000 * seed
}

/// One FIRL run: record demos, fit (0 environment steps), evaluate on held-out episodes.
#[derive(Clone, Debug, Serialize)]
pub struct FirlRun {
    pub eval: EvalResult,
    pub fit: FitReport,
    pub selected: Option<Vec<String>>,
    /// The default quality gate passed the fit's report (`learn::firl::quality`).
    pub gate_passed: bool,
}

/// A table note: how many of these fits the default quality gate passed.
fn gate_note<'a>(runs: impl Iterator<Item = &'a FirlRun>) -> String {
    let (mut passed, mut all) = (0, 0);
    for r in runs {
        passed += r.gate_passed as usize;
        all += 1;
    }
    format!("The service's default quality gate passed {passed} of these {all} FIRL fits.")
}

pub fn firl_run(
    pool: &[Skill],
    spec: &TaskSpec,
    demos: usize,
    seed: u64,
    opts: &FirlOptions,
    episodes: usize,
) -> Result<FirlRun> {
    let demos = demos_for(spec, demos, seed);
    let mut opts = opts.clone();
    opts.fit.seed = seed;
    let refs: Vec<&Skill> = pool.iter().collect();
    let steps: Vec<&[crate::demo::DemoStep]> = demos.iter().map(|d| d.steps.as_slice()).collect();
    let mut model = fit_model(&refs, &steps, &opts)?;
    model.quality.judge(&opts.fit.gate, false);
    let mut agent = FirlAgent::new(refs, &model, Selection::Greedy, seed);
    let eval = evaluate(&mut agent, spec, episodes, held_out_seed(seed));
    Ok(FirlRun {
        eval,
        fit: model.report.clone(),
        selected: model.selection.as_ref().map(|s| s.names.clone()),
        gate_passed: model.quality.gate.passed,
    })
}

/// The instructor's success on the same held-out episodes (the optimum: some layouts cannot
/// be solved within the step limit).
pub fn optimum(spec: &TaskSpec, episodes: usize, seed: u64) -> f64 {
    let start = held_out_seed(seed);
    let solved = (0..episodes as u64)
        .filter(|k| plan_within_limit(&spec.generate(start + k)).is_some())
        .count();
    solved as f64 / episodes.max(1) as f64
}

/// FIRL(O+R) from one demonstration on `spec`, over all seeds: (success, reward, optimum).
fn firl_seeds(
    cfg: &ReproduceConfig,
    pool: &[Skill],
    spec: &TaskSpec,
    opts: &FirlOptions,
    demos: usize,
) -> Result<Vec<(FirlRun, f64)>> {
    (0..cfg.seeds as u64)
        .map(|s| {
            let run = firl_run(pool, spec, demos, s, opts, cfg.episodes)?;
            Ok((run, optimum(spec, cfg.episodes, s)))
        })
        .collect()
}

/// The outcome columns shared by every table: avg reward ± std, success % ± std, the
/// instructor's optimum % and success as a share of it (all over seeds).
fn outcome_cells(evals: &[&EvalResult], optimum: &[f64]) -> Vec<String> {
    let succ: Vec<f64> = evals.iter().map(|e| e.success_rate).collect();
    let rew: Vec<f64> = evals.iter().map(|e| e.mean_return).collect();
    let of_opt: Vec<f64> = succ
        .iter()
        .zip(optimum)
        .map(|(s, o)| s / o.max(1e-9))
        .collect();
    vec![
        pm(&rew),
        pct(&succ),
        format!("{:.1}", 100.0 * mean_std(optimum).0),
        format!("{:.1}", 100.0 * mean_std(&of_opt).0),
    ]
}

fn success_row(name: &str, runs: &[(FirlRun, f64)], extra: &str) -> Vec<String> {
    let evals: Vec<&EvalResult> = runs.iter().map(|(r, _)| &r.eval).collect();
    let opt: Vec<f64> = runs.iter().map(|(_, o)| *o).collect();
    [
        vec![name.to_string(), extra.to_string()],
        outcome_cells(&evals, &opt),
    ]
    .concat()
}

pub fn ablation(cfg: &ReproduceConfig, pool: &[Skill]) -> Result<Table> {
    let spec = paper_task();
    let mut t = Table::new(
        "Ablation: FIRL variants × demonstrations (3-door task)",
        &[
            "variant",
            "demos",
            "avg reward ± std",
            "success % ± std",
            "epochs to fit decisive steps",
            "fit epochs",
            "fit ms",
        ],
    );
    let variants = [(false, false), (true, false), (false, true), (true, true)];
    let mut bars: Vec<(String, Vec<f64>)> = (1..=cfg.max_demos)
        .map(|d| {
            (
                format!("{d} demo{}", if d > 1 { "s" } else { "" }),
                Vec::new(),
            )
        })
        .collect();
    let mut all_runs = Vec::new();
    for (minimize, reward) in variants {
        let opts = ablation_variant(minimize, reward);
        for demos in 1..=cfg.max_demos {
            let runs: Vec<FirlRun> = (0..cfg.seeds as u64)
                .map(|s| firl_run(pool, &spec, demos, s, &opts, cfg.episodes))
                .collect::<Result<_>>()?;
            all_runs.extend(runs.iter().cloned());
            let rew: Vec<f64> = runs.iter().map(|r| r.eval.mean_return).collect();
            let succ: Vec<f64> = runs.iter().map(|r| r.eval.success_rate).collect();
            let reached: Vec<f64> = runs
                .iter()
                .filter_map(|r| r.fit.epochs_to_decisive.map(|e| e as f64))
                .collect();
            let epochs: Vec<f64> = runs.iter().map(|r| r.fit.epochs as f64).collect();
            let ms: Vec<f64> = runs.iter().map(|r| r.fit.wall_ms).collect();
            bars[demos - 1].1.push(mean_std(&rew).0);
            t.row(vec![
                variant_name(minimize, reward).into(),
                demos.to_string(),
                pm(&rew),
                pct(&succ),
                if reached.len() == runs.len() {
                    format!("{:.0}", mean_std(&reached).0)
                } else {
                    format!(
                        "{:.0} ({} of {} runs never)",
                        mean_std(&reached).0,
                        runs.len() - reached.len(),
                        runs.len()
                    )
                },
                format!("{:.0}", mean_std(&epochs).0),
                format!("{:.1}", mean_std(&ms).0),
            ]);
        }
    }
    let legend: Vec<String> = variants
        .iter()
        .map(|&(m, r)| variant_name(m, r).to_string())
        .collect();
    plots::bar_chart(
        &cfg.out.join("ablation.png"),
        "Ablation: average reward (3-door task)",
        "average reward",
        &legend,
        &bars,
    )?;
    t.notes.push(gate_note(all_runs.iter()));
    t.notes.push("Epochs to fit decisive steps: first epoch at which the controller's greedy skill matches the demonstrator on every rewarded step (the same criterion for all variants, since L and L' are not on one scale).".into());
    Ok(t)
}

pub fn auto_minimization(cfg: &ReproduceConfig, pool: &[Skill]) -> Result<Table> {
    let spec = paper_task();
    let mut t = Table::new(
        "Automatic observation minimization vs hand-picked s^m (3-door task, 1 demo, L')",
        &[
            "controller input",
            "features picked (per seed)",
            "avg reward ± std",
            "success % ± std",
            "optimum %",
            "of optimum %",
        ],
    );
    let hand = FirlOptions::default();
    let auto = FirlOptions {
        input: InputChoice::Automatic { max_features: 4 },
        ..FirlOptions::default()
    };
    let runs = firl_seeds(cfg, pool, &spec, &hand, 1)?;
    let mut row = success_row(
        "hand-picked s^m",
        &runs,
        "door_open.red, door_open.blue, door_open.yellow",
    );
    row.remove(1);
    row.insert(1, "door_open.{red,blue,yellow} (task order)".into());
    t.row(row);
    let mut gated: Vec<FirlRun> = runs.iter().map(|(r, _)| r.clone()).collect();
    let runs = firl_seeds(cfg, pool, &spec, &auto, 1)?;
    gated.extend(runs.iter().map(|(r, _)| r.clone()));
    t.notes.push(gate_note(gated.iter()));
    let picked: Vec<String> = runs
        .iter()
        .map(|(r, _)| r.selected.clone().unwrap_or_default().join("+"))
        .collect();
    t.row(success_row(
        "automatic (greedy, ≤ 4 of 11 features)",
        &runs,
        &picked.join("; "),
    ));
    Ok(t)
}

pub fn harder(cfg: &ReproduceConfig, pool: &[Skill]) -> Result<Table> {
    let mut t = Table::new(
        "Harder than the paper: FIRL(O+R) from 1 demo",
        &[
            "task",
            "max steps",
            "avg reward ± std",
            "success % ± std",
            "optimum %",
            "of optimum %",
        ],
    );
    let mut tasks: Vec<(String, TaskSpec)> = Vec::new();
    let order = |cs: &[Color]| TaskSpec::open_doors(cs.to_vec());
    use Color::*;
    tasks.push(("4 doors, 9×9".into(), order(&[Red, Blue, Yellow, Green])));
    if !cfg.quick {
        tasks.push((
            "6 doors, 9×9".into(),
            order(&[Purple, Red, Grey, Blue, Yellow, Green]),
        ));
        let mut big = paper_task();
        big.size = 11;
        tasks.push(("3 doors, 11×11".into(), big));
        let mut distract = paper_task();
        if let TaskKind::OpenDoors { distractors, .. } = &mut distract.kind {
            *distractors = 2;
        }
        tasks.push(("3 doors + 2 distractor doors, 9×9".into(), distract));
    }
    let mut gated = Vec::new();
    for (name, spec) in tasks {
        spec.validate()
            .map_err(anyhow::Error::msg)
            .context(name.clone())?;
        let runs = firl_seeds(cfg, pool, &spec, &FirlOptions::default(), 1)?;
        t.row(success_row(&name, &runs, &spec.max_steps().to_string()));
        gated.extend(runs.into_iter().map(|(r, _)| r));
    }
    t.notes.push(gate_note(gated.iter()));
    Ok(t)
}

/// Runs everything `cfg` asks for and writes the results folder.
pub fn run(cfg: &ReproduceConfig, on_table: &mut dyn FnMut(&Table)) -> Result<Reproduction> {
    let pool = cfg.skills.load()?;
    let compare = cfg
        .compare_skills
        .iter()
        .map(SkillPool::load)
        .collect::<Result<Vec<_>>>()?;
    let configuration = serde_json::to_string(cfg)?;
    report::reproduce(
        &cfg.out,
        "firl reproduce results",
        &configuration,
        on_table,
        |results| {
            results.table("table2", table2(cfg, &pool, &compare)?)?;
            results.table("ablation", ablation(cfg, &pool)?)?;
            results.table("auto_minimization", auto_minimization(cfg, &pool)?)?;
            results.table("harder", harder(cfg, &pool)?)
        },
    )
}
