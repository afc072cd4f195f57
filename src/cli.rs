//! Command-line interface: subcommands and their handlers (thin: parse, call the library, print).

use crate::demo::{self, DemoFile};
use crate::env::render::{Charset, legend, render};
use crate::env::{Action, Color, Episode, Layout};
use crate::policy::Skill;
use anyhow::{Context, Result, bail};
use clap::{Args, Parser, Subcommand};
use std::path::PathBuf;

pub mod access;
pub use task_args::TaskArgs;
pub mod act;
pub mod buttons;
pub mod demos;
pub mod fit;
pub mod output;
pub mod remote;
pub mod render;
pub mod report;
pub mod rollout;
pub mod skill;
pub mod task;
pub mod task_args;
pub mod task_spec;
pub mod task_view;
pub mod teach;
pub mod train;

#[derive(Parser, Debug)]
#[command(
    name = "firl",
    version,
    about = "Fast Imitation and policy Reuse Learning: learn a multi-stage task from one demonstration by reusing a pool of skills"
)]
pub struct Cli {
    #[command(subcommand)]
    pub command: Command,
}

#[derive(Subcommand, Debug)]
pub enum Command {
    /// Run the skill-library gRPC server (firl.v1, health, reflection) until SIGINT/SIGTERM.
    Serve(ServeArgs),
    /// Operator commands on a data directory (`admin verify`: check blobs and records).
    #[command(subcommand)]
    Admin(crate::admin::AdminCommand),
    /// Client walkthrough against a running server: record an instructor demo, create a
    /// 3-door task over the built-in skills, fit it, play episodes and print the success rate.
    Quickstart(QuickstartArgs),
    /// Bearer tokens for `firl serve` (auth.tokens_file).
    #[command(subcommand)]
    Token(access::TokenCommand),
    /// Ask a server's grpc.health.v1 whether it is serving (exit status 0 if so).
    Health(access::ConnectArgs),
    /// The grid world: replay, show, statistics.
    #[command(subcommand)]
    Env(EnvCommand),
    /// Demonstrations: record them with the instructor; upload, list, delete on a server.
    #[command(subcommand)]
    Demo(DemoCommand),
    /// Skills on a server: put (upload a skill package), list, show, versions, deprecate.
    #[command(subcommand)]
    Skill(skill::SkillCommand),
    /// Tasks on a server: create, show, list, pool (print or change a task's pool), and their
    /// controllers' outcomes and rollout: stats, promote, rollback, rollout, report-episode.
    #[command(subcommand)]
    Task(task::TaskCommand),
    /// One observation through a task's controller on a server: prints the action and the
    /// skill that chose it.
    Act(act::ActArgs),
    /// Benchmarks (printed figures; compare numbers from one run only).
    #[command(subcommand)]
    Bench(BenchCommand),
    /// The buttons world's own commands: show a layout, FIRL from instructor demonstrations
    /// with its match table, the flat-PPO and behaviour-cloning baselines.
    #[command(subcommand)]
    Buttons(crate::cli::buttons::ButtonsCommand),
    /// Train a skill with PPO and write a skill package: open the --color door (grid world,
    /// categorical policy) or press the --color button (--world buttons, Gaussian policy).
    TrainSkill(train::TrainSkillArgs),
    /// Fit a FIRL controller here over the six colour skills from a demonstration file
    /// (--demos) and print the match table, the chosen features and the fit; or manage fits
    /// on a server (start, watch, cancel, list).
    Fit(FitCommand),
    /// Draw a layout or an episode (the instructor, a skill, a server task's fitted agent, or
    /// given actions) of either world as PNG frames and an animated GIF, MiniGrid's style.
    Render(crate::cli::render::RenderArgs),
    /// A terminal app (80×24 is enough) in which a person plays door episodes with the keyboard,
    /// keeps or discards each, saves them as demonstrations, uploads them to a server task, fits
    /// it, watches the fit and replays the fitted agent on a fresh episode.
    Teach(teach::TeachArgs),
    /// Regenerate the paper's tables (Table 2, ablation, automatic minimization, harder tasks)
    /// into a results folder (Markdown, CSV, PNG).
    Reproduce(ReproduceArgs),
    /// Evaluate a skill package of either world greedily on held-out episodes of its task.
    EvalSkill(train::EvalSkillArgs),
    /// Check a skill pool for a task before fitting: play each episode with the skill of the
    /// next door in order (what a perfectly fitted controller does) and explain the failures
    /// (loops, running out of steps, wrong doors) and the steps lost per stage.
    EvalPool {
        /// The six colour skills: a pool built into firl (memoryless, door-memory,
        /// unseen-cells) or a folder of packages.
        #[arg(long, default_value = crate::learn::skill_pool::SkillPool::MEMORYLESS)]
        skills: crate::learn::skill_pool::SkillPool,
        #[command(flatten)]
        task: TaskArgs,
        #[arg(long, default_value_t = 1000)]
        episodes: usize,
        /// Seed of the first episode (default: a range no training, demonstration or
        /// reproduce evaluation uses).
        #[arg(long, default_value_t = 4_000_000_000)]
        seed: u64,
        /// Use full-information single-door planners instead of the skills: the ceiling of
        /// one skill per door.
        #[arg(long)]
        planners: bool,
        /// Skills read the door memory and unseen-cell counts as a server session rebuilds
        /// them from the 147 image values and the actions taken, not the episode's record.
        #[arg(long, conflicts_with = "planners")]
        reckoned: bool,
    },
    /// Check that the fit quality gate separates a complete pool from pools missing one
    /// stage's skill: instructor demonstrations with ties broken at random, each fitted
    /// against the complete pool and every pool with a gap, judged by the default gate and
    /// played on held-out episodes. Prints a Markdown table and a summary; exits 1 when the
    /// gate refuses a complete-pool fit or passes one with a gap.
    GateCheck {
        /// The six colour skills: a pool built into firl or a folder of packages.
        #[arg(long, default_value = "unseen-cells")]
        skills: crate::learn::skill_pool::SkillPool,
        /// Door counts of the tasks (a random order of distinct colours per demonstration).
        #[arg(long, value_delimiter = ',', default_value = "3,4")]
        doors: Vec<usize>,
        /// Demonstrations per door count.
        #[arg(long, default_value_t = 8)]
        demos: usize,
        /// Held-out episodes each fitted controller plays.
        #[arg(long, default_value_t = 50)]
        episodes: usize,
        #[arg(long, default_value_t = 0)]
        seed: u64,
    },
}

