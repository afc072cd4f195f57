//! FIRL in the buttons world: a controller over the six press skills, fitted from one
//! instructor demonstration whose actions are not any skill's (its own gain and speed, and
//! seeded noise), with the match indicator `‖a_i − a^d‖ ≤ ε` in units of each action
//! dimension's range; and the world's Table 2 (`firl reproduce --world buttons`).

use super::demo::{self, DemoFile};
use super::instructor::demonstrate;
use super::skills::{BcConfig, EVAL_SEED, behaviour_cloning, evaluate, flat_ppo, load_skill};
use super::task::TaskSpec;
use crate::demo::DemoStep;
use crate::env::Color;
use crate::learn::firl::{ControllerInput, FirlModel, FirlOptions, StepWeighting, fit_model};
use crate::learn::gaussian_ppo::GreedyEval;
use crate::policy::{Observation, Skill, SkillAction, argmax};
use anyhow::{Context, Result};
use std::fmt::Write as _;
use std::path::{Path, PathBuf};

/// The six press skills, in `Color::ALL` order, from `<dir>/<colour>/`.
pub fn load_pool(dir: &Path) -> Result<Vec<Skill>> {
    Color::ALL
        .iter()
        .map(|c| {
            let (package, _) = load_skill(&dir.join(c.name()))?;
            Skill::new(package)
        })
        .collect::<Result<_>>()
        .with_context(|| format!("loading the buttons-world pool from {}", dir.display()))
}

/// The minimal observation `s^m` (the pressed flags of `order`) read off an observation row
/// (`robot::OBS_NAMES`: colour c's pressed flag is value `5 + 4c`).
pub fn minimal_from_row(order: &[Color], row: &[f32]) -> Vec<f32> {
    order.iter().map(|c| row[5 + 4 * c.index()]).collect()
}

/// Fits a controller for `pool` from `demos` (reward-augmented loss, minimal observation,
/// `epsilon` as the match threshold).
pub fn fit(
    pool: &[&Skill],
    demos: &DemoFile,
    weighting: StepWeighting,
    epsilon: f32,
    seed: u64,
) -> Result<FirlModel> {
    let mut opts = FirlOptions {
        weighting,
        ..FirlOptions::default()
    };
    opts.fit.action_epsilon = epsilon;
    opts.fit.seed = seed;
    let steps: Vec<&[DemoStep]> = demos
        .demonstrations
        .iter()
        .map(|d| d.steps.as_slice())
        .collect();
    fit_model(pool, &steps, &opts)
}

/// Greedy success of FIRL on `episodes` episodes of `spec` from `seed`: the controller weighs
/// the skills on `s^m`, the heaviest skill acts.
pub fn evaluate_firl(
    pool: &[&Skill],
    model: &FirlModel,
    spec: &TaskSpec,
    episodes: usize,
    seed: u64,
) -> GreedyEval {
    let order = spec.order();
    let k = pool.len();
    assert!(matches!(model.input, ControllerInput::Minimal { .. }));
    evaluate(
        &mut |rows, n| {
            let len = rows.len() / n.max(1);
            let inputs: Vec<f32> = rows
                .chunks_exact(len)
                .flat_map(|row| minimal_from_row(&order, row))
                .collect();
            let w = model.weights(&inputs, n);
            let choice: Vec<usize> = w.chunks_exact(k).map(argmax).collect();
            let mut actions = vec![0f32; n * super::ACTION_LEN];
            for (s, skill) in pool.iter().enumerate() {
                let members: Vec<usize> = (0..n).filter(|&b| choice[b] == s).collect();
                if members.is_empty() {
                    continue;
                }
                let obs: Vec<Observation> = members
                    .iter()
                    .map(|&b| Observation::Vector(rows[b * len..(b + 1) * len].to_vec()))
                    .collect();
                let refs: Vec<&Observation> = obs.iter().collect();
                for (&b, a) in members.iter().zip(skill.act(&refs)) {
                    let SkillAction::Continuous(a) = a else {
                        unreachable!("buttons-world skills act continuously")
                    };
                    actions[b * super::ACTION_LEN..(b + 1) * super::ACTION_LEN].copy_from_slice(&a);
                }
            }
            actions
        },
        spec,
        episodes,
        seed,
    )
}

