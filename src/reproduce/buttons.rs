//! The buttons world's Table 2 and its ε sweep (`firl reproduce --world buttons`).
//!
//! The sweep runs first, on selection episodes apart from the table's; each indicator's ε for
//! the table is the one the sweep found best, so the table never chooses on the episodes it
//! reports.

use super::report::{self, Reproduction, Table, mean_std, pct};
use crate::demo;
use crate::env::Color;
use crate::learn::buttons::firl::{
    BUTTONS_WEIGHTING, Matching, evaluate_firl, evaluate_instructor, fit, load_pool,
};
use crate::learn::buttons::skills::{BcConfig, EVAL_SEED, behaviour_cloning, flat_ppo};
use crate::learn::firl::{MatchKernel, StepWeighting};
use crate::policy::Skill;
use crate::robot::task::TaskSpec;
use crate::world::Buttons;
use anyhow::Result;
use serde::Serialize;
use std::fmt::Write as _;
use std::path::PathBuf;

/// Settings of the buttons world's reproduction.
#[derive(Clone, Debug, Serialize)]
pub struct ReproduceConfig {
    pub skills: PathBuf,
    pub out: PathBuf,
    pub seeds: usize,
    pub episodes: usize,
    pub ppo_steps: u64,
    /// The ε values the sweep tries, for each indicator.
    pub epsilons: Vec<f32>,
}

impl ReproduceConfig {
    pub fn new(quick: bool) -> ReproduceConfig {
        ReproduceConfig {
            skills: PathBuf::from("skills/robot"),
            out: PathBuf::from("results/buttons"),
            seeds: if quick { 2 } else { 5 },
            episodes: if quick { 50 } else { 200 },
            ppo_steps: if quick { 20_000 } else { 300_000 },
            epsilons: if quick {
                vec![0.1, 0.7]
            } else {
                vec![0.05, 0.1, 0.2, 0.3, 0.4, 0.5, 0.7, 1.0]
            },
        }
    }
}

const KERNELS: [MatchKernel; 2] = [MatchKernel::Threshold, MatchKernel::Graded];

/// Demonstration seeds (never evaluation seeds) and held-out evaluation seeds of run `s`.
fn seeds_of(s: usize) -> (u64, u64) {
    (1_000 + 97 * s as u64, EVAL_SEED + 100_000 * s as u64)
}

/// The ε sweep's demonstration and evaluation seeds: apart from Table 2's, so the sweep that
/// picks ε does not look at the episodes the table reports.
fn selection_seeds_of(s: usize) -> (u64, u64) {
    (
        5_000 + 97 * s as u64,
        EVAL_SEED + 50_000_000 + 100_000 * s as u64,
    )
}

/// One FIRL run: demonstration of seed `demo_seed`, fit, held-out evaluation.
struct FirlRun {
    success: f64,
    matched: f64,
    coverage: f64,
}

struct Runner<'a> {
    pool: &'a [&'a Skill],
    spec: &'a TaskSpec,
    episodes: usize,
}

impl Runner<'_> {
    fn run(
        &self,
        (demo_seed, eval_seed): (u64, u64),
        demonstrations: usize,
        weighting: StepWeighting,
        matching: Matching,
    ) -> Result<FirlRun> {
        let demos = demo::record::<Buttons>(self.spec, demonstrations, demo_seed)?;
        anyhow::ensure!(
            demos.demonstrations.len() == demonstrations,
            "the instructor failed a demonstration episode from {demo_seed}"
        );
        let model = fit(self.pool, &demos, weighting, matching, demo_seed)?;
        let eval = evaluate_firl(self.pool, &model, self.spec, self.episodes, eval_seed);
        Ok(FirlRun {
            success: eval.success_rate,
            matched: model.report.matched_fraction,
            coverage: model.coverage,
        })
    }
}

/// The sweep's cells of one (ε, indicator, loss): success, matched and coverage per seed.
#[derive(Default)]
struct Cells {
    success: Vec<f64>,
    matched: Vec<f64>,
    coverage: Vec<f64>,
}