#[derive(Clone, Copy, Debug, clap::ValueEnum)]
pub enum FitInput {
    /// The task's minimal observation s^m (target doors' open flags).
    Minimal,
    /// The full 147-value observation.
    Full,
    /// Features chosen automatically from the named feature vector.
    Auto,
}

#[derive(Clone, Copy, Debug, clap::ValueEnum)]
pub enum FitLoss {
    /// L: every step weighs 1.
    Plain,
    /// L': each step weighs its reward (the paper's reward-augmented loss).
    Reward,
    /// max(r, 0) per step.
    PositiveReward,
    /// Discounted return to go (gamma 0.9) per step.
    ReturnToGo,
}

/// `firl fit`: a local fit (`--demos …`) or a server's fit jobs (`fit start|watch|cancel|list`).
#[derive(Args, Debug)]
#[command(args_conflicts_with_subcommands = true, subcommand_negates_reqs = true)]
pub struct FitCommand {
    #[command(subcommand)]
    pub server: Option<fit::FitServerCommand>,
    #[command(flatten)]
    pub local: Option<FitArgs>,
}

#[derive(Args, Debug)]
pub struct FitArgs {
    /// Demonstrations (firl-demos JSON, e.g. from `firl demo record`).
    #[arg(long)]
    pub demos: PathBuf,
    /// The six colour skills: a pool built into firl (memoryless, door-memory,
    /// unseen-cells) or a folder of packages.
    #[arg(long, default_value = crate::learn::skill_pool::SkillPool::MEMORYLESS)]
    pub skills: crate::learn::skill_pool::SkillPool,
    #[arg(long, value_enum, default_value = "minimal")]
    pub input: FitInput,
    #[arg(long, value_enum, default_value = "reward")]
    pub loss: FitLoss,
    #[arg(long, default_value_t = 0)]
    pub seed: u64,
    /// Then play this many episodes of the demos' task (held-out seeds) and print success.
    #[arg(long, default_value_t = 0)]
    pub eval_episodes: usize,
}

