//! Who plays an episode to be drawn: given actions, the instructor, one skill package, or a
//! task's fitted agent on a server (through `ActStream`); each records one frame for the
//! start and one after every step, with the action, who chose it and the reward.

use crate::api::v1 as pb;
use crate::client::{Client, observation_with};
use crate::env::memory::MemoryInputs;
use crate::env::{Action, Color};
use crate::policy::{Observation, Skill, SkillAction};
use anyhow::{Context, Result, bail};

/// What is drawn of a world at one moment.
#[derive(Clone, Debug)]
pub enum Scene {
    Grid(crate::env::World),
    /// The arena and the agent's heading (radians, counter-clockwise from east).
    Buttons(crate::robot::World, f32),
}

/// One step as written on the frame after it.
#[derive(Clone, Debug, PartialEq)]
pub struct StepNote {
    pub action: String,
    /// Who chose the action: a skill's name and version, the instructor's current target…
    pub chooser: String,
    pub reward: f32,
}

/// How an episode ended.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Outcome {
    Success,
    /// Opened a door (pressed a button) out of order.
    Wrong,
    OutOfSteps,
}

impl Outcome {
    pub fn describe(self, buttons: bool) -> &'static str {
        match (self, buttons) {
            (Outcome::Success, _) => "success",
            (Outcome::Wrong, false) => "failed: a door out of order",
            (Outcome::Wrong, true) => "failed: a button out of order",
            (Outcome::OutOfSteps, _) => "failed: out of steps",
        }
    }
}

/// Everything one frame shows.
#[derive(Clone, Debug)]
pub struct Frame {
    pub scene: Scene,
    pub step: usize,
    pub max_steps: Option<usize>,
    pub order: Vec<Color>,
    /// Targets done so far (doors opened or buttons pressed in order).
    pub progress: usize,
    pub total_reward: f32,
    /// The step that led here (none on the first frame).
    pub note: Option<StepNote>,
    /// Set on the last frame of a finished episode.
    pub outcome: Option<Outcome>,
    /// Who plays, shown on the first frame.
    pub player: String,
}

/// Frames of one episode as it is played.
pub struct Recorder {
    pub frames: Vec<Frame>,
    player: String,
}

impl Recorder {
    pub fn grid(ep: &crate::env::Episode, player: &str) -> Recorder {
        let mut r = Recorder {
            frames: Vec::new(),
            player: player.into(),
        };
        r.push_grid(ep, None);
        r
    }

    /// Records the frame after a step of `ep`.
    pub fn push_grid(&mut self, ep: &crate::env::Episode, note: Option<StepNote>) {
        let outcome = ep.is_done().then(|| match ep.is_success() {
            true => Outcome::Success,
            false if note.as_ref().is_some_and(|n| n.reward < 0.0) => Outcome::Wrong,
            false => Outcome::OutOfSteps,
        });
        self.push(
            Scene::Grid(ep.world.clone()),
            (
                ep.steps(),
                ep.max_steps(),
                ep.order().to_vec(),
                ep.progress(),
            ),
            note,
            outcome,
        );
    }

    pub fn buttons(ep: &crate::robot::Episode, player: &str) -> Recorder {
        let mut r = Recorder {
            frames: Vec::new(),
            player: player.into(),
        };
        r.push_buttons(ep, 0.0, None);
        r
    }

    pub fn push_buttons(
        &mut self,
        ep: &crate::robot::Episode,
        heading: f32,
        note: Option<StepNote>,
    ) {
        let outcome = ep
            .is_done()
            .then(|| match (ep.is_success(), ep.wrong_press()) {
                (true, _) => Outcome::Success,
                (false, true) => Outcome::Wrong,
                (false, false) => Outcome::OutOfSteps,
            });
        self.push(
            Scene::Buttons(ep.world.clone(), heading),
            (
                ep.steps(),
                Some(ep.max_steps()),
                ep.order().to_vec(),
                ep.progress(),
            ),
            note,
            outcome,
        );
    }

    fn push(
        &mut self,
        scene: Scene,
        (step, max_steps, order, progress): (usize, Option<usize>, Vec<Color>, usize),
        note: Option<StepNote>,
        outcome: Option<Outcome>,
    ) {
        let total_reward = self.frames.last().map_or(0.0, |f| f.total_reward)
            + note.as_ref().map_or(0.0, |n| n.reward);
        self.frames.push(Frame {
            scene,
            step,
            max_steps,
            order,
            progress,
            total_reward,
            note,
            outcome,
            player: self.player.clone(),
        });
    }
}

