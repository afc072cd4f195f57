//! `firl reproduce`: either world's tables through the one driver (`reproduce::report`).

use super::World;
use anyhow::Result;
use clap::Args;
use std::path::PathBuf;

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
    #[arg(long, value_parser = super::ranges::count::<usize>)]
    pub seeds: Option<usize>,
    /// Held-out evaluation episodes per seed (default 200; 50 with --quick).
    #[arg(long, value_parser = super::ranges::count::<usize>)]
    pub episodes: Option<usize>,
    /// Flat PPO environment steps per seed (default 300000, as in the paper).
    #[arg(long, value_parser = super::ranges::count::<u64>)]
    pub ppo_steps: Option<u64>,
    /// APEX-DQN environment steps per seed (default 2400000, as in the paper).
    #[arg(long, value_parser = super::ranges::count::<u64>)]
    pub apex_steps: Option<u64>,
    /// Largest number of demonstrations in the ablation (default 5).
    #[arg(long, value_parser = super::ranges::count::<usize>)]
    pub max_demos: Option<usize>,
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
    crate::reproduce::buttons::reproduce(&cfg, &mut |table| println!("{}", table.markdown()))
}

pub fn run(args: ReproduceArgs) -> Result<()> {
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
    run(&cfg, &mut |table| println!("{}", table.markdown()))
}
