//! `firl train-skill` and `firl eval-skill`, for a skill of either world: open a door (the grid
//! world, categorical PPO) or press a button (the buttons world, Gaussian PPO). Flags both
//! worlds read have each world's default; a flag only one world reads is refused in the other,
//! naming it.

use super::World;
use crate::env::{Color, TaskSpec};
use crate::learn::buttons::skills as buttons;
use crate::learn::buttons::vec_env::Shaping;
use crate::learn::ppo::{CurvePoint, PpoConfig};
use crate::policy::{Skill, SkillPackage};
use anyhow::{Context, Result, bail};
use clap::Args;
use std::path::PathBuf;

#[derive(Args, Debug)]
pub struct TrainSkillArgs {
    /// Which world's skill: open the --color door (opendoors) or press the --color button
    /// (buttons).
    #[arg(long, value_enum, default_value = "opendoors")]
    pub world: World,
    /// The door (button) colour the skill opens (presses).
    #[arg(long)]
    pub color: Color,
    /// Output folder of the skill package.
    #[arg(long)]
    pub out: PathBuf,
    /// Environment steps to train for (the run stops earlier with --stop-at) [default:
    /// 3000000; buttons: 1000000].
    #[arg(long, value_parser = super::ranges::count::<u64>)]
    pub steps: Option<u64>,
    /// [default: 0; buttons: 1]
    #[arg(long)]
    pub seed: Option<u64>,
    /// Stop once a periodic greedy evaluation (--val-episodes episodes) reaches this success rate.
    #[arg(long, value_parser = super::ranges::target_rate)]
    pub stop_at: Option<f64>,
    /// Episodes of each periodic greedy evaluation (their own seeds; used to keep the best
    /// checkpoint) [default: 500; buttons: 200].
    #[arg(long, value_parser = super::ranges::count::<usize>)]
    pub val_episodes: Option<usize>,
    /// Env steps between periodic greedy evaluations (0: none, so the final weights are kept
    /// and --stop-at cannot be given) [default: 50000; buttons: 100000].
    #[arg(long)]
    pub eval_every: Option<u64>,
    /// Final greedy evaluation episodes (held-out seeds).
    #[arg(long, value_parser = super::ranges::count::<usize>, default_value_t = 1000)]
    pub eval_episodes: usize,
    /// Parallel environments per rollout [default: 32; buttons: 16].
    #[arg(long, value_parser = super::ranges::count::<usize>)]
    pub envs: Option<usize>,
    /// Adam learning rate (annealed linearly to 0).
    #[arg(long, value_parser = super::ranges::positive::<f64>, default_value_t = 1e-3)]
    pub lr: f64,
    /// Entropy bonus coefficient [default: 0.01; buttons: 0].
    #[arg(long, value_parser = super::ranges::non_negative::<f32>)]
    pub entropy_coef: Option<f32>,
    /// Discount factor. In the grid world the only reward is +1 for the door, so the discount
    /// alone makes a detour cost: a step loses 1 − gamma of the return (1% at 0.99, 5% at 0.95).
    #[arg(long, value_parser = super::ranges::share::<f32>, default_value_t = 0.99)]
    pub gamma: f32,
    /// Hidden layer widths.
    #[arg(long, value_parser = super::ranges::width, value_delimiter = ',', default_value = "64,64")]
    pub hidden: Vec<usize>,
    /// Do not print the learning curve.
    #[arg(long)]
    pub quiet: bool,
    #[command(flatten)]
    pub grid: GridTraining,
    #[command(flatten)]
    pub buttons: ButtonsTraining,
}

