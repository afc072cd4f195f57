//! How good is a skill pool for a door order, before any controller is fitted? Plays each
//! episode with the skill of the next door in order (what a perfectly fitted FIRL controller
//! does) and explains every failure: a loop (a greedy memoryless agent that revisits a state
//! never leaves it), running out of steps without looping, or a wrong door. Per stage it
//! compares the steps used with the single-door optimum from the stage's start, split by
//! whether the door was in view then, which separates slow search from slow walking, and
//! counts apart the out-of-view stages whose door was seen earlier (a remembered door).

use crate::env::instructor::plan;
use crate::env::{Action, Color, Episode, TaskSpec};
use crate::policy::Skill;
use serde::Serialize;
use std::collections::HashSet;

#[derive(Clone, Debug, Default, PartialEq, Serialize)]
pub struct PoolCheck {
    pub episodes: usize,
    pub seed: u64,
    pub successes: usize,
    /// The instructor's successes within the step limit on the same episodes.
    pub optimum_successes: usize,
    /// Failures: revisited a state (and so never left the loop), ran out of steps without
    /// looping, opened a door out of order. Every episode is a success or exactly one of these.
    pub loops: usize,
    pub slow: usize,
    pub wrong_doors: usize,
    /// Mean length of the successful episodes, and the instructor's on those episodes.
    pub mean_length: f64,
    pub optimum_length: f64,
    /// Completed stages that started with the door in view / out of view, and their mean
    /// steps beyond the single-door optimum from the stage's start.
    pub stages_in_view: usize,
    pub excess_in_view: f64,
    pub stages_out_of_view: usize,
    pub excess_out_of_view: f64,
    /// Of the out-of-view stages, those whose door the agent had seen earlier in the episode
    /// (what a skill with door memory can use), and their mean excess steps.
    pub stages_remembered: usize,
    pub excess_remembered: f64,
}

impl PoolCheck {
    pub fn success_rate(&self) -> f64 {
        self.successes as f64 / self.episodes.max(1) as f64
    }

    pub fn optimum_rate(&self) -> f64 {
        self.optimum_successes as f64 / self.episodes.max(1) as f64
    }
}

/// `pool` holds one skill per colour in [`Color::ALL`] order (as
/// [`super::skills::load_color_pool`] loads it); episode `i` uses seed `seed + i`.
pub fn check_pool(pool: &[Skill], spec: &TaskSpec, episodes: usize, seed: u64) -> PoolCheck {
    assert_eq!(pool.len(), Color::ALL.len(), "one skill per colour");
    check_with(
        &mut |ep, color| pool[color.index()].act_episodes(&[ep])[0],
        spec,
        episodes,
        seed,
    )
}

/// [`check_pool`] with the skills reading the door memory and unseen-cell counts as a server
/// session rebuilds them from the images and the actions taken
/// ([`crate::env::dead_reckoning`]) instead of the episode's own record: what a client
/// sending only the 147 image values gets.
pub fn check_pool_reckoned(
    pool: &[Skill],
    spec: &TaskSpec,
    episodes: usize,
    seed: u64,
) -> PoolCheck {
    use crate::env::dead_reckoning::DeadReckoning;
    use crate::policy::{Observation, SkillAction};
    assert_eq!(pool.len(), Color::ALL.len(), "one skill per colour");
    let mut record: Option<(DeadReckoning, Action)> = None;
    check_with(
        &mut |ep, color| {
            let image = ep.observe();
            let reckoning = match (&mut record, ep.steps()) {
                (Some((r, last)), s) if s > 0 => {
                    r.act(*last as u32)
                        .expect("a task episode stays in its grid");
                    r
                }
                (slot, _) => {
                    let fresh =
                        DeadReckoning::new(spec.size).expect("task sizes are sessions' sizes");
                    &mut slot.insert((fresh, Action::Done)).0
                }
            };
            reckoning
                .observe(&image)
                .expect("a task's images are MiniGrid images");
            let obs = Observation::Grid {
                image,
                door_memory: Some(reckoning.door_memory()),
                unseen_cells: Some(reckoning.unseen_cells()),
            };
            let action = match pool[color.index()].act(&[&obs])[0] {
                SkillAction::Discrete(a) => Action::ALL[a],
                SkillAction::Continuous(_) => unreachable!("grid skills act discretely"),
            };
            if let Some((_, last)) = &mut record {
                *last = action;
            }
            action
        },
        spec,
        episodes,
        seed,
    )
}