/// The ε sweep on selection episodes: its table, its per-seed CSV, and each indicator's best
/// ε for the return-to-go loss (the first of equals).
// Long (~100 lines): the automatic row, then one row per ε, each cell accumulated as it
// runs so the table and the per-seed CSV stay in step.
fn sweep(cfg: &ReproduceConfig, runner: &Runner) -> Result<(Table, String, [Matching; 2])> {
    let mut table = Table::new(
        "ε sweep (FIRL, one demonstration; selection episodes apart from Table 2's)",
        &[
            "ε",
            "threshold: success %",
            "threshold: matched steps %",
            "graded: success %",
            "graded: matched steps %",
            "steps some skill matches %",
            "L' (threshold) success %",
        ],
    );
    let mut csv = String::from("epsilon,indicator,loss,seed,success,matched,coverage\n");
    let mut best = KERNELS.map(|kernel| (f64::NEG_INFINITY, Matching::explicit(0.0, kernel)));
    // The service's default first: ε chosen from the demonstration and the pool.
    let mut automatic = [Cells::default(), Cells::default()];
    for s in 0..cfg.seeds {
        for (weighting, cell) in [BUTTONS_WEIGHTING, StepWeighting::Reward]
            .into_iter()
            .zip(&mut automatic)
        {
            let run = runner.run(selection_seeds_of(s), 1, weighting, Matching::AUTOMATIC)?;
            cell.success.push(run.success);
            cell.matched.push(run.matched);
            cell.coverage.push(run.coverage);
            writeln!(
                csv,
                "automatic,graded,{},{s},{},{},{}",
                weighting.name(),
                run.success,
                run.matched,
                run.coverage
            )?;
        }
    }
    table.row(vec![
        "automatic (the service's default)".into(),
        String::new(),
        String::new(),
        pct(&automatic[0].success),
        pct(&automatic[0].matched),
        pct(&automatic[0].coverage),
        String::new(),
    ]);
    for &epsilon in &cfg.epsilons {
        let runs = [
            (MatchKernel::Threshold, BUTTONS_WEIGHTING),
            (MatchKernel::Graded, BUTTONS_WEIGHTING),
            (MatchKernel::Threshold, StepWeighting::Reward),
        ];
        let mut cells: Vec<Cells> = runs.iter().map(|_| Cells::default()).collect();
        for s in 0..cfg.seeds {
            for ((kernel, weighting), cell) in runs.iter().zip(&mut cells) {
                let matching = Matching::explicit(epsilon, *kernel);
                let loss = weighting.name();
                let kernel = kernel.name();
                match runner.run(selection_seeds_of(s), 1, *weighting, matching) {
                    Ok(run) => {
                        cell.success.push(run.success);
                        cell.matched.push(run.matched);
                        cell.coverage.push(run.coverage);
                        writeln!(
                            csv,
                            "{epsilon},{kernel},{loss},{s},{},{},{}",
                            run.success, run.matched, run.coverage
                        )?;
                    }
                    // A radius so small that no skill matches a step leaves nothing to fit.
                    Err(e) => {
                        cell.success.push(0.0);
                        writeln!(csv, "{epsilon},{kernel},{loss},{s},0,,")?;
                        eprintln!("ε {epsilon}, {kernel}, {loss}, seed {s}: {e:#}");
                    }
                }
            }
        }
        for (k, cell) in cells.iter().take(2).enumerate() {
            let (mean, _) = mean_std(&cell.success);
            if mean > best[k].0 {
                best[k] = (
                    mean,
                    Matching {
                        epsilon: Some(epsilon),
                        ..best[k].1
                    },
                );
            }
        }
        table.row(vec![
            epsilon.to_string(),
            pct(&cells[0].success),
            pct(&cells[0].matched),
            pct(&cells[1].success),
            pct(&cells[1].matched),
            pct(&cells[0].coverage),
            pct(&cells[2].success),
        ]);
    }
    Ok((table, csv, best.map(|(_, m)| m)))
}