/// The grid world's own training flags.
#[derive(Args, Debug)]
pub struct GridTraining {
    /// Features per view cell of the shared first layer (0: plain MLP) [default: 20].
    #[arg(long, value_parser = super::ranges::width_or_none)]
    pub cell_embed: Option<usize>,
    /// Start the shared layer with random units only, not the 17 value-threshold detectors.
    #[arg(long)]
    pub no_cell_detectors: bool,
    /// Grid side including walls [default: 9].
    #[arg(long)]
    pub size: Option<usize>,
    /// Shaping for training only: subtracted from each step's reward when it returns to a state
    /// already visited in the episode (a greedy memoryless policy that does so loops forever)
    /// [default: 0].
    #[arg(long, value_parser = super::ranges::non_negative::<f32>)]
    pub revisit_penalty: Option<f32>,
    /// Share of training episodes redrawn until the target door starts out of the agent's view
    /// (0 to 1), to train the search for a door it cannot see; evaluation is unchanged
    /// [default: 0].
    #[arg(long, value_parser = super::ranges::share::<f64>)]
    pub hidden_starts: Option<f64>,
    /// The skill also reads the episode's door memory (where each door colour was last seen,
    /// relative to the agent; see docs/worlds.md "Door memory"). With --init from a skill without
    /// memory, it starts as that skill exactly (the memory's weights start at zero).
    #[arg(long)]
    pub door_memory: bool,
    /// With --door-memory, training only: each door of a training episode counts as seen
    /// before the start with this probability (0 to 1), as on a later stage of a multi-door
    /// task [default: 0].
    #[arg(long, value_parser = super::ranges::share::<f64>, requires = "door_memory")]
    pub prior_sightings: Option<f64>,
    /// With --door-memory: the skill also reads the unseen-cell counts (never-seen cells of the
    /// room ahead, right, behind and left of the agent; see docs/worlds.md "Unseen cells"). With
    /// --init from a skill without them, it starts as that skill exactly.
    #[arg(long, requires = "door_memory")]
    pub unseen_cells: bool,
    /// With --door-memory, training only: a training episode starts after the views from 1 to
    /// 4 random poses (their cells explored, their doors remembered) with this probability,
    /// as a later stage of a multi-door task starts after the earlier stages' views [default: 0].
    #[arg(long, value_parser = super::ranges::share::<f64>, requires = "door_memory")]
    pub prior_views: Option<f64>,
    /// Store the final weights rather than those of the best periodic greedy evaluation (whose
    /// episodes start without prior sightings, so they do not measure the use of the memory).
    #[arg(long)]
    pub keep_last: bool,
    /// Continue training from this skill package's weights on the last curriculum stage only;
    /// the critic starts fresh. Same --cell-embed and depth; --hidden may be wider and
    /// --door-memory/--unseen-cells may add inputs: the new units and inputs start with zero
    /// weights out of them, so the skill acts as before until training uses them.
    #[arg(long)]
    pub init: Option<PathBuf>,
    /// Updates at the start that train only the critic (useful with --init) [default: 0].
    #[arg(long)]
    pub critic_warmup: Option<usize>,
    /// Most doors of other colours in the last curriculum stage (stages: 0 from the start,
    /// up to 2 from 150k steps, up to this from 400k; evaluation uses the standard 2..=5)
    /// [default: 5].
    #[arg(long)]
    pub max_others: Option<usize>,
}

impl GridTraining {
    /// The flags given, by name.
    fn given(&self) -> Vec<&'static str> {
        [
            ("--cell-embed", self.cell_embed.is_some()),
            ("--no-cell-detectors", self.no_cell_detectors),
            ("--size", self.size.is_some()),
            ("--revisit-penalty", self.revisit_penalty.is_some()),
            ("--hidden-starts", self.hidden_starts.is_some()),
            ("--door-memory", self.door_memory),
            ("--keep-last", self.keep_last),
            ("--init", self.init.is_some()),
            ("--critic-warmup", self.critic_warmup.is_some()),
            ("--max-others", self.max_others.is_some()),
        ]
        .into_iter()
        .filter_map(|(name, given)| given.then_some(name))
        .collect()
    }
}

/// The buttons world's own training flags.
#[derive(Args, Debug)]
pub struct ButtonsTraining {
    /// Starting log standard deviation of the Gaussian policy [default: -0.5].
    #[arg(long, value_parser = super::ranges::log_std, allow_negative_numbers = true)]
    pub init_log_std: Option<f32>,
    /// Training-only shaping: reward per metre of progress toward the button [default: 1].
    #[arg(long, value_parser = super::ranges::non_negative::<f32>)]
    pub progress: Option<f32>,
}

impl ButtonsTraining {
    fn given(&self) -> Vec<&'static str> {
        [
            ("--init-log-std", self.init_log_std.is_some()),
            ("--progress", self.progress.is_some()),
        ]
        .into_iter()
        .filter_map(|(name, given)| given.then_some(name))
        .collect()
    }
}

