//! `firl teach`: a person demonstrates a door task in the terminal (ratatui + crossterm).
//! Each finished episode is kept or discarded; kept ones are saved as a `firl-demos` file
//! and uploaded to a server as demonstrations of a task, a fit is started and watched, and
//! the fitted agent replays a fresh episode through `ActStream`. The terminal is restored on
//! exit, on error and on panic (ratatui's hook). With NO_COLOR set the screen is drawn without
//! colour; the grid's letters and glyphs say what the colours say (`view`).

pub mod app;
pub mod remote;
pub mod view;

use crate::client::Connect;
use crate::env::TaskSpec;
use anyhow::{Context, Result};
use app::{App, Command, Replay, command_of};
use ratatui::crossterm::event::{self, Event, KeyEventKind};
use remote::{Remote, Report};
use std::path::PathBuf;
use std::sync::mpsc;
use std::time::{Duration, Instant};

/// What a teaching session needs (`firl teach`'s flags, `crate::cli::teach`).
#[derive(Clone, Debug)]
pub struct Settings {
    /// The door task of the episodes.
    pub spec: TaskSpec,
    /// Seed of the first episode; each next episode takes the next seed.
    pub seed: u64,
    /// Where `s` saves the kept episodes.
    pub out: PathBuf,
    /// The server task the demonstrations teach.
    pub task: String,
    /// Create the task over the built-in pool on the first upload if the server lacks it.
    pub create_task: bool,
    /// Milliseconds per step when the fitted agent replays (10..=5000).
    pub replay_delay_ms: u64,
    pub connect: Connect,
}

pub fn run(args: Settings) -> Result<()> {
    if !(10..=5000).contains(&args.replay_delay_ms) {
        anyhow::bail!(
            "--replay-delay-ms: {} is outside 10..=5000",
            args.replay_delay_ms
        );
    }
    let rt = tokio::runtime::Builder::new_multi_thread()
        .worker_threads(1)
        .enable_all()
        .build()?;
    let remote = Remote {
        connect: args.connect.clone(),
        task: args.task.clone(),
        create_task: args.create_task,
    };
    let mut app = App::new(args.spec.clone(), args.seed);
    let mut terminal = ratatui::try_init().context("setting up the terminal")?;
    let result = event_loop(&mut terminal, &mut app, &args, &remote, &rt);
    ratatui::restore();
    let kept = app.kept.len();
    println!(
        "firl teach: {kept} kept, {} discarded, {} uploaded{}",
        app.discarded,
        app.uploaded,
        app.saved_to
            .map_or(String::new(), |p| format!(", saved to {p}"))
    );
    rt.shutdown_timeout(Duration::from_secs(1));
    result
}

fn event_loop(
    terminal: &mut ratatui::DefaultTerminal,
    app: &mut App,
    args: &Settings,
    remote: &Remote,
    rt: &tokio::runtime::Runtime,
) -> Result<()> {
    let (tx, rx) = mpsc::channel::<Report>();
    let delay = Duration::from_millis(args.replay_delay_ms);
    let mut next_tick = Instant::now() + delay;
    let server = remote.connect.url.clone();
    // https://no-color.org: set and not empty.
    let no_colour = std::env::var_os("NO_COLOR").is_some_and(|v| !v.is_empty());
    while !app.quit {
        terminal.draw(|f| {
            view::draw(f, app, &server, &remote.task);
            if no_colour {
                view::without_colour(f.buffer_mut());
            }
        })?;
        while let Ok(report) = rx.try_recv() {
            apply_report(app, report);
        }
        let wait = next_tick
            .saturating_duration_since(Instant::now())
            .min(Duration::from_millis(50));
        if event::poll(wait)?
            && let Event::Key(key) = event::read()?
            && key.kind != KeyEventKind::Release
        {
            if app.replay.as_ref().is_some_and(|r| r.at_end()) {
                app.replay = None; // any key returns to the person's episode
                app.status = "Back to your episode.".into();
                continue;
            }
            if let Some(cmd) = command_of(key.code) {
                handle(app, cmd, args, remote, rt, &tx);
            }
        }
        if Instant::now() >= next_tick {
            app.tick_replay();
            next_tick = Instant::now() + delay;
        }
    }
    Ok(())
}

