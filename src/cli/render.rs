//! `firl render`'s flags and what it runs: choose the world and the episode, let the chosen
//! player play it, draw every frame, write the PNGs and the GIF.

use crate::cli::access::ConnectArgs;
use crate::cli::{TaskArgs, World};
use crate::env::Color;
use crate::policy::{Skill, SkillPackage};
use crate::render::play::{self, Frame};
use anyhow::{Context, Result, bail};
use clap::{ArgGroup, Args};
use std::path::{Path, PathBuf};

#[derive(Args, Debug)]
#[command(group(ArgGroup::new("player").args(["instructor", "task", "skill", "actions"])))]
pub struct RenderArgs {
    /// Which world: the grid world's door tasks or the buttons world.
    #[arg(long, value_enum, default_value = "opendoors")]
    pub world: World,
    /// Draw this layout (grid world: a layout JSON, see docs/worlds.md "Layouts"; buttons world: a
    /// world JSON as in its demonstration files) instead of a seeded episode.
    #[arg(long)]
    pub layout: Option<PathBuf>,
    /// The task of a seeded episode (with a buttons --layout, the order to press its buttons
    /// in); --order is required with --task, since a server task does not record which doors
    /// it opens.
    #[command(flatten)]
    pub stages: TaskArgs,
    /// Episode seed (also the buttons instructor's noise).
    #[arg(long, default_value_t = 0)]
    pub seed: u64,
    /// The instructor plays (the grid world's optimal planner; the buttons world's A* pursuit).
    #[arg(long)]
    pub instructor: bool,
    /// The fitted agent of this server task plays, through ActStream (--server, --token).
    #[arg(long, value_name = "NAME")]
    pub task: Option<String>,
    /// One skill plays every step: a skill package folder (e.g. skills/red, skills/robot/red)
    /// or a colour of the built-in pool (grid world: red or open-red; buttons world: red).
    #[arg(long, value_name = "DIR|NAME")]
    pub skill: Option<String>,
    /// These actions are applied (grid world; names or indices 0..6, comma-separated).
    #[arg(long, value_delimiter = ',')]
    pub actions: Option<Vec<String>>,
    #[command(flatten)]
    pub connect: ConnectArgs,
    /// Output folder: frame-0000.png… and episode.gif (earlier frame files there are removed).
    #[arg(long, default_value = "render")]
    pub out: PathBuf,
    /// Pixels per grid cell (per 25 cm tile in the buttons world), 8 to 128.
    #[arg(long, default_value_t = 32)]
    pub cell_size: u32,
    /// Milliseconds per GIF frame, 20 to 10000 (the last frame is held three times as long).
    #[arg(long, default_value_t = 300)]
    pub delay_ms: u32,
}

pub fn run(args: RenderArgs) -> Result<()> {
    if !(8..=128).contains(&args.cell_size) {
        bail!("--cell-size: {} is outside 8..=128", args.cell_size);
    }
    if !(20..=10_000).contains(&args.delay_ms) {
        bail!("--delay-ms: {} is outside 20..=10000", args.delay_ms);
    }
    let frames = match args.world {
        World::Opendoors => grid_frames(&args)?,
        World::Buttons => buttons_frames(&args)?,
    };
    let images: Vec<_> = frames
        .iter()
        .map(|f| crate::render::draw_frame(f, args.cell_size))
        .collect();
    let written = crate::render::write(&images, &args.out, args.delay_ms)?;
    let last = frames.last().expect("a first frame");
    let outcome = match last.outcome {
        Some(o) => o.describe(args.world == World::Buttons).to_string(),
        None => "not finished".into(),
    };
    println!(
        "{} steps, return {}, {outcome}: {} frames in {} (frame-0000.png …), {} ({:.1} KB)",
        frames.len() - 1,
        last.total_reward,
        written.frames.len(),
        args.out.display(),
        written.gif.display(),
        written.gif_bytes as f64 / 1024.0
    );
    Ok(())
}

fn grid_frames(args: &RenderArgs) -> Result<Vec<Frame>> {
    let ep = match &args.layout {
        Some(path) => crate::cli::load_layout(path)?,
        None => grid_spec(args)?.generate(args.seed),
    };
    let free = ep.max_steps().is_none();
    if free && (args.instructor || args.task.is_some() || args.skill.is_some()) {
        bail!(
            "--layout: the layout has no task (no order, no step limit): only --actions can play it"
        );
    }
    if let Some(actions) = &args.actions {
        return Ok(play::grid_actions(ep, &crate::cli::parse_actions(actions)?));
    }
    if args.instructor {
        return play::grid_instructor(ep, args.seed);
    }
    if let Some(name) = &args.skill {
        return play::grid_skill(ep, &grid_skill(name)?);
    }
    if let Some(task) = &args.task {
        return block_on(async {
            let mut client = crate::client::Client::connect_with(&args.connect.connect()).await?;
            play::grid_agent(&mut client, task, ep).await
        });
    }
    Ok(play::Recorder::grid(&ep, "nobody (the starting state)").frames)
}