pub fn train_skill(args: TrainSkillArgs) -> Result<()> {
    let (own, other) = match args.world {
        World::Opendoors => (
            args.buttons.given(),
            "buttons world's (this is the grid world)",
        ),
        World::Buttons => (
            args.grid.given(),
            "grid world's (this is the buttons world)",
        ),
    };
    if !own.is_empty() {
        bail!("{}: the {other}", own.join(", "));
    }
    if args.eval_every == Some(0) && args.stop_at.is_some() {
        bail!("--stop-at: it stops at a periodic evaluation, and --eval-every 0 runs none");
    }
    match args.world {
        World::Opendoors => train_grid_skill(args),
        World::Buttons => train_buttons_skill(args),
    }
}

fn train_grid_skill(args: TrainSkillArgs) -> Result<()> {
    let g = &args.grid;
    let mut eval_spec = TaskSpec::open_one_door(args.color);
    eval_spec.size = g.size.unwrap_or(eval_spec.size);
    eval_spec.validate().map_err(anyhow::Error::msg)?;
    let mut curriculum =
        crate::learn::skills::default_curriculum(&eval_spec, g.max_others.unwrap_or(5));
    let init = g.init.as_deref().map(SkillPackage::load).transpose()?;
    if init.is_some() {
        // A trained skill needs no easy stages.
        let (_, last) = curriculum.pop().expect("curriculum has stages");
        curriculum = vec![(0, last)];
    }
    for (_, spec) in &curriculum {
        spec.validate()
            .map_err(anyhow::Error::msg)
            .context("--max-others")?;
    }
    let steps = args.steps.unwrap_or(3_000_000);
    let cfg = grid_ppo_config(&args, steps);
    let bar = if args.quiet {
        indicatif::ProgressBar::hidden()
    } else {
        indicatif::ProgressBar::new(steps)
    };
    bar.set_style(
        indicatif::ProgressStyle::with_template("{bar:40} {pos}/{len} steps {per_sec} eta {eta}")
            .expect("static template"),
    );
    if !args.quiet {
        bar.suspend(|| {
            println!(
                "{:>9} {:>8} {:>8} {:>8} {:>8}  greedy",
                "steps", "secs", "return", "success", "entropy"
            )
        });
    }
    let quiet = args.quiet;
    let mut last_print = 0u64;
    let mut on_point = |p: &CurvePoint| {
        bar.set_position(p.env_steps);
        if quiet || (p.greedy.is_none() && p.env_steps < last_print + 20_000) {
            return;
        }
        last_print = p.env_steps;
        let greedy = p.greedy.as_ref().map_or(String::new(), |g| {
            format!("{:.1}% (len {:.1})", 100.0 * g.success_rate, g.mean_length)
        });
        bar.suspend(|| {
            println!(
                "{:>9} {:>8.1} {:>8.3} {:>7.1}% {:>8.3}  {greedy}",
                p.env_steps,
                p.wall_seconds,
                p.mean_return,
                100.0 * p.success_rate,
                p.entropy
            )
        });
    };
    let trained = crate::learn::skills::train_color_skill(
        &curriculum,
        &eval_spec,
        &cfg,
        init.as_ref(),
        args.eval_episodes,
        &mut on_point,
    )?;
    bar.finish_and_clear();
    trained.package.save(&args.out)?;
    std::fs::write(args.out.join("curve.csv"), curve_csv(&trained.curve))?;
    let meta = &trained.package.meta;
    let (train, eval) = (
        meta.training.as_ref().expect("set"),
        meta.eval.as_ref().expect("set"),
    );
    if let Some((steps, secs)) = trained.steps_to_target {
        println!("reached the --stop-at target at {steps} env steps after {secs:.1} s");
    }
    println!(
        "{}: {} env steps in {:.1} s ({:.0} steps/s); greedy success {:.1}% over {} fresh episodes, mean return {:.3}, mean length {:.2}; wrote {}",
        meta.name,
        train.env_steps,
        train.wall_seconds,
        train.env_steps as f64 / train.wall_seconds,
        100.0 * eval.success_rate,
        eval.episodes,
        eval.mean_return,
        eval.mean_length,
        args.out.display()
    );
    Ok(())
}