#[derive(Args, Debug)]
pub struct ServeArgs {
    /// TOML config file (every key documented in deploy/firl.toml); FIRL_* environment
    /// variables override it and these flags override both.
    #[arg(long)]
    pub config: Option<PathBuf>,
    /// Listen address [default: 127.0.0.1:50051].
    #[arg(long)]
    pub listen: Option<std::net::SocketAddr>,
    /// Data directory for the database and blobs [default: ./firl-data].
    #[arg(long)]
    pub data_dir: Option<PathBuf>,
    /// Do not seed the built-in skills into an empty database.
    #[arg(long)]
    pub no_seed: bool,
    /// Which built-in pool to seed [default: unseen-cells].
    #[arg(long, value_enum)]
    pub builtin_pool: Option<crate::policy::builtin::BuiltinPool>,
    /// Log JSON lines.
    #[arg(long)]
    pub json_logs: bool,
    #[command(flatten)]
    pub access: access::ServeAccessArgs,
    /// Serve Prometheus metrics over HTTP at ADDR/metrics [default: off]. The page has no
    /// access control and its labels name tasks and skills: keep ADDR on loopback or behind a
    /// firewall (the server warns when it is not loopback).
    #[arg(long, value_name = "ADDR")]
    pub metrics_listen: Option<std::net::SocketAddr>,
}

#[derive(Args, Debug)]
pub struct QuickstartArgs {
    #[command(flatten)]
    pub connect: access::ConnectArgs,
    /// Task name to create (reused if it exists with the same order); default
    /// `opendoors-` and the order, e.g. `opendoors-red-blue-yellow`.
    #[arg(long)]
    pub task_name: Option<String>,
    /// Door order.
    #[arg(long, value_delimiter = ',', default_value = "red,blue,yellow")]
    pub order: Vec<Color>,
    /// Episodes to play through ActStream.
    #[arg(long, default_value_t = 100)]
    pub episodes: usize,
    /// Seed of the demonstration (and of the held-out episodes).
    #[arg(long, default_value_t = 0)]
    pub seed: u64,
}

#[derive(Args, Debug)]
pub struct ReproduceArgs {
    /// Which world's tables: the grid world's OpenDoors task (the paper's) or the buttons
    /// world's PressButtons task (continuous observations and actions).
    #[arg(long, value_enum, default_value = "opendoors")]
    pub world: World,
    /// The six colour skills: a pool built into firl (memoryless, door-memory, unseen-cells)
    /// or a folder of packages (`<dir>/<colour>/`); default unseen-cells, for the buttons
    /// world the folder skills/robot.
    #[arg(long)]
    pub skills: Option<PathBuf>,
    /// More pools (comma-separated built-in pool names or folders) whose FIRL(O+R) results
    /// Table 2 shows after the first ("none" to skip).
    #[arg(long, value_delimiter = ',', default_value = "door-memory,memoryless")]
    pub compare_skills: Vec<PathBuf>,
    /// Results folder (results.md, one CSV per table, PNG plots).
    #[arg(long, default_value = "results")]
    pub out: PathBuf,
    /// CI-sized run: 2 seeds × 50 episodes, 1–2 demos in the ablation, 20k-step baselines,
    /// one harder task. Flags below override either preset.
    #[arg(long)]
    pub quick: bool,
    /// Seeds per configuration (default 5; 2 with --quick).
    #[arg(long)]
    pub seeds: Option<usize>,
    /// Held-out evaluation episodes per seed (default 200; 50 with --quick).
    #[arg(long)]
    pub episodes: Option<usize>,
    /// Flat PPO environment steps per seed (default 300000, as in the paper).
    #[arg(long)]
    pub ppo_steps: Option<u64>,
    /// APEX-DQN environment steps per seed (default 2400000, as in the paper).
    #[arg(long)]
    pub apex_steps: Option<u64>,
    /// Largest number of demonstrations in the ablation (default 5).
    #[arg(long)]
    pub max_demos: Option<usize>,
}

/// The built-in worlds.
#[derive(clap::ValueEnum, Clone, Copy, Debug, PartialEq, Eq)]
pub enum World {
    Opendoors,
    Buttons,
}