fn handle(
    app: &mut App,
    cmd: Command,
    args: &Settings,
    remote: &Remote,
    rt: &tokio::runtime::Runtime,
    tx: &mpsc::Sender<Report>,
) {
    let server_call = matches!(cmd, Command::Upload | Command::Fit | Command::Replay);
    if server_call && app.busy {
        app.status = "Still waiting for the server; try again when it answers.".into();
        return;
    }
    if app.replay.is_some() && !matches!(cmd, Command::Quit | Command::TakeOver) {
        return; // the replay plays to its end first, unless the person takes over
    }
    match cmd {
        Command::TakeOver => app.take_over(),
        Command::Act(a) => {
            app.act(a);
            if app.takeover.is_some() && app.episode.is_done() {
                let success = app.episode.is_success();
                let (seed, actions) = app.end_takeover().expect("a takeover");
                if success {
                    app.status = format!("Sending your correction of episode {seed}…");
                    let spec = app.spec.clone();
                    remote.spawn(rt, tx.clone(), move |r, tx| {
                        r.correct(tx, spec, seed, actions)
                    });
                } else {
                    app.status = format!(
                        "Episode {seed} failed after your takeover: no correction kept. Back to your episode."
                    );
                }
            }
        }
        Command::Keep => app.keep(),
        Command::Discard => app.discard(),
        Command::Restart => app.restart(),
        Command::Quit => app.quit = true,
        Command::Save => {
            if app.kept.is_empty() {
                app.status = "Nothing kept to save yet.".into();
                return;
            }
            match app.demo_file().save(&args.out) {
                Ok(()) => {
                    let path = args.out.display().to_string();
                    app.status = format!("Saved {} demonstrations to {path}.", app.kept.len());
                    app.saved_to = Some(path);
                }
                Err(e) => app.status = format!("Saving to {} failed: {e:#}", args.out.display()),
            }
        }
        Command::Upload => {
            let pending = app.kept[app.uploaded..].to_vec();
            if pending.is_empty() {
                app.status = "Nothing new to upload: keep an episode first.".into();
                return;
            }
            app.busy = true;
            app.status = format!(
                "Uploading {} demonstrations to task {}…",
                pending.len(),
                remote.task
            );
            let already = app.uploaded;
            remote.spawn(rt, tx.clone(), move |r, tx| r.upload(tx, pending, already));
        }
        Command::Fit => {
            app.busy = true;
            app.status = format!("Starting a fit of task {}…", remote.task);
            remote.spawn(rt, tx.clone(), |r, tx| r.fit(tx));
        }
        Command::Replay => {
            app.busy = true;
            app.replays += 1;
            let seed = crate::reproduce::held_out_seed(args.seed) + app.replays;
            app.status = format!("The fitted agent plays episode {seed}…");
            let spec = app.spec.clone();
            remote.spawn(rt, tx.clone(), move |r, tx| r.replay(tx, spec, seed));
        }
    }
}

fn apply_report(app: &mut App, report: Report) {
    match report {
        Report::Status(s) => app.status = s,
        Report::Uploaded { count, message } => {
            app.uploaded = count;
            app.status = message;
        }
        Report::Fit(view) => {
            app.status = if view.finished {
                format!(
                    "Fit {} {}: controller v{}. r replays the agent.",
                    view.job, view.state, view.controller_version
                )
            } else {
                format!(
                    "Fit {} {}: epoch {}, loss {:.2e}",
                    view.job, view.state, view.epoch, view.loss
                )
            };
            app.fit = Some(view);
        }
        Report::Replay { seed, frames } => {
            app.status = format!("The fitted agent plays episode {seed}; o takes over.");
            app.replay = Some(Replay {
                seed,
                frames,
                shown: 0,
            });
        }
        Report::Failed(e) => app.status = format!("Error: {e}"),
        Report::Done => app.busy = false,
    }
}
