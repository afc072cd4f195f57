//! The state of `firl teach` and what each key does to it; no terminal here, so the rules
//! are unit-tested on their own.

use crate::demo::{DemoFile, Demonstration, record_episode};
use crate::env::{Action, Episode, TaskSpec};
use crate::render::play::Frame;

/// What a key asks for.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Command {
    Act(Action),
    Keep,
    Discard,
    Restart,
    Save,
    Upload,
    Fit,
    Replay,
    /// Take over the agent's replay from the frame shown.
    TakeOver,
    Quit,
}

/// Keys in MiniGrid's `manual_control` layout (arrows, space toggles, page up/down pick up and
/// drop, enter is done) plus letters for terminals without those keys.
pub fn command_of(key: ratatui::crossterm::event::KeyCode) -> Option<Command> {
    use ratatui::crossterm::event::KeyCode::*;
    Some(match key {
        Left => Command::Act(Action::Left),
        Right => Command::Act(Action::Right),
        Up => Command::Act(Action::Forward),
        Char(' ') | Char('t') => Command::Act(Action::Toggle),
        PageUp | Char('p') => Command::Act(Action::Pickup),
        PageDown | Char('d') => Command::Act(Action::Drop),
        Enter => Command::Act(Action::Done),
        Char('k') => Command::Keep,
        Char('x') => Command::Discard,
        Char('n') => Command::Restart,
        Char('s') => Command::Save,
        Char('u') => Command::Upload,
        Char('f') => Command::Fit,
        Char('r') => Command::Replay,
        Char('o') => Command::TakeOver,
        Char('q') | Esc => Command::Quit,
        _ => return None,
    })
}

/// A fit as last reported by the server.
#[derive(Clone, Debug, PartialEq)]
pub struct FitView {
    pub job: String,
    pub state: String,
    pub epoch: u32,
    pub max_epochs: u32,
    pub loss: f64,
    pub controller_version: u32,
    pub finished: bool,
}

/// The person drives the agent's episode from a replay frame on; at its end it goes to the
/// server as a correction, and the person's own episode comes back.
#[derive(Clone, Debug)]
pub struct TakeOver {
    pub seed: u64,
    /// The step the person took over at (the agent's steps before it).
    pub at: usize,
    /// The person's episode as it was, restored afterwards.
    parked: (Episode, Vec<Action>, f32, Option<Action>),
}

/// The fitted agent's episode being shown, a frame per tick.
#[derive(Clone, Debug)]
pub struct Replay {
    pub seed: u64,
    pub frames: Vec<Frame>,
    pub shown: usize,
}

impl Replay {
    pub fn frame(&self) -> &Frame {
        &self.frames[self.shown.min(self.frames.len() - 1)]
    }

    pub fn at_end(&self) -> bool {
        self.shown + 1 >= self.frames.len()
    }
}

pub struct App {
    pub spec: TaskSpec,
    /// The seed of the episode being played; the next episode takes the next seed.
    pub seed: u64,
    pub episode: Episode,
    /// The actions of the episode being played, in order.
    pub actions: Vec<Action>,
    pub total_reward: f32,
    pub last_action: Option<Action>,
    pub kept: Vec<Demonstration>,
    pub discarded: usize,
    /// How many of `kept` are on the server already.
    pub uploaded: usize,
    pub saved_to: Option<String>,
    /// The line under the counters: what just happened or what to do next.
    pub status: String,
    pub fit: Option<FitView>,
    pub replay: Option<Replay>,
    pub takeover: Option<TakeOver>,
    /// Replays played so far (each takes a fresh held-out seed).
    pub replays: u64,
    /// A server call is under way (further server commands wait).
    pub busy: bool,
    pub quit: bool,
}

impl App {
    pub fn new(spec: TaskSpec, seed: u64) -> App {
        let episode = spec.generate(seed);
        App {
            spec,
            seed,
            episode,
            actions: Vec::new(),
            total_reward: 0.0,
            last_action: None,
            kept: Vec::new(),
            discarded: 0,
            uploaded: 0,
            saved_to: None,
            status: "Play the episode: open the doors in the order shown.".into(),
            fit: None,
            replay: None,
            takeover: None,
            replays: 0,
            busy: false,
            quit: false,
        }
    }