#[derive(Subcommand, Debug)]
pub enum BenchCommand {
    /// FIRL fit latency from one demonstration (k = 3 and k = 6), skill queries included.
    Fit {
        /// The six colour skills: a pool built into firl (memoryless, door-memory,
        /// unseen-cells) or a folder of packages.
        #[arg(long, default_value = crate::learn::skill_pool::SkillPool::MEMORYLESS)]
        skills: crate::learn::skill_pool::SkillPool,
        #[arg(long, default_value_t = 21)]
        repeats: usize,
    },
    /// gRPC Act/ActStream latency next to an empty RPC, Act throughput with 1/8/64 clients,
    /// and fit latency, against an in-process server on loopback.
    Service {
        #[arg(long, default_value_t = 2000)]
        requests: usize,
        /// Seconds per throughput measurement.
        #[arg(long, default_value_t = 2.0)]
        seconds: f64,
        /// Require bearer tokens (the client sends an operator's): the figures then include
        /// the token check.
        #[arg(long)]
        auth: bool,
    },
    /// Environment steps per second (step, step + observation, reset, vectorised).
    Env {
        #[arg(long, default_value_t = 2_000_000)]
        iters: usize,
    },
    /// PPO training speed in env steps/s at Stable-Baselines3's rl-zoo MiniGrid configuration
    /// (MLP 147→64→64 tanh, 8 envs, n_steps 128, batch 64, 10 epochs) beside firl's own
    /// skill-training configuration, one run after the other.
    Ppo {
        /// Env steps per run.
        #[arg(long, default_value_t = 32_768)]
        steps: u64,
    },
}

#[derive(Subcommand, Debug)]
pub enum EnvCommand {
    /// Replay actions on a layout; prints one JSON object per line (step, obs, door_memory, unseen_cells, reward,
    /// done): the initial state, then one per action.
    Replay {
        /// A JSON layout file (see docs/worlds.md "Layouts").
        #[arg(long)]
        layout: PathBuf,
        /// Comma-separated actions: names (left,right,forward,pickup,drop,toggle,done) or indices 0..6.
        #[arg(long, value_delimiter = ',', default_value = "")]
        actions: Vec<String>,
    },
    /// Render a layout or a seeded episode as text, optionally after some actions.
    Show {
        /// A JSON layout file; without it a seeded episode of --task is shown.
        #[arg(long, conflicts_with = "seed")]
        layout: Option<PathBuf>,
        #[command(flatten)]
        task: TaskArgs,
        /// Episode seed (with --task).
        #[arg(long, default_value_t = 0)]
        seed: u64,
        /// Actions to apply first, as for `replay`.
        #[arg(long, value_delimiter = ',', default_value = "")]
        actions: Vec<String>,
        #[arg(long, value_enum, default_value_t = Charset::Unicode)]
        charset: Charset,
    },
    /// The instructor's optimum: share of seeded episodes solvable within max_steps and the
    /// distribution of optimal episode lengths.
    Stats {
        #[command(flatten)]
        task: TaskArgs,
        #[arg(long, default_value_t = 10_000)]
        episodes: usize,
        /// Base seed; episode i uses seed + i.
        #[arg(long, default_value_t = 0)]
        seed: u64,
        /// Print JSON instead of text.
        #[arg(long)]
        json: bool,
    },
}

#[derive(Subcommand, Debug)]
pub enum DemoCommand {
    /// Record demonstrations with a world's instructor (the grid world's optimal planner, the
    /// buttons world's A* pursuit); episodes it does not solve are skipped and counted.
    Record {
        /// Which world.
        #[arg(long, value_enum, default_value = "opendoors")]
        world: World,
        #[command(flatten)]
        task: TaskArgs,
        #[arg(long, default_value_t = 1)]
        episodes: usize,
        /// Base seed; episode i uses seed + i.
        #[arg(long, default_value_t = 0)]
        seed: u64,
        #[arg(long)]
        out: PathBuf,
    },
    #[command(flatten)]
    Server(demos::DemoServerCommand),
}

pub(crate) fn parse_actions(items: &[String]) -> Result<Vec<Action>> {
    items
        .iter()
        .filter(|s| !s.trim().is_empty())
        .map(|s| s.parse::<Action>().map_err(anyhow::Error::msg))
        .collect::<Result<_>>()
        .context("--actions")
}

pub(crate) fn load_layout(path: &PathBuf) -> Result<Episode> {
    let text = std::fs::read_to_string(path)
        .with_context(|| format!("reading layout {}", path.display()))?;
    let layout = Layout::from_json(&text).with_context(|| format!("layout {}", path.display()))?;
    Episode::from_layout(&layout)
}

