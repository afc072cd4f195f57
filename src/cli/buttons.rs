//! `firl buttons …`: the buttons world's own commands (show a layout, FIRL with its match
//! table, the flat-PPO and behaviour-cloning baselines). Its skills are trained and evaluated
//! by `firl train-skill --world buttons` and `firl eval-skill` (`cli::train`).

use crate::cli::TaskArgs;
use crate::demo::{self, DemoFile};
use crate::learn::buttons::skills::{BcConfig, behaviour_cloning, flat_ppo};
use crate::learn::ppo::gaussian::GreedyEval;
use crate::robot::{OBS_LEN, OBS_NAMES};
use crate::world::Buttons;
use anyhow::{Result, bail};
use clap::Subcommand;

#[derive(Subcommand, Debug)]
pub enum ButtonsCommand {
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
        #[arg(long, value_parser = super::ranges::count::<u64>, default_value_t = 1_000_000)]
        steps: u64,
        #[arg(long, default_value_t = 0)]
        seed: u64,
        #[arg(long, value_parser = super::ranges::count::<usize>, default_value_t = 1000)]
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
        #[arg(long, value_parser = super::ranges::count::<usize>, default_value_t = 1)]
        demos: usize,
        #[arg(long, default_value_t = 1000)]
        seed: u64,
        /// Match radius ε (in units of each action dimension's range) [default: the
        /// service's automatic rule, chosen from the demonstrations and the pool].
        #[arg(long, value_parser = super::ranges::positive::<f32>)]
        epsilon: Option<f32>,
        /// Match indicator: threshold (1 within ε, the paper's) or graded (1 − d/ε within ε)
        /// [default: graded with the automatic ε, threshold with --epsilon].
        #[arg(long)]
        indicator: Option<String>,
        /// Loss: return-to-go (γ 0.9), plain (L) or reward (the paper's L').
        #[arg(long, default_value = "return-to-go")]
        loss: String,
        #[arg(long, value_parser = super::ranges::count::<usize>, default_value_t = 200)]
        episodes: usize,
    },
    /// Baseline: behaviour cloning of instructor demonstrations (MSE on the actions from the
    /// full observation); prints its held-out success.
    Bc {
        #[command(flatten)]
        task: TaskArgs,
        /// Demonstrations to learn from (seeds `seed`, `seed + 1`, …).
        #[arg(long, value_parser = super::ranges::count::<usize>, default_value_t = 1)]
        demos: usize,
        #[arg(long, default_value_t = 0)]
        seed: u64,
        #[arg(long, value_parser = super::ranges::count::<usize>, default_value_t = 200)]
        epochs: usize,
        #[arg(long, value_parser = super::ranges::count::<usize>, default_value_t = 1000)]
        episodes: usize,
    },
}

/// A greedy evaluation as one line.
pub(crate) fn eval_line(e: &GreedyEval) -> String {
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

pub fn run(cmd: ButtonsCommand) -> Result<()> {
    match cmd {
        ButtonsCommand::Show { task, seed } => {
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
        ButtonsCommand::FlatPpo {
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
        ButtonsCommand::Fit {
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
        ButtonsCommand::Bc {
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
