//! FIRL in the buttons world: a controller over the six press skills, fitted from one
//! instructor demonstration whose actions are not any skill's (its own gain and speed, and
//! seeded noise), matching actions by their distance in units of each action dimension's
//! range (the threshold `‖a_i − a^d‖ ≤ ε` or the graded `max(0, 1 − ‖a_i − a^d‖/ε)`). The
//! world's Table 2 is in [`crate::reproduce::buttons`].

use super::skills::{EVAL_SEED, load_skill};
use crate::demo::DemoStep;
use crate::demo::{self, DemoFile};
use crate::env::Color;
use crate::learn::firl::play::evaluate_controller;
use crate::learn::firl::{FirlModel, FirlOptions, MatchKernel, StepWeighting, fit_model};
use crate::learn::ppo::gaussian::GreedyEval;
use crate::policy::Skill;
use crate::robot::instructor::demonstrate;
use crate::robot::task::TaskSpec;
use crate::world::Buttons;
use anyhow::{Context, Result};
use std::path::Path;

/// ε of the threshold indicator for the buttons world, the best of the ε sweep on its
/// selection episodes (`firl reproduce --world buttons`, which picks ε afresh each run): the
/// demonstrator's actions differ from any skill's by its own gain and speed cap and σ = 0.15
/// noise on the velocity, so a threshold near the default 0.1 matches almost no step.
pub const BUTTONS_EPSILON: f32 = 0.7;
/// The loss of the buttons world's headline FIRL row.
pub const BUTTONS_WEIGHTING: StepWeighting = StepWeighting::ReturnToGo { gamma: 0.9 };
/// The match rule `firl buttons fit` uses by default (the headline row's).
pub const BUTTONS_MATCHING: Matching = Matching {
    epsilon: Some(BUTTONS_EPSILON),
    kernel: Some(MatchKernel::Graded),
};

/// The six press skills, in `Color::ALL` order, from `<dir>/<colour>/`; the default
/// `skills/robot` outside a checkout is the copy compiled into firl (the same packages), so
/// `firl reproduce --world buttons` runs from any directory as the grid world's does.
pub fn load_pool(dir: &Path) -> Result<Vec<Skill>> {
    if dir == Path::new(crate::policy::builtin::BUTTONS_DIR) && !dir.is_dir() {
        return crate::policy::builtin::buttons_packages()?
            .into_iter()
            .map(Skill::new)
            .collect();
    }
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

/// How demonstrated actions are matched to the skills': radius ε and kernel, or (`None`)
/// the service's automatic rule (`learn::firl::evidence`).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Matching {
    pub epsilon: Option<f32>,
    pub kernel: Option<MatchKernel>,
}

impl Matching {
    /// What a task that leaves ε to the service gets.
    pub const AUTOMATIC: Matching = Matching {
        epsilon: None,
        kernel: None,
    };

    pub fn explicit(epsilon: f32, kernel: MatchKernel) -> Matching {
        Matching {
            epsilon: Some(epsilon),
            kernel: Some(kernel),
        }
    }
}

impl std::fmt::Display for Matching {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match (self.epsilon, self.kernel) {
            (Some(e), k) => write!(f, "{} ε = {e}", k.unwrap_or_default().name()),
            (None, Some(k)) => write!(f, "{} ε automatic", k.name()),
            (None, None) => write!(f, "automatic (graded)"),
        }
    }
}

/// Fits a controller for `pool` from `demos` (minimal observation, `weighting`'s loss).
pub fn fit(
    pool: &[&Skill],
    demos: &DemoFile<Buttons>,
    weighting: StepWeighting,
    matching: Matching,
    seed: u64,
) -> Result<FirlModel> {
    let mut opts = FirlOptions {
        weighting,
        ..FirlOptions::default()
    };
    opts.fit.action_epsilon = matching.epsilon;
    opts.fit.action_match = matching.kernel;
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
    evaluate_controller(
        pool,
        model,
        |row| minimal_from_row(&order, row),
        |s| spec.generate(s),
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

/// `firl buttons fit`: the match table with its distances, the fit and its held-out success.
// Long (~110 lines): the command's output in the order it prints (match table, choices,
// fit, evaluation); each part is a few lines of formatting over the same fit.
pub fn print_fit(
    spec: &TaskSpec,
    skills: &Path,
    demonstrations: usize,
    seed: u64,
    matching: Matching,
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
    let demos = demo::record::<Buttons>(spec, demonstrations, seed)?;
    anyhow::ensure!(
        !demos.demonstrations.is_empty(),
        "the instructor solved none of the {demonstrations} episodes"
    );
    let steps: Vec<&[DemoStep]> = demos
        .demonstrations
        .iter()
        .map(|d| d.steps.as_slice())
        .collect();
    let mut opts = FirlOptions {
        weighting,
        ..FirlOptions::default()
    };
    opts.fit.action_epsilon = matching.epsilon;
    opts.fit.action_match = matching.kernel;
    let (evidence, demo_actions) = crate::learn::firl::agent::pool_evidence(&pool, &steps, &opts)?;
    let table = evidence.match_table(&demo_actions);
    let names: Vec<String> = pool
        .iter()
        .map(|s| format!("{:>8}", s.name().trim_start_matches("press-")))
        .collect();
    println!(
        "step  s^m    reward  demonstrated action       distance to each skill's action (* within ε = {:.3}, {} indicator{})",
        evidence.epsilon(),
        evidence.indicator(),
        if matching.epsilon.is_none() {
            ", automatic"
        } else {
            ""
        }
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
    let mut model = fit(&pool, &demos, weighting, matching, seed)?;
    model.quality.judge(&opts.fit.gate, false);
    println!(
        "fit report: ε {:.3} ({}); quality gate {}",
        model.quality.epsilon,
        model.quality.epsilon_rule,
        match model.quality.refusal() {
            None => "passed".to_string(),
            Some(r) => r,
        }
    );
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