/// Table 2 of the buttons world and the ε sweep, through the driver of `firl reproduce`:
/// `results.md`, `table2.csv` and `epsilon_sweep.csv` (the tables), `table2_seeds.csv` and
/// `epsilon_sweep_seeds.csv` (every run's figures).
pub fn reproduce(cfg: &ReproduceConfig, on_table: &mut dyn FnMut(&Table)) -> Result<Reproduction> {
    let skills = load_pool(&cfg.skills)?;
    let configuration = serde_json::to_string(cfg)?;
    report::reproduce(
        &cfg.out,
        "firl reproduce results: the buttons world",
        &configuration,
        on_table,
        |results| {
            let pool: Vec<&Skill> = skills.iter().collect();
            let spec = TaskSpec::press_buttons(vec![Color::Red, Color::Green, Color::Blue]);
            let runner = Runner {
                pool: &pool,
                spec: &spec,
                episodes: cfg.episodes,
            };
            let (sweep_table, sweep_csv, best) = sweep(cfg, &runner)?;
            eprintln!("sweep: threshold {}, graded {}", best[0], best[1]);
            let (table, seeds_csv) = table2(cfg, &runner, best)?;
            results.table("table2", table)?;
            results.data("table2_seeds.csv", &seeds_csv)?;
            results.table("epsilon_sweep", sweep_table)?;
            results.data("epsilon_sweep_seeds.csv", &sweep_csv)
        },
    )
}

