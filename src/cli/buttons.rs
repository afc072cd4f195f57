//! `firl robot …`: the buttons world's commands (train and evaluate skills, record
//! demonstrations, show a layout, the flat-PPO and behaviour-cloning baselines).

use crate::cli::TaskArgs;
use crate::demo::{self, DemoFile};
use crate::env::Color;
use crate::learn::buttons::skills::{
    self, BcConfig, EVAL_SEED, behaviour_cloning, evaluate_net, flat_ppo, load_skill, save_skill,
    skill_config, skill_net, skill_package, train_on,
};
use crate::learn::buttons::vec_env::Shaping;
use crate::learn::ppo::gaussian::{CurvePoint, GreedyEval};
use crate::robot::task::TaskSpec;
use crate::robot::{OBS_LEN, OBS_NAMES};
use crate::world::Buttons;
use anyhow::{Context, Result, bail};
use clap::{Args, Subcommand};
use std::path::PathBuf;

#[derive(Subcommand, Debug)]
pub enum RobotCommand {
    /// Train a "press the <colour> button" skill (PressOne) with Gaussian PPO and write a skill
    /// package (plus robot.json with its training record and held-out evaluation).
    TrainSkill(TrainSkillArgs),
    /// Evaluate a buttons-world skill greedily on held-out PressOne episodes of its colour.
    EvalSkill {
        skill: PathBuf,
        #[arg(long, default_value_t = 1000)]
        episodes: usize,
        #[arg(long, default_value_t = EVAL_SEED)]
        seed: u64,
    },
    /// Print a seeded layout as text, with its observation.
    Show {
        #[command(flatten)]
        task: TaskArgs,
        #[arg(long, default_value_t = 0)]
        seed: u64,
    },
    /// Baseline: Gaussian PPO trained directly on the task; prints its held-out success.
    FlatPpo {
        #[command(flatten)]
        task: TaskArgs,
        #[arg(long, default_value_t = 1_000_000)]
        steps: u64,
        #[arg(long, default_value_t = 0)]
        seed: u64,
        #[arg(long, default_value_t = 1000)]
        episodes: usize,
    },
    /// FIRL from instructor demonstrations over the six press skills: prints the match table
    /// (each step's demonstrated action and its distance to every skill's action, in units of
    /// each dimension's range; `*` marks a match within ε), the fit and its held-out success.
    Fit {
        #[command(flatten)]
        task: TaskArgs,
        /// Folder with the six press skills (`<dir>/<colour>/`).
        #[arg(long, default_value = "skills/robot")]
        skills: std::path::PathBuf,
        #[arg(long, default_value_t = 1)]
        demos: usize,
        #[arg(long, default_value_t = 1000)]
        seed: u64,
        /// Match radius ε (in units of each action dimension's range) [default: the
        /// service's automatic rule, chosen from the demonstrations and the pool].
        #[arg(long)]
        epsilon: Option<f32>,
        /// Match indicator: threshold (1 within ε, the paper's) or graded (1 − d/ε within ε)
        /// [default: graded with the automatic ε, threshold with --epsilon].
        #[arg(long)]
        indicator: Option<String>,
        /// Loss: return-to-go (γ 0.9), plain (L) or reward (the paper's L').
        #[arg(long, default_value = "return-to-go")]
        loss: String,
        #[arg(long, default_value_t = 200)]
        episodes: usize,
    },
    /// Baseline: behaviour cloning of instructor demonstrations (MSE on the actions from the
    /// full observation); prints its held-out success.
    Bc {
        #[command(flatten)]
        task: TaskArgs,
        /// Demonstrations to learn from (seeds `seed`, `seed + 1`, …).
        #[arg(long, default_value_t = 1)]
        demos: usize,
        #[arg(long, default_value_t = 0)]
        seed: u64,
        #[arg(long, default_value_t = 200)]
        epochs: usize,
        #[arg(long, default_value_t = 1000)]
        episodes: usize,
    },
}

#[derive(Args, Debug)]
pub struct TrainSkillArgs {
    #[arg(long)]
    pub color: Color,
    #[arg(long, default_value_t = 1)]
    pub seed: u64,
    #[arg(long, default_value_t = 1_000_000)]
    pub steps: u64,
    #[arg(long, default_value_t = 16)]
    pub envs: usize,
    #[arg(long, default_value_t = 1e-3)]
    pub lr: f64,
    /// Starting log standard deviation of the Gaussian policy.
    #[arg(long, default_value_t = -0.5)]
    pub init_log_std: f32,
    #[arg(long, default_value_t = 0.0)]
    pub entropy_coef: f32,
    #[arg(long, value_delimiter = ',', default_value = "64,64")]
    pub hidden: Vec<usize>,
    #[arg(long, default_value_t = 100_000)]
    pub eval_every: u64,
    /// Episodes of each periodic greedy evaluation (their own seeds).
    #[arg(long, default_value_t = 200)]
    pub eval_episodes: usize,
    /// Held-out episodes of the final evaluation (from the evaluation seed).
    #[arg(long, default_value_t = 1000)]
    pub final_episodes: usize,
    /// Training-only shaping: reward per metre of progress toward the button.
    #[arg(long, default_value_t = 1.0)]
    pub progress: f32,
    /// Stop once a periodic evaluation reaches this success rate (e.g. 0.99).
    #[arg(long)]
    pub stop_at: Option<f64>,
    #[arg(long)]
    pub out: PathBuf,
}

