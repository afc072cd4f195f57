//! `firl teach`'s flags; the terminal app is `crate::teach`.

use super::TaskArgs;
use super::access::ConnectArgs;
use anyhow::Result;
use clap::Args;
use std::path::PathBuf;

#[derive(Args, Debug)]
pub struct TeachArgs {
    /// The door task of the episodes.
    #[command(flatten)]
    pub stages: TaskArgs,
    /// Seed of the first episode; each next episode takes the next seed.
    #[arg(long, default_value_t = 0)]
    pub seed: u64,
    /// Where `s` saves the kept episodes (firl-demos JSON).
    #[arg(long, default_value = "teach-demos.json")]
    pub out: PathBuf,
    /// The server task the demonstrations teach (uploads, fits and replays use it).
    #[arg(long, default_value = "taught")]
    pub task: String,
    /// Create the task over the built-in pool on the first upload if the server lacks it.
    #[arg(long)]
    pub create_task: bool,
    /// Milliseconds per step when the fitted agent replays.
    #[arg(long, default_value_t = 300)]
    pub replay_delay_ms: u64,
    #[command(flatten)]
    pub connect: ConnectArgs,
}

pub fn run(args: TeachArgs) -> Result<()> {
    crate::teach::run(crate::teach::Settings {
        spec: args.stages.grid()?,
        seed: args.seed,
        out: args.out,
        task: args.task,
        create_task: args.create_task,
        replay_delay_ms: args.replay_delay_ms,
        connect: args.connect.connect(),
    })
}