impl RenderArgs {
    /// The order to play: `--order`, or red,blue,yellow unless a server task plays (its
    /// episode must be the one it was taught on, and only the user knows it).
    fn order(&self) -> Result<Vec<Color>> {
        match (&self.stages.order, &self.task) {
            (Some(order), _) => Ok(order.clone()),
            (None, Some(task)) => Err(crate::cli::output::Failure::Usage(format!(
                "--task {task}: a server task does not record which doors (buttons) it opens; pass --order as it was taught (e.g. --order red,blue,yellow) or --one-door"
            ))
            .into()),
            (None, None) => Ok(vec![Color::Red, Color::Blue, Color::Yellow]),
        }
    }

    /// The task flags with the order settled (render's default is red,blue,yellow in both
    /// worlds).
    fn settled(&self) -> Result<TaskArgs> {
        let mut stages = self.stages.clone();
        if stages.one_door.is_none() {
            stages.order = Some(self.order()?);
        }
        Ok(stages)
    }
}

fn grid_spec(args: &RenderArgs) -> Result<crate::env::TaskSpec> {
    args.settled()?.grid()
}

/// A grid skill: a package folder, else a colour or skill name of the embedded pool.
fn grid_skill(name: &str) -> Result<Skill> {
    let dir = Path::new(name);
    if dir.is_dir() {
        let package = SkillPackage::load(dir).with_context(|| format!("--skill {name}"))?;
        crate::cli::World::Opendoors.require(&package, "--skill")?;
        return Skill::new(package);
    }
    let packages = crate::policy::builtin::packages()?;
    let wanted = match name.parse::<Color>() {
        Ok(c) => crate::learn::skills::skill_name(c),
        Err(_) => name.to_string(),
    };
    let known: Vec<String> = packages.iter().map(|p| p.meta.name.clone()).collect();
    let package = packages
        .into_iter()
        .find(|p| p.meta.name == wanted)
        .with_context(|| {
            format!(
                "--skill {name}: not a folder, nor a skill of the embedded pool ({})",
                known.join(", ")
            )
        })?;
    Skill::new(package)
}

fn buttons_frames(args: &RenderArgs) -> Result<Vec<Frame>> {
    if args.actions.is_some() {
        bail!(
            "--actions: the buttons world's actions are continuous; play it with --instructor, --skill or --task"
        );
    }
    let ep = match &args.layout {
        Some(path) => {
            let text = std::fs::read_to_string(path)
                .with_context(|| format!("reading --layout {}", path.display()))?;
            let world: crate::robot::World = serde_json::from_str(&text)
                .with_context(|| format!("--layout {}: not a buttons world", path.display()))?;
            let order = match args.stages.one_door {
                Some(c) => vec![c],
                None => args.order()?,
            };
            if let Some(c) = order.iter().find(|c| world.button(**c).is_none()) {
                bail!("--order: the layout has no {c} button");
            }
            let max_steps = 50 * (order.len() + 1);
            crate::robot::Episode::new(world, order, max_steps)
        }
        None => {
            let spec = args.settled()?.buttons()?;
            spec.generate(args.seed)
        }
    };
    if args.instructor {
        return play::buttons_instructor(ep, args.seed);
    }
    if let Some(name) = &args.skill {
        let dir = Path::new(name);
        let package = if dir.is_dir() {
            let package = crate::learn::buttons::skills::load_skill(dir)?.0;
            crate::cli::World::Buttons.require(&package, "--skill")?;
            package
        } else {
            // A colour (or the path a built-in skill was compiled from) names the embedded
            // press skill of that colour.
            let colour = name.rsplit('/').next().unwrap_or(name);
            let Some(k) = Color::ALL.iter().position(|c| c.name() == colour) else {
                bail!(
                    "--skill {name}: not a package folder nor a colour of the built-in press skills (red, green, blue, purple, yellow, grey)"
                );
            };
            crate::policy::builtin::buttons_packages()?.swap_remove(k)
        };
        return play::buttons_skill(ep, &Skill::new(package)?);
    }
    if let Some(task) = &args.task {
        return block_on(async {
            let mut client = crate::client::Client::connect_with(&args.connect.connect()).await?;
            play::buttons_agent(&mut client, task, ep).await
        });
    }
    Ok(play::Recorder::buttons(&ep, "nobody (the starting state)").frames)
}

fn block_on<T>(f: impl std::future::Future<Output = Result<T>>) -> Result<T> {
    tokio::runtime::Builder::new_current_thread()
        .enable_all()
        .build()?
        .block_on(f)
}