    /// One step of the person's episode; finished episodes take no more steps.
    pub fn act(&mut self, action: Action) {
        if self.episode.is_done() {
            self.status = "The episode is over: k keeps it, x discards it.".into();
            return;
        }
        let t = self.episode.step(action);
        self.actions.push(action);
        self.total_reward += t.reward;
        self.last_action = Some(action);
        if self.episode.is_done() {
            let how = if self.episode.is_success() {
                "success".to_string()
            } else if t.reward < 0.0 {
                "a door out of order".to_string()
            } else {
                "out of steps".to_string()
            };
            self.status = format!(
                "Episode over: {how}, return {}. k keeps it, x discards it.",
                self.total_reward
            );
        }
    }

    /// Takes over the replay at the frame shown: the agent's actions so far are replayed in
    /// a fresh episode of its seed, and the person's keys drive it from there.
    pub fn take_over(&mut self) {
        let Some(replay) = self.replay.take() else {
            self.status = "o takes over while the agent replays (r).".into();
            return;
        };
        let agent: Vec<Action> = replay.frames[1..=replay.shown.min(replay.frames.len() - 1)]
            .iter()
            .filter_map(|f| f.note.as_ref())
            .filter_map(|n| Action::ALL.iter().copied().find(|a| a.name() == n.action))
            .collect();
        let mut episode = self.spec.generate(replay.seed);
        let mut total = 0.0;
        for &a in &agent {
            if !episode.is_done() {
                total += episode.step(a).reward;
            }
        }
        let parked = (
            std::mem::replace(&mut self.episode, episode),
            std::mem::replace(&mut self.actions, agent),
            std::mem::replace(&mut self.total_reward, total),
            self.last_action.take(),
        );
        let at = self.actions.len();
        self.takeover = Some(TakeOver {
            seed: replay.seed,
            at,
            parked,
        });
        self.status = if self.episode.is_done() {
            "The agent's episode was over already; nothing to take over.".into()
        } else {
            format!(
                "You took over episode {} at step {at}: finish it; a success goes to the server as a correction.",
                replay.seed
            )
        };
        if self.episode.is_done() {
            self.end_takeover();
        }
    }

    /// A finished takeover: (seed, every action executed) for the server, and the person's
    /// own episode back.
    pub fn end_takeover(&mut self) -> Option<(u64, Vec<Action>)> {
        let t = self.takeover.take()?;
        let actions = std::mem::take(&mut self.actions);
        (
            self.episode,
            self.actions,
            self.total_reward,
            self.last_action,
        ) = t.parked;
        Some((t.seed, actions))
    }

    /// Keeps the finished episode as a demonstration (replayed from its seed and actions,
    /// so it holds exactly what the episode observed) and starts the next one.
    pub fn keep(&mut self) {
        if self.takeover.is_some() {
            self.status = "Finish the episode you took over first.".into();
            return;
        }
        if !self.episode.is_done() {
            self.status = "Finish the episode first (n restarts it).".into();
            return;
        }
        let demo = record_episode(self.spec.generate(self.seed), self.seed, &self.actions);
        let note = if demo.success {
            ""
        } else {
            " (it did not succeed)"
        };
        self.status = format!(
            "Kept episode {} ({} steps){note}; {} kept.",
            self.seed,
            demo.steps.len(),
            self.kept.len() + 1
        );
        self.kept.push(demo);
        self.next_episode();
    }

    pub fn discard(&mut self) {
        if !self.episode.is_done() {
            self.status = "Finish the episode first (n restarts it).".into();
            return;
        }
        self.discarded += 1;
        self.status = format!("Discarded episode {}.", self.seed);
        self.next_episode();
    }

    /// Starts the current episode again from its first state.
    pub fn restart(&mut self) {
        self.episode = self.spec.generate(self.seed);
        self.actions.clear();
        self.total_reward = 0.0;
        self.last_action = None;
        self.status = format!("Episode {} restarted.", self.seed);
    }

    fn next_episode(&mut self) {
        self.seed += 1;
        self.episode = self.spec.generate(self.seed);
        self.actions.clear();
        self.total_reward = 0.0;
        self.last_action = None;
    }

    /// The kept demonstrations as a `firl-demos` file.
    pub fn demo_file(&self) -> DemoFile {
        DemoFile::new(
            &self.spec,
            "person-teach",
            self.kept.first().map_or(self.seed, |d| d.seed),
            self.kept.len() + self.discarded,
            self.kept.clone(),
        )
    }