pub fn run(cli: Cli) -> Result<()> {
    if let Command::Serve(args) = &cli.command {
        return run_serve(args);
    }
    // `firl teach` owns the terminal: log lines on stderr would tear its screen.
    if !matches!(cli.command, Command::Teach(_)) {
        crate::telemetry::init_tracing(false);
    }
    match cli.command {
        Command::Serve(_) => unreachable!("handled above"),
        Command::Quickstart(args) => {
            let rt = tokio::runtime::Runtime::new()?;
            let name = args.task_name.clone().unwrap_or_else(|| {
                let order: Vec<&str> = args.order.iter().map(|c| c.name()).collect();
                format!("opendoors-{}", order.join("-"))
            });
            rt.block_on(crate::client::quickstart(
                &args.connect.connect(),
                &name,
                args.order,
                args.episodes,
                args.seed,
            ))?;
            Ok(())
        }
        Command::Token(cmd) => access::run_token(cmd),
        Command::Health(args) => access::run_health(&args),
        Command::Env(cmd) => run_env(cmd),
        Command::Demo(cmd) => run_demo(cmd),
        Command::Buttons(cmd) => crate::cli::buttons::run(cmd),
        Command::Admin(cmd) => crate::admin::run(cmd),
        Command::TrainSkill(args) => train::train_skill(args),
        Command::Reproduce(args) => run_reproduce(args),
        Command::Render(args) => crate::cli::render::run(args),
        Command::Teach(args) => teach::run(args),
        Command::Skill(cmd) => skill::run(cmd),
        Command::Task(cmd) => task::run(cmd),
        Command::Act(args) => act::run(args),
        Command::Fit(FitCommand {
            server: Some(cmd), ..
        }) => fit::run(cmd),
        Command::Fit(FitCommand {
            local: Some(args), ..
        }) => run_fit(args),
        Command::Fit(FitCommand { .. }) => {
            unreachable!("clap requires --demos or a subcommand")
        }
        Command::Bench(BenchCommand::Fit { skills, repeats }) => {
            crate::bench::fit_bench(skills.load()?, repeats)
        }
        Command::Bench(BenchCommand::Service {
            requests,
            seconds,
            auth,
        }) => crate::bench::service_bench(requests, seconds, auth),
        Command::Bench(BenchCommand::Ppo { steps }) => {
            crate::bench::ppo_bench(steps);
            Ok(())
        }
        Command::Bench(BenchCommand::Env { iters }) => {
            crate::bench::print_env_bench(iters);
            Ok(())
        }
        Command::EvalSkill(args) => train::eval_skill(args),
        Command::GateCheck {
            skills,
            doors,
            demos,
            episodes,
            seed,
        } => {
            use crate::reproduce::gate::{GateCheckConfig, gate_check};
            if let Some(d) = doors.iter().find(|&&d| d == 0 || d > 6) {
                return Err(remote::usage(format!("--doors: {d} is not 1..=6")));
            }
            let check = gate_check(
                &skills.load()?,
                &GateCheckConfig {
                    doors,
                    demos,
                    episodes,
                    seed,
                },
            )?;
            print!("{}", check.render());
            let (passed, complete, refused, gaps) = check.counts();
            if passed < complete || refused < gaps {
                return Err(anyhow::anyhow!(
                    "the gate did not separate the pools: passed {passed} of {complete} complete, refused {refused} of {gaps} with a gap"
                ));
            }
            Ok(())
        }
        Command::EvalPool {
            skills,
            task,
            episodes,
            seed,
            planners,
            reckoned,
        } => {
            use crate::learn::pool_check::{check_planners, check_pool, check_pool_reckoned};
            let spec = task.grid()?;
            let c = if planners {
                check_planners(&spec, episodes, seed)
            } else if reckoned {
                check_pool_reckoned(&skills.load()?, &spec, episodes, seed)
            } else {
                check_pool(&skills.load()?, &spec, episodes, seed)
            };
            let who = if planners {
                "single-door planners"
            } else {
                "the next door's skill"
            };
            let pct = |n: usize| 100.0 * n as f64 / c.episodes.max(1) as f64;
            println!(
                "{spec} with {who}, {} episodes (seeds {seed}..{}):",
                c.episodes,
                seed + episodes as u64
            );
            println!(
                "  success {:.1}% (instructor's optimum {:.1}%; {:.1}% of it), mean length {:.2} (optimum {:.2} on the same episodes)",
                100.0 * c.success_rate(),
                100.0 * c.optimum_rate(),
                100.0 * c.success_rate() / c.optimum_rate().max(f64::MIN_POSITIVE),
                c.mean_length,
                c.optimum_length
            );
            println!(
                "  failures: {} loops ({:.1}%: revisited a state, so never leaves it), {} slow ({:.1}%: out of steps without a loop), {} wrong doors",
                c.loops,
                pct(c.loops),
                c.slow,
                pct(c.slow),
                c.wrong_doors
            );
            println!(
                "  steps beyond the single-door optimum per stage: {:.2} with the door in view at the stage's start ({} stages), {:.2} out of view ({} stages; {:.2} for the {} of them whose door was seen earlier in the episode)",
                c.excess_in_view,
                c.stages_in_view,
                c.excess_out_of_view,
                c.stages_out_of_view,
                c.excess_remembered,
                c.stages_remembered
            );
            Ok(())
        }
    }
}