/// The grid world's PPO settings from the flags (each world's defaults where none is given).
fn grid_ppo_config(args: &TrainSkillArgs, steps: u64) -> PpoConfig {
    let g = &args.grid;
    PpoConfig {
        total_steps: steps,
        n_envs: args.envs.unwrap_or(32),
        learning_rate: args.lr,
        entropy_coef: args.entropy_coef.unwrap_or(0.01),
        gamma: args.gamma,
        hidden: args.hidden.clone(),
        cell_embed: g.cell_embed.unwrap_or(20),
        cell_detectors: !g.no_cell_detectors,
        revisit_penalty: g.revisit_penalty.unwrap_or(0.0),
        hidden_start_share: g.hidden_starts.unwrap_or(0.0),
        critic_warmup_updates: g.critic_warmup.unwrap_or(0),
        door_memory: g.door_memory,
        prior_sighting_share: g.prior_sightings.unwrap_or(0.0),
        unseen_cells: g.unseen_cells,
        prior_view_share: g.prior_views.unwrap_or(0.0),
        keep_best: !g.keep_last,
        seed: args.seed.unwrap_or(0),
        stop_at_success: args.stop_at,
        eval_every: args.eval_every.unwrap_or(50_000),
        eval_episodes: args.val_episodes.unwrap_or(500),
        ..PpoConfig::default()
    }
}

/// A grid skill's learning curve as `curve.csv`.
fn curve_csv(curve: &[CurvePoint]) -> String {
    let mut csv = String::from(
        "env_steps,wall_seconds,mean_return,success_rate,episodes,policy_loss,value_loss,entropy,greedy_success\n",
    );
    for p in curve {
        csv += &format!(
            "{},{:.3},{:.4},{:.4},{},{:.5},{:.5},{:.4},{}\n",
            p.env_steps,
            p.wall_seconds,
            p.mean_return,
            p.success_rate,
            p.episodes,
            p.policy_loss,
            p.value_loss,
            p.entropy,
            p.greedy
                .as_ref()
                .map_or(String::new(), |g| format!("{:.4}", g.success_rate))
        );
    }
    csv
}

fn train_buttons_skill(args: TrainSkillArgs) -> Result<()> {
    let spec = crate::robot::task::TaskSpec::press_one(args.color);
    let (steps, seed) = (args.steps.unwrap_or(1_000_000), args.seed.unwrap_or(1));
    let mut cfg = buttons::skill_config(seed, steps);
    cfg.n_envs = args.envs.unwrap_or(cfg.n_envs);
    cfg.learning_rate = args.lr;
    cfg.init_log_std = args.buttons.init_log_std.unwrap_or(cfg.init_log_std);
    cfg.entropy_coef = args.entropy_coef.unwrap_or(cfg.entropy_coef);
    cfg.gamma = args.gamma;
    cfg.hidden = args.hidden.clone();
    cfg.eval_every = args.eval_every.unwrap_or(cfg.eval_every);
    cfg.stop_at_success = args.stop_at;
    let shaping = Shaping {
        progress: args.buttons.progress.unwrap_or(Shaping::default().progress),
        ..Shaping::default()
    };
    let quiet = args.quiet;
    if !quiet {
        println!("{spec}: {steps} env steps, seed {seed}");
        println!("{}", crate::learn::ppo::gaussian::CurvePoint::HEADER);
    }
    // One line per ~20k env steps and at every periodic evaluation.
    let mut printed = 0;
    let val_episodes = args.val_episodes.unwrap_or(200);
    let (out, mut record) = buttons::train_on(&spec, &cfg, &shaping, val_episodes, &mut |p| {
        if !quiet && (p.greedy.is_some() || p.env_steps >= printed + 20_000) {
            printed = p.env_steps;
            println!("{}", p.line());
        }
    });
    let eval = buttons::evaluate_net(&out.actor, &spec, args.eval_episodes, buttons::EVAL_SEED);
    record.eval = Some((spec.clone(), eval.clone()));
    let package = buttons::skill_package(args.color, out.actor_config.clone(), &out.actor);
    buttons::save_skill(&args.out, &package, &record)?;
    println!(
        "press-{}: {} env steps in {:.1} s ({:.0} steps/s), taken at {}; {}; wrote {}",
        args.color,
        out.env_steps,
        out.wall_seconds,
        out.env_steps as f64 / out.wall_seconds.max(1e-9),
        out.selected_at,
        super::buttons::eval_line(&eval),
        args.out.display()
    );
    Ok(())
}

