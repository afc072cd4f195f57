//! `firl env replay|show|stats`: the grid world on its own (layouts, seeded episodes, the
//! instructor's optimum).

use super::TaskArgs;
use crate::demo;
use crate::env::render::{Charset, legend, render};
use crate::env::{Action, Episode, Layout};
use anyhow::{Context, Result, bail};
use clap::Subcommand;
use std::path::PathBuf;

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

pub fn run(cmd: EnvCommand) -> Result<()> {
    match cmd {
        EnvCommand::Replay { layout, actions } => replay(&layout, &actions),
        EnvCommand::Show {
            layout,
            task,
            seed,
            actions,
            charset,
        } => show(layout, &task, seed, &actions, charset),
        EnvCommand::Stats {
            task,
            episodes,
            seed,
            json,
        } => stats(&task, episodes, seed, json),
    }
}

/// `env replay`: one JSON line per state.
fn replay(layout: &PathBuf, actions: &[String]) -> Result<()> {
    let mut episode = load_layout(layout)?;
    let actions = parse_actions(actions)?;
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

/// `env show`: a layout or a seeded episode as text.
fn show(
    layout: Option<PathBuf>,
    task: &TaskArgs,
    seed: u64,
    actions: &[String],
    charset: Charset,
) -> Result<()> {
    let mut episode = match layout {
        Some(path) => load_layout(&path)?,
        None => task.grid()?.generate(seed),
    };
    let mut total = 0.0;
    for action in parse_actions(actions)? {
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

/// `env stats`: the instructor's optimum over seeded episodes.
fn stats(task: &TaskArgs, episodes: usize, seed: u64, json: bool) -> Result<()> {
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

pub fn parse_actions(items: &[String]) -> Result<Vec<Action>> {
    // The flag left out (its default is one empty item) or given empty: no actions.
    if items.iter().all(|s| s.trim().is_empty()) {
        return Ok(Vec::new());
    }
    items
        .iter()
        .enumerate()
        .map(|(k, s)| match s.trim() {
            // A doubled comma is a typo, not a step to drop silently.
            "" => Err(anyhow::anyhow!("item {} is empty", k + 1)),
            s => s.parse::<Action>().map_err(anyhow::Error::msg),
        })
        .collect::<Result<_>>()
        .context("--actions")
}

pub fn load_layout(path: &PathBuf) -> Result<Episode> {
    let text = std::fs::read_to_string(path)
        .with_context(|| format!("reading layout {}", path.display()))?;
    let layout = Layout::from_json(&text).with_context(|| format!("layout {}", path.display()))?;
    Episode::from_layout(&layout)
}