fn run_env(cmd: EnvCommand) -> Result<()> {
    match cmd {
        EnvCommand::Replay { layout, actions } => {
            let mut episode = load_layout(&layout)?;
            let actions = parse_actions(&actions)?;
            let line = |t: usize, ep: &Episode, reward: f32, done: bool| serde_json::json!({"step": t, "obs": ep.observe().to_vec(), "door_memory": ep.door_memory().raw(&ep.world).to_vec(), "unseen_cells": ep.explored().unseen_sectors(&ep.world).to_vec(), "reward": reward, "done": done});
            println!("{}", line(0, &episode, 0.0, false));
            for (k, &action) in actions.iter().enumerate() {
                if episode.is_done() {
                    bail!(
                        "episode ended at step {k}; {} actions left unplayed",
                        actions.len() - k
                    );
                }
                let t = episode.step(action);
                println!("{}", line(k + 1, &episode, t.reward, t.done()));
            }
            Ok(())
        }
        EnvCommand::Show {
            layout,
            task,
            seed,
            actions,
            charset,
        } => {
            let mut episode = match layout {
                Some(path) => load_layout(&path)?,
                None => task.grid()?.generate(seed),
            };
            let mut total = 0.0;
            for action in parse_actions(&actions)? {
                if episode.is_done() {
                    break;
                }
                total += episode.step(action).reward;
            }
            print!("{}", render(&episode.world, charset));
            let order: Vec<String> = episode.order().iter().map(|c| c.to_string()).collect();
            println!(
                "task: [{}]  progress {}/{}  step {}/{}  return {total}{}",
                order.join(", "),
                episode.progress(),
                order.len(),
                episode.steps(),
                episode
                    .max_steps()
                    .map_or("∞".to_string(), |m| m.to_string()),
                if episode.is_success() {
                    "  SUCCESS"
                } else if episode.is_done() {
                    "  DONE"
                } else {
                    ""
                }
            );
            println!("{}", legend(charset));
            Ok(())
        }
        EnvCommand::Stats {
            task,
            episodes,
            seed,
            json,
        } => {
            let spec = task.grid()?;
            let stats = demo::optimum_stats(&spec, episodes, seed);
            if json {
                println!("{}", serde_json::to_string_pretty(&stats)?);
                return Ok(());
            }
            println!(
                "task {:?}, size {}, max_steps {}",
                spec.kind, spec.size, stats.max_steps
            );
            println!(
                "optimum success: {:.2}% ({} of {} episodes solvable within {} steps; {} need more; {} unsolvable)",
                100.0 * stats.success_rate(),
                stats.solvable,
                stats.episodes,
                stats.max_steps,
                stats.too_long,
                stats.unsolvable
            );
            println!(
                "optimal length: mean {:.2}, median {}, p90 {}, p99 {}, max {}",
                stats.mean_length(),
                stats.quantile(0.5),
                stats.quantile(0.9),
                stats.quantile(0.99),
                stats.histogram.len().saturating_sub(1)
            );
            println!("length  episodes");
            let peak = stats.histogram.iter().copied().max().unwrap_or(1).max(1);
            for (len, &n) in stats.histogram.iter().enumerate().filter(|(_, n)| **n > 0) {
                let bar = "#".repeat((n * 50).div_ceil(peak));
                let mark = if len > stats.max_steps {
                    " (over max_steps)"
                } else {
                    ""
                };
                println!("{len:>6}  {n:>8} {bar}{mark}");
            }
            Ok(())
        }
    }
}

fn run_demo(cmd: DemoCommand) -> Result<()> {
    match cmd {
        DemoCommand::Server(cmd) => demos::run(cmd),
        DemoCommand::Record {
            world,
            task,
            episodes,
            seed,
            out,
        } => match world {
            World::Opendoors => {
                record_demos::<crate::world::Grid>(task.grid()?, episodes, seed, &out)
            }
            World::Buttons => {
                record_demos::<crate::world::Buttons>(task.buttons()?, episodes, seed, &out)
            }
        },
    }
}

