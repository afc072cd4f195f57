//! Command-line interface: subcommands and their handlers (thin: parse, call the library, print).

use anyhow::Result;
use clap::{Parser, Subcommand};

pub mod access;
pub mod bench;
pub mod env;
pub mod pools;
pub mod ranges;
pub mod reproduce;
pub mod serve;
pub use bench::BenchCommand;
pub use demos::DemoCommand;
pub use env::{EnvCommand, load_layout, parse_actions};
pub use fit::FitCommand;
pub use reproduce::ReproduceArgs;
pub use serve::{QuickstartArgs, ServeArgs, serve_config};
pub use task_args::{TaskArgs, World};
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
    EvalPool(pools::EvalPoolArgs),
    /// Check that the fit quality gate separates a complete pool from pools missing one
    /// stage's skill: instructor demonstrations with ties broken at random, each fitted
    /// against the complete pool and every pool with a gap, judged by the default gate and
    /// played on held-out episodes. Prints a Markdown table and a summary; exits 1 when the
    /// gate refuses a complete-pool fit or passes one with a gap.
    GateCheck(pools::GateCheckArgs),
}

pub fn run(cli: Cli) -> Result<()> {
    if let Command::Serve(args) = &cli.command {
        return serve::run(args);
    }
    // `firl teach` owns the terminal: log lines on stderr would tear its screen.
    match cli.command {
        Command::Teach(_) => {}
        Command::Bench(_) => crate::telemetry::init_tracing_with(false, "warn"),
        _ => crate::telemetry::init_tracing(false),
    }
    match cli.command {
        Command::Serve(_) => unreachable!("handled above"),
        Command::Quickstart(args) => serve::quickstart(args),
        Command::Token(cmd) => access::run_token(cmd),
        Command::Health(args) => access::run_health(&args),
        Command::Env(cmd) => env::run(cmd),
        Command::Demo(cmd) => demos::run_command(cmd),
        Command::Buttons(cmd) => crate::cli::buttons::run(cmd),
        Command::Admin(cmd) => crate::admin::run(cmd),
        Command::TrainSkill(args) => train::train_skill(args),
        Command::Reproduce(args) => reproduce::run(args),
        Command::Render(args) => crate::cli::render::run(args),
        Command::Teach(args) => teach::run(args),
        Command::Skill(cmd) => skill::run(cmd),
        Command::Task(cmd) => task::run(cmd),
        Command::Act(args) => act::run(args),
        Command::Fit(cmd) => fit::run_command(cmd),
        Command::Bench(cmd) => bench::run(cmd),
        Command::EvalSkill(args) => train::eval_skill(args),
        Command::GateCheck(args) => pools::gate_check(args),
        Command::EvalPool(args) => pools::eval_pool(args),
    }
}