fn eval_line(e: &GreedyEval) -> String {
    format!(
        "greedy success {:.1}% over {} held-out episodes (seeds {}..), mean return {:.3}, mean length {:.1}, {} timeouts, {} wrong buttons",
        100.0 * e.success_rate,
        e.episodes,
        e.seed,
        e.mean_return,
        e.mean_length,
        e.timeouts,
        e.wrong_ends
    )
}

pub fn run(cmd: RobotCommand) -> Result<()> {
    match cmd {
        RobotCommand::TrainSkill(args) => train_skill(args),
        RobotCommand::EvalSkill {
            skill,
            episodes,
            seed,
        } => {
            let (package, record) = load_skill(&skill)?;
            let spec = match record {
                Some(r) => r.task,
                None => {
                    let color = package
                        .meta
                        .name
                        .strip_prefix("press-")
                        .and_then(|c| c.parse::<Color>().ok())
                        .context("no robot.json and the name is not press-<colour>")?;
                    TaskSpec::press_one(color)
                }
            };
            let e = evaluate_net(&skill_net(&package)?, &spec, episodes, seed);
            println!("{}: {spec}: {}", package.meta.name, eval_line(&e));
            Ok(())
        }
        RobotCommand::Show { task, seed } => {
            let spec = task.buttons()?;
            let ep = spec.generate(seed);
            println!("{spec}, seed {seed} (# wall, letter button, capital pressed, @ agent)");
            print!("{}", ep.world.render_text(60));
            let obs = ep.observe();
            for (name, v) in OBS_NAMES.iter().zip(&obs[..OBS_LEN]) {
                println!("{name:>15} {v:>7.3}");
            }
            Ok(())
        }
        RobotCommand::FlatPpo {
            task,
            steps,
            seed,
            episodes,
        } => {
            let spec = task.buttons()?;
            let r = flat_ppo(&spec, steps, seed, episodes);
            println!(
                "flat PPO on {spec}: {} env steps in {:.0} s; {}",
                r.train_steps,
                r.wall_seconds,
                eval_line(&r.eval)
            );
            Ok(())
        }
        RobotCommand::Fit {
            task,
            skills,
            demos,
            seed,
            epsilon,
            indicator,
            loss,
            episodes,
        } => {
            let spec = task.buttons()?;
            let matching = crate::learn::buttons::firl::Matching {
                epsilon,
                kernel: indicator
                    .map(|i| i.parse())
                    .transpose()
                    .map_err(|e| anyhow::anyhow!("--indicator: {e}"))?,
            };
            crate::learn::buttons::firl::print_fit(
                &spec, &skills, demos, seed, matching, &loss, episodes,
            )
        }
        RobotCommand::Bc {
            task,
            demos,
            seed,
            epochs,
            episodes,
        } => {
            let spec = task.buttons()?;
            let file: DemoFile<Buttons> = demo::record(&spec, demos, seed)?;
            if file.demonstrations.is_empty() {
                bail!("the instructor solved none of the {demos} episodes");
            }
            let cfg = BcConfig {
                epochs,
                seed,
                ..BcConfig::default()
            };
            let r = behaviour_cloning(&file, &cfg, episodes);
            println!(
                "BC on {spec} from {} demonstrations ({} steps): {}",
                file.demonstrations.len(),
                r.train_steps,
                eval_line(&r.eval)
            );
            Ok(())
        }
    }
}

fn train_skill(args: TrainSkillArgs) -> Result<()> {
    let spec = TaskSpec::press_one(args.color);
    let cfg = crate::learn::ppo::gaussian::GaussianPpoConfig {
        n_envs: args.envs,
        learning_rate: args.lr,
        init_log_std: args.init_log_std,
        entropy_coef: args.entropy_coef,
        hidden: args.hidden.clone(),
        eval_every: args.eval_every,
        stop_at_success: args.stop_at,
        ..skill_config(args.seed, args.steps)
    };
    let shaping = Shaping {
        progress: args.progress,
        ..Shaping::default()
    };
    println!("{spec}: {} env steps, seed {}", args.steps, args.seed);
    println!("{}", CurvePoint::HEADER);
    // One line per ~20k env steps and at every periodic evaluation.
    let mut printed = 0;
    let (out, mut record) = train_on(&spec, &cfg, &shaping, args.eval_episodes, &mut |p| {
        if p.greedy.is_some() || p.env_steps >= printed + 20_000 {
            printed = p.env_steps;
            println!("{}", p.line());
        }
    });
    let eval = evaluate_net(&out.actor, &spec, args.final_episodes, skills::EVAL_SEED);
    record.eval = Some((spec.clone(), eval.clone()));
    let package = skill_package(args.color, out.actor_config.clone(), &out.actor);
    save_skill(&args.out, &package, &record)?;
    println!(
        "press-{}: {} env steps in {:.1} s ({:.0} steps/s), taken at {}; {}; wrote {}",
        args.color,
        out.env_steps,
        out.wall_seconds,
        out.env_steps as f64 / out.wall_seconds.max(1e-9),
        out.selected_at,
        eval_line(&eval),
        args.out.display()
    );
    Ok(())
}