/// The instructor's own success on the same episodes (its noise seeded by the episode).
pub fn evaluate_instructor(spec: &TaskSpec, episodes: usize, seed: u64) -> f64 {
    let solved = (0..episodes)
        .filter(|&i| {
            let s = seed.wrapping_add(i as u64);
            demonstrate(spec.generate(s), s).0.is_success()
        })
        .count();
    solved as f64 / episodes.max(1) as f64
}

/// `firl robot fit`: the match table with its distances, the fit and its held-out success.
pub fn print_fit(
    spec: &TaskSpec,
    skills: &Path,
    demonstrations: usize,
    seed: u64,
    epsilon: f32,
    loss: &str,
    episodes: usize,
) -> Result<()> {
    let weighting = match loss {
        "return-to-go" => BUTTONS_WEIGHTING,
        "plain" => StepWeighting::Uniform,
        "reward" => StepWeighting::Reward,
        other => anyhow::bail!("--loss: {other:?} is not return-to-go, plain or reward"),
    };
    let skills = load_pool(skills)?;
    let pool: Vec<&Skill> = skills.iter().collect();
    let demos = demo::record(spec, demonstrations, seed);
    anyhow::ensure!(
        !demos.demonstrations.is_empty(),
        "the instructor solved none of the {demonstrations} episodes"
    );
    let steps: Vec<&[DemoStep]> = demos
        .demonstrations
        .iter()
        .map(|d| d.steps.as_slice())
        .collect();
    let table = crate::learn::firl::match_table(&pool, &steps, epsilon)?;
    let names: Vec<String> = pool
        .iter()
        .map(|s| format!("{:>8}", s.name().trim_start_matches("press-")))
        .collect();
    println!(
        "step  s^m    reward  demonstrated action       distance to each skill's action (* within ε = {epsilon})"
    );
    println!("{:<46}{}", "", names.join(" "));
    let mut t = 0;
    for (d, demo) in steps.iter().enumerate() {
        for (k, step) in demo.iter().enumerate() {
            let a = step.action.continuous().unwrap_or(&[]);
            let cells: Vec<String> = table
                .distance_row(t)
                .iter()
                .enumerate()
                .map(|(i, dist)| {
                    format!(
                        "{dist:>7.3}{}",
                        if table.is_match(t, i) { "*" } else { " " }
                    )
                })
                .collect();
            let minimal: String = step
                .minimal_obs
                .iter()
                .map(|v| if *v > 0.5 { '1' } else { '0' })
                .collect();
            println!(
                "{d}:{k:<3} {minimal:<6} {:>5.1}  [{:>6.3} {:>6.3} {:>6.3}]  {}",
                step.reward,
                a.first().copied().unwrap_or(f32::NAN),
                a.get(1).copied().unwrap_or(f32::NAN),
                a.get(2).copied().unwrap_or(f32::NAN),
                cells.join(" ")
            );
            t += 1;
        }
    }
    let model = fit(&pool, &demos, weighting, epsilon, seed)?;
    println!(
        "fit ({}): {} epochs, final loss {:.3e}, matched {:.1}% of steps, skill coverage {:.1}%",
        weighting.name(),
        model.report.epochs,
        model.report.final_loss,
        100.0 * model.report.matched_fraction,
        100.0 * model.coverage
    );
    let eval = evaluate_firl(&pool, &model, spec, episodes, EVAL_SEED);
    println!(
        "eval: success {:.1}% over {episodes} held-out episodes (seeds {EVAL_SEED}..), mean length {:.1}, {} timeouts, {} wrong buttons",
        100.0 * eval.success_rate,
        eval.mean_length,
        eval.timeouts,
        eval.wrong_ends
    );
    Ok(())
}

/// Settings of the buttons world's reproduction.
#[derive(Clone, Debug)]
pub struct ReproduceConfig {
    pub skills: PathBuf,
    pub out: PathBuf,
    pub seeds: usize,
    pub episodes: usize,
    pub ppo_steps: u64,
    pub epsilons: Vec<f32>,
    /// ε of Table 2's FIRL rows.
    pub epsilon: f32,
}