/// Table 2's methods: name, demonstrations, loss and match rule.
type Variant = (&'static str, usize, StepWeighting, Matching);

/// Table 2 with each indicator's ε from the sweep, and its per-seed CSV.
fn table2(
    cfg: &ReproduceConfig,
    runner: &Runner,
    [threshold, graded]: [Matching; 2],
) -> Result<(Table, String)> {
    let spec = runner.spec;
    let variants: [Variant; 6] = [
        (
            "FIRL (O + return-to-go, γ 0.9)",
            1,
            BUTTONS_WEIGHTING,
            Matching::AUTOMATIC,
        ),
        (
            "FIRL (O + return-to-go, γ 0.9)",
            1,
            BUTTONS_WEIGHTING,
            graded,
        ),
        (
            "FIRL (O + return-to-go, γ 0.9)",
            1,
            BUTTONS_WEIGHTING,
            threshold,
        ),
        ("FIRL (O, plain L)", 1, StepWeighting::Uniform, graded),
        (
            "FIRL (O+R, the paper's L')",
            1,
            StepWeighting::Reward,
            threshold,
        ),
        (
            "FIRL (O + return-to-go, γ 0.9)",
            2,
            BUTTONS_WEIGHTING,
            graded,
        ),
    ];
    let mut runs = firl_runs(cfg, runner, &variants)?;
    baselines(cfg, spec, &mut runs);
    Ok((table2_table(cfg, spec, &variants, &runs), seeds_csv(&runs)?))
}

/// Every method's success per seed (and the FIRL variants' matched steps).
#[derive(Default)]
struct Table2Runs {
    firl: Vec<Vec<f64>>,
    matched: Vec<Vec<f64>>,
    instructor: Vec<f64>,
    ppo: Vec<f64>,
    bc1: Vec<f64>,
    bc5: Vec<f64>,
}

/// The FIRL variants and the instructor over every seed.
fn firl_runs(cfg: &ReproduceConfig, runner: &Runner, variants: &[Variant]) -> Result<Table2Runs> {
    let spec = runner.spec;
    let mut firl: Vec<Vec<f64>> = vec![Vec::new(); variants.len()];
    let mut matched: Vec<Vec<f64>> = vec![Vec::new(); variants.len()];
    let mut instructor = Vec::new();
    for s in 0..cfg.seeds {
        for (v, (_, demos, weighting, matching)) in variants.iter().enumerate() {
            let run = runner.run(seeds_of(s), *demos, *weighting, *matching)?;
            firl[v].push(run.success);
            matched[v].push(run.matched);
        }
        instructor.push(evaluate_instructor(spec, cfg.episodes, seeds_of(s).1));
        eprintln!(
            "seed {s}: FIRL {:.1}%, instructor {:.1}%",
            100.0 * firl[0][s],
            100.0 * instructor[s]
        );
    }
    Ok(Table2Runs {
        firl,
        matched,
        instructor,
        ..Table2Runs::default()
    })
}

/// Flat Gaussian PPO and behaviour cloning from 1 and 5 demonstrations over every seed.
fn baselines(cfg: &ReproduceConfig, spec: &TaskSpec, runs: &mut Table2Runs) {
    for s in 0..cfg.seeds {
        runs.ppo.push(
            flat_ppo(spec, cfg.ppo_steps, s as u64, cfg.episodes)
                .eval
                .success_rate,
        );
        let (demo_seed, _) = seeds_of(s);
        let bc = |n: usize| {
            let demos = demo::record::<Buttons>(spec, n, demo_seed)
                .expect("the instructor solves the demonstration episodes");
            let cfg_bc = BcConfig {
                seed: s as u64,
                ..BcConfig::default()
            };
            behaviour_cloning(&demos, &cfg_bc, cfg.episodes)
                .eval
                .success_rate
        };
        runs.bc1.push(bc(1));
        runs.bc5.push(bc(5));
    }
}

fn table2_table(
    cfg: &ReproduceConfig,
    spec: &TaskSpec,
    variants: &[Variant],
    runs: &Table2Runs,
) -> Table {
    let mut table = Table::new(
        &format!("Table 2, the buttons world: {spec}"),
        &[
            "method",
            "indicator",
            "demonstrations",
            "env steps (controller)",
            "success %",
            "matched steps %",
        ],
    );
    for (v, (name, demos, _, matching)) in variants.iter().enumerate() {
        table.row(vec![
            name.to_string(),
            matching.to_string(),
            demos.to_string(),
            "0".into(),
            pct(&runs.firl[v]),
            pct(&runs.matched[v]),
        ]);
    }
    let baseline = |name: &str, demos: &str, steps: String, success: String| {
        vec![
            name.to_string(),
            String::new(),
            demos.to_string(),
            steps,
            success,
            String::new(),
        ]
    };
    table.row(baseline(
        "flat PPO (Gaussian)",
        "0",
        cfg.ppo_steps.to_string(),
        pct(&runs.ppo),
    ));
    table.row(baseline("BC", "1", "0".into(), pct(&runs.bc1)));
    table.row(baseline("BC", "5", "0".into(), pct(&runs.bc5)));
    table.row(baseline(
        "instructor (scripted, noisy)",
        "–",
        "–".into(),
        pct(&runs.instructor),
    ));
    let (firl_mean, _) = mean_std(&runs.firl[0]);
    let (instr_mean, _) = mean_std(&runs.instructor);
    table.notes.push(format!(
        "{} seeds × {} held-out episodes (seeds {}+100000·s); one instructor demonstration per seed (episode seed 1000+97·s). Pool: the six press skills in {}. Each indicator's ε is the best of the ε sweep (selection episodes, never the table's).",
        cfg.seeds,
        cfg.episodes,
        EVAL_SEED,
        cfg.skills.display()
    ));
    table.notes.push(format!(
        "FIRL (O + return-to-go) from one demonstration with the service's default (automatic ε) reaches {:.1}% of the instructor's success (bar 90%).",
        100.0 * firl_mean / instr_mean.max(1e-9),
    ));
    table
}

/// Every run's success, one row per method and seed.
fn seeds_csv(runs: &Table2Runs) -> Result<String> {
    let mut csv = String::from("method,seed,success\n");
    for (name, v) in [
        ("firl_return_to_go_automatic", &runs.firl[0]),
        ("firl_return_to_go_graded", &runs.firl[1]),
        ("firl_return_to_go_threshold", &runs.firl[2]),
        ("firl_plain_graded", &runs.firl[3]),
        ("firl_reward_threshold", &runs.firl[4]),
        ("firl_return_to_go_graded_2_demos", &runs.firl[5]),
        ("flat_ppo", &runs.ppo),
        ("bc1", &runs.bc1),
        ("bc5", &runs.bc5),
        ("instructor", &runs.instructor),
    ] {
        for (s, x) in v.iter().enumerate() {
            writeln!(csv, "{name},{s},{x}")?;
        }
    }
    Ok(csv)
}