/// The same check with full-information single-door planners in place of the skills: the
/// ceiling of the decomposition into one skill per door.
pub fn check_planners(spec: &TaskSpec, episodes: usize, seed: u64) -> PoolCheck {
    check_with(
        &mut |ep, color| {
            single_door_plan(ep, color)
                .and_then(|p| p.first().copied())
                .unwrap_or(Action::Done)
        },
        spec,
        episodes,
        seed,
    )
}

/// [`check_pool`] for any per-door policy: `act(episode, colour)` is the action that works on
/// opening `colour`'s door.
pub fn check_with(
    act: &mut dyn FnMut(&Episode, Color) -> Action,
    spec: &TaskSpec,
    episodes: usize,
    seed: u64,
) -> PoolCheck {
    let mut c = PoolCheck {
        episodes,
        seed,
        ..PoolCheck::default()
    };
    let (mut lengths, mut optimum_lengths) = (0usize, 0usize);
    let (mut excess_in, mut excess_out, mut excess_remembered) = (0usize, 0usize, 0usize);
    for i in 0..episodes {
        let mut ep = spec.generate(seed.wrapping_add(i as u64));
        let limit = ep.max_steps().expect("a task episode has a step limit");
        let optimum = plan(&ep).map(|p| p.len()).filter(|&n| n <= limit);
        c.optimum_successes += optimum.is_some() as usize;
        let mut seen = HashSet::from([(ep.world.state_key(), ep.progress())]);
        let (mut looped, mut wrong_door) = (false, false);
        while !ep.is_done() {
            let stage = ep.progress();
            let color = ep.order()[stage];
            let start_steps = ep.steps();
            let single_door = single_door_plan(&ep, color).map(|p| p.len());
            let in_view = ep.sees_door(color);
            let remembered = !in_view && ep.door_memory().knows(color);
            while !ep.is_done() && ep.progress() == stage {
                let t = ep.step(act(&ep, color));
                wrong_door |= t.reward < 0.0;
                looped |= !seen.insert((ep.world.state_key(), ep.progress()));
            }
            if ep.progress() > stage {
                let used = ep.steps() - start_steps;
                let excess = used.saturating_sub(single_door.unwrap_or(used));
                if in_view {
                    c.stages_in_view += 1;
                    excess_in += excess;
                } else {
                    c.stages_out_of_view += 1;
                    excess_out += excess;
                }
                if remembered {
                    c.stages_remembered += 1;
                    excess_remembered += excess;
                }
            }
        }
        if ep.is_success() {
            c.successes += 1;
            lengths += ep.steps();
            optimum_lengths += optimum.unwrap_or(ep.steps());
        } else if wrong_door {
            c.wrong_doors += 1;
        } else if looped {
            c.loops += 1;
        } else {
            c.slow += 1;
        }
    }
    let per = |sum: usize, n: usize| sum as f64 / n.max(1) as f64;
    c.mean_length = per(lengths, c.successes);
    c.optimum_length = per(optimum_lengths, c.successes);
    c.excess_in_view = per(excess_in, c.stages_in_view);
    c.excess_out_of_view = per(excess_out, c.stages_out_of_view);
    c.excess_remembered = per(excess_remembered, c.stages_remembered);
    c
}

/// A shortest action sequence opening `color`'s door from the episode's current state
/// without opening any other (no step limit).
fn single_door_plan(ep: &Episode, color: Color) -> Option<Vec<Action>> {
    let mut layout = ep.layout();
    layout.task = Some(vec![color]);
    layout.max_steps = None;
    plan(&Episode::from_layout(&layout).ok()?)
}