/// ε of the buttons world's Table 2, chosen on the sweep's selection episodes (never the
/// table's): the demonstrator's actions differ from any skill's by its own gain and speed cap
/// and σ = 0.15 noise on the velocity, so a threshold near the default 0.1 matches almost no
/// step, and at 0.2–0.5 some demonstrations leave a wrong skill matching a stage about as
/// often as the right one (`docs/reproduce-full/buttons/results.md`).
pub const BUTTONS_EPSILON: f32 = 0.7;
/// The loss of the buttons world's headline FIRL row (see `reproduce`).
pub const BUTTONS_WEIGHTING: StepWeighting = StepWeighting::ReturnToGo { gamma: 0.9 };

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
            epsilon: BUTTONS_EPSILON,
        }
    }
}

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

/// One FIRL run: demonstration of seed `demo_seed`, fit, held-out evaluation.
struct FirlRun {
    success: f64,
    matched: f64,
    coverage: f64,
}

#[allow(clippy::too_many_arguments)]
fn firl_run(
    pool: &[&Skill],
    spec: &TaskSpec,
    (demo_seed, eval_seed): (u64, u64),
    demonstrations: usize,
    weighting: StepWeighting,
    epsilon: f32,
    episodes: usize,
) -> Result<FirlRun> {
    let demos = demo::record(spec, demonstrations, demo_seed);
    anyhow::ensure!(
        demos.demonstrations.len() == demonstrations,
        "the instructor failed a demonstration episode from {demo_seed}"
    );
    let model = fit(pool, &demos, weighting, epsilon, demo_seed)?;
    let eval = evaluate_firl(pool, &model, spec, episodes, eval_seed);
    Ok(FirlRun {
        success: eval.success_rate,
        matched: model.report.matched_fraction,
        coverage: model.coverage,
    })
}

