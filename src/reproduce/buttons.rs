//! The buttons world's Table 2 and its ε sweep (`firl reproduce --world buttons`).
//!
//! The sweep runs first, on selection episodes apart from the table's; each indicator's ε for
//! the table is the one the sweep found best, so the table never chooses on the episodes it
//! reports.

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
use std::fmt::Write as _;
use std::path::PathBuf;

/// Settings of the buttons world's reproduction.
#[derive(Clone, Debug)]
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

fn mean_std(v: &[f64]) -> (f64, f64) {
    let n = v.len().max(1) as f64;
    let mean = v.iter().sum::<f64>() / n;
    let var = v.iter().map(|x| (x - mean).powi(2)).sum::<f64>() / n;
    (mean, var.sqrt())
}

fn pct(v: &[f64]) -> String {
    let (m, sd) = mean_std(v);
    format!("{:.1} ± {:.1}", 100.0 * m, 100.0 * sd)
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

/// The ε sweep on selection episodes: Markdown rows, CSV, and each indicator's best ε for
/// the return-to-go loss (the first of equals).
fn sweep(cfg: &ReproduceConfig, runner: &Runner) -> Result<(String, String, [Matching; 2])> {
    let mut md = String::new();
    writeln!(
        md,
        "## ε sweep (FIRL, one demonstration; selection episodes apart from Table 2's)\n"
    )?;
    writeln!(
        md,
        "| ε | threshold: success % | threshold: matched steps % | graded: success % | graded: matched steps % | steps some skill matches % | L' (threshold) success % |"
    )?;
    writeln!(md, "|---|---|---|---|---|---|---|")?;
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
    writeln!(
        md,
        "| automatic (the service's default) | | | {} | {} | {} | |",
        pct(&automatic[0].success),
        pct(&automatic[0].matched),
        pct(&automatic[0].coverage),
    )?;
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
        writeln!(
            md,
            "| {epsilon} | {} | {} | {} | {} | {} | {} |",
            pct(&cells[0].success),
            pct(&cells[0].matched),
            pct(&cells[1].success),
            pct(&cells[1].matched),
            pct(&cells[0].coverage),
            pct(&cells[2].success)
        )?;
    }
    Ok((md, csv, best.map(|(_, m)| m)))
}