/// Plays a grid episode with `choose` (the action and who chose it) to its end.
pub fn play_grid(
    mut ep: crate::env::Episode,
    player: &str,
    mut choose: impl FnMut(&crate::env::Episode) -> Result<(Action, String)>,
) -> Result<Vec<Frame>> {
    let mut rec = Recorder::grid(&ep, player);
    while !ep.is_done() {
        let (action, chooser) = choose(&ep)?;
        let t = ep.step(action);
        rec.push_grid(
            &ep,
            Some(StepNote {
                action: action.name().into(),
                chooser,
                reward: t.reward,
            }),
        );
    }
    Ok(rec.frames)
}

/// Given actions, applied in turn until they run out or the episode ends.
pub fn grid_actions(mut ep: crate::env::Episode, actions: &[Action]) -> Vec<Frame> {
    let mut rec = Recorder::grid(&ep, "given actions");
    for &action in actions {
        if ep.is_done() {
            break;
        }
        let t = ep.step(action);
        rec.push_grid(
            &ep,
            Some(StepNote {
                action: action.name().into(),
                chooser: "given actions".into(),
                reward: t.reward,
            }),
        );
    }
    rec.frames
}

/// The instructor's label at a step: the door it is heading for.
fn instructor_target(order: &[Color], progress: usize) -> String {
    match order.get(progress) {
        Some(c) => format!("instructor: door {} of {} ({c})", progress + 1, order.len()),
        None => "instructor".into(),
    }
}

/// The instructor's optimal plan from the start.
pub fn grid_instructor(ep: crate::env::Episode, seed: u64) -> Result<Vec<Frame>> {
    let Some(plan) = crate::env::instructor::plan_within_limit(&ep) else {
        bail!(
            "the instructor finds no solution within the step limit for seed {seed}; try another --seed"
        );
    };
    let mut plan = plan.into_iter();
    play_grid(ep, "the instructor (optimal plan)", |ep| {
        let a = plan.next().context("the plan ended before the episode")?;
        Ok((a, instructor_target(ep.order(), ep.progress())))
    })
}

/// One skill acting greedily on every step.
pub fn grid_skill(ep: crate::env::Episode, skill: &Skill) -> Result<Vec<Frame>> {
    let label = format!("skill {}", skill.name());
    play_grid(ep, &label, |ep| {
        let a = skill.act_episodes(&[ep])[0];
        Ok((a, label.clone()))
    })
}

/// The name and version a reply says chose its action.
fn chooser_of(reply: &pb::ActResponse) -> String {
    match &reply.skill {
        Some(s) => format!("{} v{}", s.name, s.version),
        None => "(no skill named)".into(),
    }
}

/// Plays an episode through one `ActStream` session on `task`: `observe` gives each step's
/// observation from `state` (none: the episode is over), `apply` steps it with the reply.
/// `grid_size` (grid world; 0 otherwise) goes with the episode's first message.
async fn stream_episode<S>(
    client: &mut Client,
    task: &str,
    grid_size: u32,
    state: &mut S,
    observe: impl Fn(&S) -> Option<pb::Observation>,
    mut apply: impl FnMut(&mut S, &pb::ActResponse) -> Result<()>,
) -> Result<()> {
    let (tx, rx) = tokio::sync::mpsc::channel::<pb::ActStreamRequest>(1);
    let mut replies = client
        .acting
        .act_stream(tokio_stream::wrappers::ReceiverStream::new(rx))
        .await
        .with_context(|| format!("ActStream on task {task:?}"))?
        .into_inner();
    let mut first = true;
    while let Some(observation) = observe(state) {
        tx.send(pb::ActStreamRequest {
            task: if first { task.into() } else { String::new() },
            observation: Some(observation),
            episode_start: first,
            grid_size: if first { grid_size } else { 0 },
            executed_action: None,
            ..Default::default()
        })
        .await
        .context("the ActStream session closed")?;
        first = false;
        let reply = replies
            .message()
            .await
            .with_context(|| format!("ActStream on task {task:?}"))?
            .context("the ActStream session ended early")?;
        apply(state, &reply)?;
    }
    Ok(())
}