    /// Advances a replay by one frame; true while there is more to show.
    pub fn tick_replay(&mut self) -> bool {
        match &mut self.replay {
            Some(r) if !r.at_end() => {
                r.shown += 1;
                if r.at_end() {
                    let last = r.frame();
                    let how = last.outcome.map_or("not finished", |o| o.describe(false));
                    self.status = format!(
                        "The agent's episode {}: {how}, return {} in {} steps. Any key returns to your episode.",
                        r.seed, last.total_reward, last.step
                    );
                }
                true
            }
            _ => false,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::env::Color;
    use crate::env::instructor::plan_within_limit;

    /// `o` during a replay hands the agent's episode, as far as it was shown, to the person;
    /// its end gives back every action executed (the agent's, then the person's) and the
    /// person's own episode as it was.
    #[test]
    fn a_takeover_continues_the_agents_episode_and_gives_the_persons_back() {
        assert_eq!(
            command_of(ratatui::crossterm::event::KeyCode::Char('o')),
            Some(Command::TakeOver)
        );
        let spec = TaskSpec::open_doors(vec![Color::Red]);
        let mut app = App::new(spec.clone(), 5);
        app.act(Action::Left);
        let plan = plan_within_limit(&spec.generate(77)).unwrap();
        app.replay = Some(Replay {
            seed: 77,
            frames: crate::render::play::grid_actions(spec.generate(77), &plan),
            shown: 2,
        });
        app.take_over();
        let t = app.takeover.as_ref().expect("taken over");
        assert_eq!((t.seed, t.at), (77, 2));
        assert!(app.replay.is_none());
        assert_eq!(app.actions, plan[..2]);
        app.keep();
        assert!(
            app.kept.is_empty(),
            "a takeover is not kept as a demonstration"
        );
        for &a in &plan[2..] {
            app.act(a);
        }
        assert!(app.episode.is_success());
        let (seed, actions) = app.end_takeover().unwrap();
        assert_eq!((seed, actions), (77, plan.clone()));
        assert_eq!(app.actions, [Action::Left], "the person's episode is back");
        assert!(app.takeover.is_none() && !app.episode.is_done());
        app.take_over();
        assert!(app.takeover.is_none(), "no replay, nothing to take over");
    }

    #[test]
    fn a_played_episode_is_kept_as_the_demonstration_of_its_actions() {
        let spec = TaskSpec::open_doors(vec![Color::Red]);
        let mut app = App::new(spec.clone(), 5);
        let plan = plan_within_limit(&app.episode).unwrap();
        app.keep();
        assert!(app.kept.is_empty(), "an unfinished episode is not kept");
        for &a in &plan {
            app.act(a);
        }
        assert!(app.episode.is_success());
        assert!(app.status.contains("success, return 1"), "{}", app.status);
        app.act(Action::Forward);
        assert_eq!(app.actions.len(), plan.len(), "no steps after the end");
        app.keep();
        assert_eq!(app.kept.len(), 1);
        assert_eq!(app.seed, 6, "the next episode takes the next seed");
        let recorded = crate::demo::record_with_instructor(&spec, 1, 5);
        assert_eq!(
            app.kept[0], recorded.demonstrations[0],
            "same steps as the instructor's"
        );
        let file = app.demo_file();
        assert_eq!((file.attempted, file.skipped, file.seed), (1, 0, 5));
        assert_eq!(file.minimal_obs_names, ["door_open.red"]);
    }

    #[test]
    fn restart_and_discard() {
        let mut app = App::new(TaskSpec::open_doors(vec![Color::Red, Color::Blue]), 0);
        let start = app.episode.clone();
        app.act(Action::Left);
        app.restart();
        assert_eq!(app.episode, start);
        assert!(app.actions.is_empty());
        while !app.episode.is_done() {
            app.act(Action::Done);
        }
        assert!(app.status.contains("out of steps"), "{}", app.status);
        app.discard();
        assert_eq!((app.discarded, app.seed, app.kept.len()), (1, 1, 0));
    }

    #[test]
    fn keys_follow_minigrid_manual_control() {
        use ratatui::crossterm::event::KeyCode;
        assert_eq!(command_of(KeyCode::Up), Some(Command::Act(Action::Forward)));
        assert_eq!(
            command_of(KeyCode::Char(' ')),
            Some(Command::Act(Action::Toggle))
        );
        assert_eq!(
            command_of(KeyCode::PageUp),
            Some(Command::Act(Action::Pickup))
        );
        assert_eq!(command_of(KeyCode::Enter), Some(Command::Act(Action::Done)));
        assert_eq!(command_of(KeyCode::Char('z')), None);
    }
}