/// Table 2 of the buttons world and the ε sweep, as Markdown (`results.md`) and CSV; returns
/// the Markdown.
pub fn reproduce(cfg: &ReproduceConfig) -> Result<String> {
    let skills = load_pool(&cfg.skills)?;
    let pool: Vec<&Skill> = skills.iter().collect();
    let spec = TaskSpec::press_buttons(vec![Color::Red, Color::Green, Color::Blue]);
    let runner = Runner {
        pool: &pool,
        spec: &spec,
        episodes: cfg.episodes,
    };
    let started = std::time::Instant::now();
    let (sweep_md, sweep_csv, [threshold, graded]) = sweep(cfg, &runner)?;
    eprintln!("sweep: threshold {threshold}, graded {graded}");

    let variants = [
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
    let mut firl: Vec<Vec<f64>> = vec![Vec::new(); variants.len()];
    let mut matched: Vec<Vec<f64>> = vec![Vec::new(); variants.len()];
    let mut instructor = Vec::new();
    for s in 0..cfg.seeds {
        for (v, (_, demos, weighting, matching)) in variants.iter().enumerate() {
            let run = runner.run(seeds_of(s), *demos, *weighting, *matching)?;
            firl[v].push(run.success);
            matched[v].push(run.matched);
        }
        instructor.push(evaluate_instructor(&spec, cfg.episodes, seeds_of(s).1));
        eprintln!(
            "seed {s}: FIRL {:.1}%, instructor {:.1}%",
            100.0 * firl[0][s],
            100.0 * instructor[s]
        );
    }
    let mut ppo = Vec::new();
    let mut bc1 = Vec::new();
    let mut bc5 = Vec::new();
    for s in 0..cfg.seeds {
        ppo.push(
            flat_ppo(&spec, cfg.ppo_steps, s as u64, cfg.episodes)
                .eval
                .success_rate,
        );
        let (demo_seed, _) = seeds_of(s);
        let bc = |n: usize| {
            let demos = demo::record::<Buttons>(&spec, n, demo_seed)
                .expect("the instructor solves the demonstration episodes");
            let cfg_bc = BcConfig {
                seed: s as u64,
                ..BcConfig::default()
            };
            behaviour_cloning(&demos, &cfg_bc, cfg.episodes)
                .eval
                .success_rate
        };
        bc1.push(bc(1));
        bc5.push(bc(5));
    }

    let mut md = String::new();
    writeln!(
        md,
        "# Buttons world: {spec}\n\n{} seeds × {} held-out episodes (seeds {}+100000·s); one instructor demonstration per seed (episode seed 1000+97·s). Pool: the six press skills in {}. Each indicator's ε is the best of the sweep below (selection episodes, never the table's).\n",
        cfg.seeds,
        cfg.episodes,
        EVAL_SEED,
        cfg.skills.display()
    )?;
    writeln!(md, "## Table 2\n")?;
    writeln!(
        md,
        "| method | indicator | demonstrations | env steps (controller) | success % | matched steps % |"
    )?;
    writeln!(md, "|---|---|---|---|---|---|")?;
    for (v, (name, demos, _, matching)) in variants.iter().enumerate() {
        writeln!(
            md,
            "| {name} | {matching} | {demos} | 0 | {} | {} |",
            pct(&firl[v]),
            pct(&matched[v])
        )?;
    }
    writeln!(
        md,
        "| flat PPO (Gaussian) | | 0 | {} | {} | |",
        cfg.ppo_steps,
        pct(&ppo)
    )?;
    writeln!(md, "| BC | | 1 | 0 | {} | |", pct(&bc1))?;
    writeln!(md, "| BC | | 5 | 0 | {} | |", pct(&bc5))?;
    writeln!(
        md,
        "| instructor (scripted, noisy) | | – | – | {} | |",
        pct(&instructor)
    )?;
    let (firl_mean, _) = mean_std(&firl[0]);
    let (instr_mean, _) = mean_std(&instructor);
    writeln!(
        md,
        "\nFIRL (O + return-to-go) from one demonstration with the service's default (automatic ε) reaches {:.1}% of the instructor's success (bar 90%).\n",
        100.0 * firl_mean / instr_mean.max(1e-9),
    )?;
    md.push_str(&sweep_md);
    writeln!(
        md,
        "\n{:.0} s on this machine; command: `firl reproduce --world buttons{}`.",
        started.elapsed().as_secs_f64(),
        if cfg.seeds == 2 { " --quick" } else { "" }
    )?;

    let mut csv = String::from("method,seed,success\n");
    for (name, v) in [
        ("firl_return_to_go_automatic", &firl[0]),
        ("firl_return_to_go_graded", &firl[1]),
        ("firl_return_to_go_threshold", &firl[2]),
        ("firl_plain_graded", &firl[3]),
        ("firl_reward_threshold", &firl[4]),
        ("firl_return_to_go_graded_2_demos", &firl[5]),
        ("flat_ppo", &ppo),
        ("bc1", &bc1),
        ("bc5", &bc5),
        ("instructor", &instructor),
    ] {
        for (s, x) in v.iter().enumerate() {
            writeln!(csv, "{name},{s},{x}")?;
        }
    }
    std::fs::create_dir_all(&cfg.out)?;
    std::fs::write(cfg.out.join("results.md"), &md)?;
    std::fs::write(cfg.out.join("table2.csv"), csv)?;
    std::fs::write(cfg.out.join("epsilon_sweep.csv"), sweep_csv)?;
    Ok(md)
}