/// `firl demo record`: `episodes` instructor demonstrations of `task` in world `W`.
fn record_demos<W: crate::world::World>(
    task: W::Task,
    episodes: usize,
    seed: u64,
    out: &std::path::Path,
) -> Result<()> {
    let file = demo::record::<W>(&task, episodes, seed)?;
    file.save(out)?;
    let lengths: Vec<usize> = file.demonstrations.iter().map(|d| d.steps.len()).collect();
    println!(
        "{task}: recorded {} demonstrations to {} (attempted {}, skipped {} the instructor did not solve); lengths {:?}",
        file.demonstrations.len(),
        out.display(),
        file.attempted,
        file.skipped,
        lengths
    );
    Ok(())
}

/// The effective server configuration: defaults < file < environment < flags.
pub fn serve_config(
    args: &ServeArgs,
    env: impl Fn(&str) -> Option<String>,
) -> Result<crate::server::ServeConfig> {
    let mut cfg = match &args.config {
        Some(path) => crate::server::ServeConfig::from_toml(
            &std::fs::read_to_string(path)
                .with_context(|| format!("reading {}", path.display()))?,
        )
        .with_context(|| format!("in {}", path.display()))?,
        None => crate::server::ServeConfig::default(),
    };
    cfg.apply_env(env)?;
    if let Some(l) = args.listen {
        cfg.listen = l;
    }
    if let Some(d) = &args.data_dir {
        cfg.data_dir = d.clone();
    }
    if args.no_seed {
        cfg.seed_builtin_skills = false;
    }
    if let Some(pool) = args.builtin_pool {
        cfg.builtin_pool = pool;
    }
    if args.json_logs {
        cfg.json_logs = true;
    }
    args.access.apply(&mut cfg);
    if let Some(m) = args.metrics_listen {
        cfg.metrics_listen = Some(m);
    }
    cfg.validate()?;
    Ok(cfg)
}

fn run_serve(args: &ServeArgs) -> Result<()> {
    let cfg = serve_config(args, |k| std::env::var(k).ok())?;
    crate::telemetry::init_tracing(cfg.json_logs);
    let rt = tokio::runtime::Runtime::new()?;
    let served = rt.block_on(crate::server::serve(cfg));
    // The server has flushed the store and returned within its shutdown deadline; a fit
    // thread still inside an epoch (it stops at the next) must not hold the exit, and its
    // job resumes at the next start.
    rt.shutdown_timeout(std::time::Duration::from_millis(100));
    served
}

fn run_fit(args: FitArgs) -> Result<()> {
    use crate::learn::firl::{self, FirlOptions, InputChoice, StepWeighting};
    let file: DemoFile = DemoFile::load(&args.demos)?;
    let pool = args.skills.load()?;
    let refs: Vec<&Skill> = pool.iter().collect();
    let mut opts = FirlOptions {
        input: match args.input {
            FitInput::Minimal => InputChoice::Minimal,
            FitInput::Full => InputChoice::Full,
            FitInput::Auto => InputChoice::Automatic { max_features: 4 },
        },
        weighting: match args.loss {
            FitLoss::Plain => StepWeighting::Uniform,
            FitLoss::Reward => StepWeighting::Reward,
            FitLoss::PositiveReward => StepWeighting::PositiveReward,
            FitLoss::ReturnToGo => StepWeighting::ReturnToGo { gamma: 0.9 },
        },
        ..FirlOptions::default()
    };
    opts.fit.seed = args.seed;
    let steps: Vec<&[demo::DemoStep]> = file
        .demonstrations
        .iter()
        .map(|d| d.steps.as_slice())
        .collect();
    let table = firl::match_table(&refs, &steps, &opts.fit)?;
    println!("step  action   reward  matching skills");
    let mut t = 0;
    for (d, demo) in file.demonstrations.iter().enumerate() {
        for (k, step) in demo.steps.iter().enumerate() {
            let names: Vec<&str> = (0..table.skills)
                .filter(|&i| table.is_match(t, i))
                .map(|i| pool[i].name())
                .collect();
            let action = step
                .action
                .discrete()
                .and_then(Action::from_index)
                .map_or("?", |a| a.name());
            println!(
                "{d}:{k:<3} {action:<8} {:>6.1}  {}",
                step.reward,
                names.join(" ")
            );
            t += 1;
        }
    }
    let model = firl::fit_model(&refs, &steps, &opts)?;
    if let Some(sel) = &model.selection {
        println!(
            "selected features: {:?} (conflicts {}, groups {})",
            sel.names, sel.conflicts, sel.groups
        );
    }
    let r = &model.report;
    println!(
        "fit: {} epochs, final loss {:.3e} ({}), matched {:.1}% of steps, decisive {:.1}%, skill coverage {:.1}%, {:.1} ms",
        r.epochs,
        r.final_loss,
        r.stop_reason,
        100.0 * r.matched_fraction,
        100.0 * r.decisive_accuracy,
        100.0 * model.coverage,
        r.wall_ms
    );
    if args.eval_episodes > 0 {
        let mut agent = firl::FirlAgent::new(refs, &model, firl::Selection::Greedy, args.seed);
        let res = crate::learn::eval::evaluate(
            &mut agent,
            &file.task,
            args.eval_episodes,
            crate::reproduce::held_out_seed(args.seed),
        );
        println!(
            "eval: success {:.1}% over {} held-out episodes, mean return {:.3}, mean length {:.2}; failures: {} timeouts, {} wrong doors",
            100.0 * res.success_rate,
            res.episodes,
            res.mean_return,
            res.mean_length,
            res.timeouts,
            res.wrong_doors
        );
    }
    Ok(())
}