/// A task's fitted agent plays a grid episode through the server. The observation carries
/// the image and the episode's own door memory and unseen-cell counts (exact; a server reads
/// what the task's skills need, and would reckon them from the images alone otherwise).
pub async fn grid_agent(
    client: &mut Client,
    task: &str,
    ep: crate::env::Episode,
) -> Result<Vec<Frame>> {
    let rec = Recorder::grid(&ep, &format!("the fitted agent of task {task}"));
    let grid_size = ep.world.size() as u32;
    let mut state = (ep, rec);
    stream_episode(
        client,
        task,
        grid_size,
        &mut state,
        |(ep, _)| (!ep.is_done()).then(|| observation_with(ep, MemoryInputs::DoorsAndUnseen)),
        |(ep, rec), reply| {
            let Some(action) = Action::from_index(reply.action as usize) else {
                bail!(
                    "the server returned action {} outside MiniGrid's seven",
                    reply.action
                );
            };
            let t = ep.step(action);
            let note = StepNote {
                action: action.name().into(),
                chooser: chooser_of(reply),
                reward: t.reward,
            };
            rec.push_grid(ep, Some(note));
            Ok(())
        },
    )
    .await?;
    Ok(state.1.frames)
}

/// `[vx, vy, press]` in words.
fn describe_press(a: &[f32]) -> String {
    let press = if a[2] > 0.0 { " press" } else { "" };
    format!("v ({:+.2}, {:+.2}){press}", a[0], a[1])
}

/// Plays a buttons episode with `choose` (the action and who chose it) to its end.
pub fn play_buttons(
    mut ep: crate::robot::Episode,
    player: &str,
    mut choose: impl FnMut(&crate::robot::Episode) -> Result<(Vec<f32>, String)>,
) -> Result<Vec<Frame>> {
    let mut rec = Recorder::buttons(&ep, player);
    let mut heading = 0.0;
    while !ep.is_done() {
        let (action, chooser) = choose(&ep)?;
        if action.len() != crate::robot::ACTION_LEN {
            bail!(
                "an action of {} values, the buttons world takes [vx, vy, press]",
                action.len()
            );
        }
        let t = ep.step(&action);
        heading = super::buttons::heading_of(&action, heading);
        let note = StepNote {
            action: describe_press(&action),
            chooser,
            reward: t.reward,
        };
        rec.push_buttons(&ep, heading, Some(note));
    }
    Ok(rec.frames)
}

pub fn buttons_instructor(ep: crate::robot::Episode, seed: u64) -> Result<Vec<Frame>> {
    let mut instructor = crate::robot::instructor::Instructor::new(&ep, seed);
    play_buttons(ep, "the instructor (A* + pursuit, noisy)", |ep| {
        let label = match ep.next_target() {
            Some(k) => format!(
                "instructor: button {} ({})",
                ep.progress() + 1,
                ep.world.buttons[k].color
            ),
            None => "instructor".into(),
        };
        Ok((instructor.act(ep).to_vec(), label))
    })
}

pub fn buttons_skill(ep: crate::robot::Episode, skill: &Skill) -> Result<Vec<Frame>> {
    let label = format!("skill {}", skill.name());
    play_buttons(ep, &label, |ep| {
        let obs = Observation::Vector(ep.observe());
        match skill.act(&[&obs]).remove(0) {
            SkillAction::Continuous(a) => Ok((a, label.clone())),
            SkillAction::Discrete(_) => bail!(
                "skill {} acts discretely; the buttons world needs [vx, vy, press]",
                skill.name()
            ),
        }
    })
}

pub async fn buttons_agent(
    client: &mut Client,
    task: &str,
    ep: crate::robot::Episode,
) -> Result<Vec<Frame>> {
    let rec = Recorder::buttons(&ep, &format!("the fitted agent of task {task}"));
    let mut state = (ep, rec, 0.0f32);
    stream_episode(
        client,
        task,
        0,
        &mut state,
        |(ep, _, _)| {
            (!ep.is_done()).then(|| pb::Observation {
                observation: ep.observe(),
                minimal: ep.minimal_obs(),
                features: ep.features(),
            })
        },
        |(ep, rec, heading), reply| {
            let a = &reply.continuous_action;
            if a.len() != crate::robot::ACTION_LEN {
                bail!("the server returned {} continuous values, the buttons world takes [vx, vy, press]", a.len());
            }
            let t = ep.step(a);
            *heading = super::buttons::heading_of(a, *heading);
            let note = StepNote {
                action: describe_press(a),
                chooser: chooser_of(reply),
                reward: t.reward,
            };
            rec.push_buttons(ep, *heading, Some(note));
            Ok(())
        },
    )
    .await?;
    Ok(state.1.frames)
}
