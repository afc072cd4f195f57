//! `firl bench ppo`: PPO training speed in env steps/s, firl beside Stable-Baselines3 at the
//! same configuration on the same task, in one run: the grid world's categorical PPO at SB3's
//! rl-zoo MiniGrid configuration (SB3 on the task rebuilt in Farama Minigrid), or the buttons
//! world's Gaussian PPO at firl's skill configuration (SB3 on the task ported to Python).

use super::script_steps_per_s;
use crate::env::{Color, TaskSpec};
use std::path::Path;

/// The grid world: firl's PPO at SB3's rl-zoo MiniGrid configuration and at firl's skill
/// configuration, `steps` env steps each, on the one-door red task, no periodic evaluation;
/// with `sb3` (a Python with SB3 and Minigrid), scripts/sb3_ppo_bench.py's figure right after
/// and the ratio.
pub fn grid_ppo_bench(steps: u64, sb3: Option<&Path>) -> anyhow::Result<()> {
    use crate::learn::ppo::{PpoConfig, train};
    anyhow::ensure!(steps > 0, "--steps must be at least 1");
    let task = TaskSpec::open_one_door(Color::Red);
    // rl-zoo's MiniGrid PPO: 8 envs × 128 steps, minibatches of 64 (16 per update), 10 epochs,
    // a plain 147→64→64 tanh MLP, lr 2.5e-4, no entropy bonus.
    let sb3_config = PpoConfig {
        total_steps: steps,
        n_envs: 8,
        n_steps: 128,
        epochs: 10,
        minibatches: 16,
        learning_rate: 2.5e-4,
        entropy_coef: 0.0,
        hidden: vec![64, 64],
        cell_embed: 0,
        cell_detectors: false,
        eval_every: u64::MAX,
        eval_episodes: 0,
        keep_best: false,
        ..PpoConfig::default()
    };
    let firl = PpoConfig {
        total_steps: steps,
        eval_every: u64::MAX,
        eval_episodes: 0,
        keep_best: false,
        ..PpoConfig::default()
    };
    println!("PPO on OpenOneDoor(red), {steps} env steps per run, one after the other:");
    let mut at_sb3_config = 0.0;
    for (label, cfg) in [
        (
            "SB3 rl-zoo MiniGrid config (147-64-64 MLP, 8 envs, 10 epochs)",
            sb3_config,
        ),
        (
            "firl skill config (per-cell layer 20, 64-64, 16 envs, 4 epochs)",
            firl,
        ),
    ] {
        let out = train(&[(0, task.clone())], &task, &cfg, &mut |_| {});
        let rate = out.env_steps as f64 / out.wall_seconds;
        if at_sb3_config == 0.0 {
            at_sb3_config = rate;
        }
        println!(
            "  {label:<66} {rate:>8.0} env steps/s ({:.1} s)",
            out.wall_seconds
        );
    }
    let Some(python) = sb3 else {
        println!(
            "  SB3 not measured: pass --sb3 <python with SB3 and Minigrid> (scripts/sb3_ppo_bench.py)"
        );
        return Ok(());
    };
    let sb3_rate = script_steps_per_s(
        "--sb3",
        python,
        (
            "sb3_ppo_bench.py",
            include_str!("../../scripts/sb3_ppo_bench.py"),
        ),
        &["--steps".into(), steps.to_string()],
    )?;
    println!(
        "  {:<66} {sb3_rate:>8.0} env steps/s\n  firl at SB3's config: {:.1}x SB3 (goal: 10x)",
        "SB3 itself at that config (scripts/sb3_ppo_bench.py, same task in Minigrid)",
        at_sb3_config / sb3_rate
    );
    Ok(())
}

/// The buttons world: firl's Gaussian PPO at its skill configuration (`skill_config`: 16 envs
/// × 128 steps, 5 epochs of 8 minibatches, 34→64→64 tanh actor and critic) on PressOne(red)
/// with the training shaping, `steps` env steps, no periodic evaluation; with `sb3`, the figure
/// of scripts/sb3_buttons_bench.py at
/// the same configuration on the task ported to Python (checked against the Rust world by
/// tests/it/buttons_port.rs and the script's --check) and firl's run again after it, and the
/// ratios.
pub fn buttons_ppo_bench(steps: u64, sb3: Option<&Path>) -> anyhow::Result<()> {
    use crate::learn::buttons::skills::skill_config;
    use crate::learn::buttons::vec_env::{RobotEnvs, Shaping};
    use crate::learn::ppo::gaussian::{GaussianPpoConfig, train};
    anyhow::ensure!(steps > 0, "--steps must be at least 1");
    let cfg = GaussianPpoConfig {
        eval_every: 0,
        keep_best: false,
        ..skill_config(0, steps)
    };
    let firl_run = || {
        let spec = crate::robot::TaskSpec::press_one(Color::Red);
        let mut envs = RobotEnvs::new(spec, cfg.n_envs, cfg.seed, Shaping::default());
        let out = train(&mut envs, &cfg, None, &mut |_| {});
        let rate = out.env_steps as f64 / out.wall_seconds;
        println!(
            "  {:<66} {rate:>8.0} env steps/s ({:.1} s)",
            "firl skill config (34-64-64 actor and critic, 16 envs, 5 epochs)", out.wall_seconds
        );
        rate
    };
    println!("Gaussian PPO on PressOne(red) (buttons world), {steps} env steps a run:");
    let before = firl_run();
    let Some(python) = sb3 else {
        println!("  SB3 not measured: pass --sb3 <python with SB3> (scripts/sb3_buttons_bench.py)");
        return Ok(());
    };
    let sb3_rate = script_steps_per_s(
        "--sb3",
        python,
        (
            "sb3_buttons_bench.py",
            include_str!("../../scripts/sb3_buttons_bench.py"),
        ),
        &["--steps".into(), steps.to_string()],
    )?;
    println!(
        "  {:<66} {sb3_rate:>8.0} env steps/s",
        "SB3 at that config (scripts/sb3_buttons_bench.py, the Python port)"
    );
    // firl again after SB3, so that a moment of the machine's does not decide the ratio.
    let after = firl_run();
    println!(
        "  firl over SB3 at the same config: {:.1}x and {:.1}x (firl's runs before and after)",
        before / sb3_rate,
        after / sb3_rate
    );
    Ok(())
}