#[derive(Args, Debug)]
pub struct EvalSkillArgs {
    /// The skill package folder.
    pub skill: PathBuf,
    /// The skill's world [default: the one its observation and action specs belong to; a
    /// skill of the other world is refused].
    #[arg(long, value_enum)]
    pub world: Option<World>,
    #[arg(long, value_parser = super::ranges::count::<usize>, default_value_t = 1000)]
    pub episodes: usize,
    /// Seed of the first episode [default: the held-out evaluation seeds used at training
    /// time: 1000000000; buttons: 3000000000].
    #[arg(long)]
    pub seed: Option<u64>,
    /// Evaluate on OpenDoors with this order instead of the skill's own task (grid world).
    #[arg(long, value_delimiter = ',')]
    pub order: Option<Vec<Color>>,
}

pub fn eval_skill(args: EvalSkillArgs) -> Result<()> {
    let package = SkillPackage::load(&args.skill)?;
    let world = match (World::of_package(&package), args.world) {
        (Some(own), Some(asked)) if own != asked => bail!(
            "--world {}: {} is a skill of the {} world (it reads {:?} observations and acts {:?})",
            asked.name(),
            package.meta.name,
            own.name(),
            package.meta.observation.kind,
            package.meta.action
        ),
        (Some(own), _) => own,
        (None, _) => bail!(
            "{} acts in neither built-in world (it reads a {:?} observation of shape {:?} and acts {:?}): firl eval-skill plays the grid and buttons worlds only; serve it and evaluate it in its own environment",
            package.meta.name,
            package.meta.observation.kind,
            package.meta.observation.shape,
            package.meta.action
        ),
    };
    match world {
        World::Opendoors => eval_grid_skill(package, &args),
        World::Buttons => {
            if args.order.is_some() {
                bail!("--order: the grid world's (this is a buttons-world skill)");
            }
            eval_buttons_skill(package, &args)
        }
    }
}

fn eval_grid_skill(package: SkillPackage, args: &EvalSkillArgs) -> Result<()> {
    let spec = match &args.order {
        Some(order) => TaskSpec::open_doors(order.clone()),
        None => package.meta.eval.as_ref().map(|e| e.task.clone()).context(
            "the skill has no evaluation task in its metadata; pass --order to choose one",
        )?,
    };
    let source = match args.order {
        Some(_) => "--order",
        None => "the skill's evaluation task",
    };
    spec.validate()
        .map_err(|e| anyhow::anyhow!("{source}: {e}"))?;
    let seed = args.seed.unwrap_or(crate::learn::skills::EVAL_SEED);
    let mut agent = Skill::new(package)?;
    let r = crate::learn::eval::evaluate(&mut agent, &spec, args.episodes, seed);
    println!(
        "{}: success {:.1}% over {} episodes (seeds {}..{}), mean return {:.3} ± {:.3}, mean length {:.2}",
        agent.name(),
        100.0 * r.success_rate,
        r.episodes,
        seed,
        seed.wrapping_add(args.episodes as u64),
        r.mean_return,
        r.std_return,
        r.mean_length
    );
    Ok(())
}

fn eval_buttons_skill(package: SkillPackage, args: &EvalSkillArgs) -> Result<()> {
    let spec = match buttons::load_record(&args.skill)? {
        Some(r) => r.task,
        None => {
            let color = package
                .meta
                .name
                .strip_prefix("press-")
                .and_then(|c| c.parse::<Color>().ok())
                .context("no robot.json and the name is not press-<colour>")?;
            crate::robot::task::TaskSpec::press_one(color)
        }
    };
    let seed = args.seed.unwrap_or(buttons::EVAL_SEED);
    let e = buttons::evaluate_net(&buttons::skill_net(&package)?, &spec, args.episodes, seed);
    println!(
        "{}: {spec}: {}",
        package.meta.name,
        super::buttons::eval_line(&e)
    );
    Ok(())
}