/// Table 2 of the buttons world and an ε sweep, as Markdown (`results.md`) and CSV; returns
/// the Markdown.
pub fn reproduce(cfg: &ReproduceConfig) -> Result<String> {
    let skills = load_pool(&cfg.skills)?;
    let pool: Vec<&Skill> = skills.iter().collect();
    let spec = TaskSpec::press_buttons(vec![Color::Red, Color::Green, Color::Blue]);
    let started = std::time::Instant::now();
    let mut md = String::new();
    writeln!(
        md,
        "# Buttons world: {spec}\n\n{} seeds × {} held-out episodes (seeds {}+100000·s); one instructor demonstration per seed (episode seed 1000+97·s). Pool: the six press skills in {}.\n",
        cfg.seeds,
        cfg.episodes,
        EVAL_SEED,
        cfg.skills.display()
    )?;
    let variants = [
        ("FIRL (O + return-to-go, γ 0.9)", 1, BUTTONS_WEIGHTING),
        ("FIRL (O, plain L)", 1, StepWeighting::Uniform),
        ("FIRL (O+R, the paper's L')", 1, StepWeighting::Reward),
        ("FIRL (O + return-to-go, γ 0.9)", 2, BUTTONS_WEIGHTING),
    ];
    let mut firl: Vec<Vec<f64>> = vec![Vec::new(); variants.len()];
    let mut matched: Vec<Vec<f64>> = vec![Vec::new(); variants.len()];
    let mut instructor = Vec::new();
    for s in 0..cfg.seeds {
        for (v, (_, demos, weighting)) in variants.iter().enumerate() {
            let run = firl_run(
                &pool,
                &spec,
                seeds_of(s),
                *demos,
                *weighting,
                cfg.epsilon,
                cfg.episodes,
            )?;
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
            let demos = demo::record(&spec, n, demo_seed);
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
    let pct = |v: &[f64]| {
        let (m, sd) = mean_std(v);
        format!("{:.1} ± {:.1}", 100.0 * m, 100.0 * sd)
    };
    let (firl_mean, _) = mean_std(&firl[0]);
    let (instr_mean, _) = mean_std(&instructor);
    writeln!(md, "## Table 2\n")?;
    writeln!(
        md,
        "| method | demonstrations | env steps (controller) | success % | matched steps % |"
    )?;
    writeln!(md, "|---|---|---|---|---|")?;
    for (v, (name, demos, _)) in variants.iter().enumerate() {
        writeln!(
            md,
            "| {name}, ε = {} | {demos} | 0 | {} | {} |",
            cfg.epsilon,
            pct(&firl[v]),
            pct(&matched[v])
        )?;
    }
    writeln!(
        md,
        "| flat PPO (Gaussian) | 0 | {} | {} | |",
        cfg.ppo_steps,
        pct(&ppo)
    )?;
    writeln!(md, "| BC | 1 | 0 | {} | |", pct(&bc1))?;
    writeln!(md, "| BC | 5 | 0 | {} | |", pct(&bc5))?;
    writeln!(
        md,
        "| instructor (scripted, noisy) | – | – | {} | |",
        pct(&instructor)
    )?;
    writeln!(
        md,
        "\nFIRL (O + return-to-go) reaches {:.1}% of the instructor's success (bar 90%). The paper's L' weighs only rewarded steps, here the presses: the instructor stops and then presses, the skills press while still moving, so at a press no skill of the right colour is within ε and L' learns nothing useful; weighting the steps that lead to a reward (return-to-go) or all steps (L) keeps the indicator's information.\n",
        100.0 * firl_mean / instr_mean.max(1e-9),
    )?;
    let mut csv = String::from("method,seed,success\n");
    for (name, v) in [
        ("firl_return_to_go", &firl[0]),
        ("firl_plain", &firl[1]),
        ("firl_reward", &firl[2]),
        ("firl_return_to_go_2_demos", &firl[3]),
        ("flat_ppo", &ppo),
        ("bc1", &bc1),
        ("bc5", &bc5),
        ("instructor", &instructor),
    ] {
        for (s, x) in v.iter().enumerate() {
            writeln!(csv, "{name},{s},{x}")?;
        }
    }
    writeln!(
        md,
        "## ε sweep (FIRL, one demonstration; selection episodes apart from Table 2's)\n"
    )?;
    writeln!(
        md,
        "| ε | return-to-go success % | matched steps % | steps some skill matches % | L' success % |"
    )?;
    writeln!(md, "|---|---|---|---|---|")?;
    let mut sweep_csv = String::from("epsilon,loss,seed,success,matched,coverage\n");
    for &eps in &cfg.epsilons {
        let mut cells: Vec<Vec<f64>> = vec![Vec::new(); 4];
        for s in 0..cfg.seeds {
            for (loss, weighting) in [
                ("return_to_go", BUTTONS_WEIGHTING),
                ("reward", StepWeighting::Reward),
            ] {
                match firl_run(
                    &pool,
                    &spec,
                    selection_seeds_of(s),
                    1,
                    weighting,
                    eps,
                    cfg.episodes,
                ) {
                    Ok(run) => {
                        if loss == "reward" {
                            cells[3].push(run.success);
                        } else {
                            cells[0].push(run.success);
                            cells[1].push(run.matched);
                            cells[2].push(run.coverage);
                        }
                        writeln!(
                            sweep_csv,
                            "{eps},{loss},{s},{},{},{}",
                            run.success, run.matched, run.coverage
                        )?;
                    }
                    // A threshold so tight that no skill matches a step leaves nothing to fit.
                    Err(e) => {
                        cells[if loss == "reward" { 3 } else { 0 }].push(0.0);
                        writeln!(sweep_csv, "{eps},{loss},{s},0,,")?;
                        eprintln!("ε {eps}, {loss}, seed {s}: {e:#}");
                    }
                }
            }
        }
        writeln!(
            md,
            "| {eps} | {} | {} | {} | {} |",
            pct(&cells[0]),
            pct(&cells[1]),
            pct(&cells[2]),
            pct(&cells[3])
        )?;
    }
    writeln!(
        md,
        "\n{:.0} s on this machine; command: `firl reproduce --world buttons{}`.",
        started.elapsed().as_secs_f64(),
        if cfg.seeds == 2 { " --quick" } else { "" }
    )?;
    std::fs::create_dir_all(&cfg.out)?;
    std::fs::write(cfg.out.join("results.md"), &md)?;
    std::fs::write(cfg.out.join("table2.csv"), csv)?;
    std::fs::write(cfg.out.join("epsilon_sweep.csv"), sweep_csv)?;
    Ok(md)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn minimal_observation_is_read_off_the_row() {
        let spec = TaskSpec::press_buttons(vec![Color::Blue, Color::Red, Color::Green]);
        let (_, actions) = demonstrate(spec.generate(5), 5);
        let mut ep = spec.generate(5);
        for a in &actions {
            assert_eq!(
                minimal_from_row(&spec.order(), &ep.observe()),
                ep.minimal_obs()
            );
            ep.step(a);
        }
    }
}