/// The buttons world's Table 2 and ε sweep (`reproduce::buttons`).
fn reproduce_buttons(args: ReproduceArgs) -> Result<crate::reproduce::Reproduction> {
    let mut cfg = crate::reproduce::buttons::ReproduceConfig::new(args.quick);
    if let Some(skills) = args.skills {
        cfg.skills = skills;
    }
    cfg.out = args.out.join("buttons");
    cfg.seeds = args.seeds.unwrap_or(cfg.seeds);
    cfg.episodes = args.episodes.unwrap_or(cfg.episodes);
    cfg.ppo_steps = args.ppo_steps.unwrap_or(cfg.ppo_steps);
    if cfg.seeds == 0 || cfg.episodes == 0 {
        bail!("--seeds and --episodes must be at least 1");
    }
    crate::reproduce::buttons::reproduce(&cfg, &mut |table| println!("{}", table.markdown()))
}

fn run_reproduce(args: ReproduceArgs) -> Result<()> {
    let out = match args.world {
        World::Buttons => args.out.join("buttons"),
        World::Opendoors => args.out.clone(),
    };
    let result = match args.world {
        World::Buttons => reproduce_buttons(args)?,
        World::Opendoors => reproduce_grid(args)?,
    };
    println!(
        "wrote {} ({} tables) in {:.0} s",
        out.join("results.md").display(),
        result.tables.len(),
        result.wall_seconds
    );
    Ok(())
}

/// The grid world's tables (`reproduce::run`).
fn reproduce_grid(args: ReproduceArgs) -> Result<crate::reproduce::Reproduction> {
    use crate::policy::builtin::BuiltinPool;
    use crate::reproduce::{ReproduceConfig, run};
    let skills = crate::learn::skill_pool::SkillPool::from(
        args.skills
            .clone()
            .unwrap_or_else(|| PathBuf::from(BuiltinPool::UnseenCells.name())),
    );
    let out = args.out.clone();
    let mut cfg = if args.quick {
        ReproduceConfig::quick(skills, out)
    } else {
        ReproduceConfig::full(skills, out)
    };
    cfg.compare_skills = args
        .compare_skills
        .into_iter()
        .filter(|p| p.as_os_str() != "none")
        .map(crate::learn::skill_pool::SkillPool::from)
        .collect();
    cfg.seeds = args.seeds.unwrap_or(cfg.seeds);
    cfg.episodes = args.episodes.unwrap_or(cfg.episodes);
    cfg.ppo_steps = args.ppo_steps.unwrap_or(cfg.ppo_steps);
    cfg.apex_steps = args.apex_steps.unwrap_or(cfg.apex_steps);
    cfg.max_demos = args.max_demos.unwrap_or(cfg.max_demos);
    if cfg.seeds == 0 || cfg.episodes == 0 || cfg.max_demos == 0 {
        bail!("--seeds, --episodes and --max-demos must be at least 1");
    }
    run(&cfg, &mut |table| println!("{}", table.markdown()))
}
