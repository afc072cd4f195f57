//! `firl eval-pool` and `firl gate-check`: what a skill pool can do for a task before any fit,
//! and whether the fit quality gate tells a complete pool from one with a gap.

use super::TaskArgs;
use super::remote;
use crate::learn::skill_pool::SkillPool;
use anyhow::Result;
use clap::Args;

#[derive(Args, Debug)]
pub struct EvalPoolArgs {
    /// The six colour skills: a pool built into firl (memoryless, door-memory,
    /// unseen-cells) or a folder of packages.
    #[arg(long, default_value = SkillPool::MEMORYLESS)]
    pub skills: SkillPool,
    #[command(flatten)]
    pub task: TaskArgs,
    #[arg(long, value_parser = super::ranges::count::<usize>, default_value_t = 1000)]
    pub episodes: usize,
    /// Seed of the first episode (default: a range no training, demonstration or
    /// reproduce evaluation uses).
    #[arg(long, default_value_t = 4_000_000_000)]
    pub seed: u64,
    /// Use full-information single-door planners instead of the skills: the ceiling of
    /// one skill per door.
    #[arg(long)]
    pub planners: bool,
    /// Skills read the door memory and unseen-cell counts as a server session rebuilds
    /// them from the 147 image values and the actions taken, not the episode's record.
    #[arg(long, conflicts_with = "planners")]
    pub reckoned: bool,
}

#[derive(Args, Debug)]
pub struct GateCheckArgs {
    /// The six colour skills: a pool built into firl or a folder of packages.
    #[arg(long, default_value = "unseen-cells")]
    pub skills: SkillPool,
    /// Door counts of the tasks (a random order of distinct colours per demonstration).
    #[arg(long, value_delimiter = ',', default_value = "3,4")]
    pub doors: Vec<usize>,
    /// Demonstrations per door count.
    #[arg(long, value_parser = super::ranges::count::<usize>, default_value_t = 8)]
    pub demos: usize,
    /// Held-out episodes each fitted controller plays.
    #[arg(long, value_parser = super::ranges::count::<usize>, default_value_t = 50)]
    pub episodes: usize,
    #[arg(long, default_value_t = 0)]
    pub seed: u64,
}

pub fn eval_pool(args: EvalPoolArgs) -> Result<()> {
    let EvalPoolArgs {
        skills,
        task,
        episodes,
        seed,
        planners,
        reckoned,
    } = args;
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
        seed.wrapping_add(episodes as u64)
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

pub fn gate_check(args: GateCheckArgs) -> Result<()> {
    let GateCheckArgs {
        skills,
        doors,
        demos,
        episodes,
        seed,
    } = args;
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
