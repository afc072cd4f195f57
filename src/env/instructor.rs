//! The instructor: an exact breadth-first planner over (position, direction, door states,
//! progress) that solves door episodes in the minimum number of steps. It stands in for a
//! human at the keyboard when recording demonstrations.

use super::grid::{Action, Cell, DIR_TO_VEC, DoorState};
use super::task::Episode;
use std::collections::VecDeque;

/// Most doors the planner tracks (its state space grows as 2^doors).
pub const MAX_PLANNED_DOORS: usize = 10;

/// Actions the planner considers, in tie-breaking order (pickup, drop and done never help).
const PLAN_ACTIONS: [Action; 4] = [Action::Left, Action::Right, Action::Forward, Action::Toggle];

#[derive(Clone, Copy, PartialEq, Eq, Debug)]
struct State {
    x: usize,
    y: usize,
    dir: u8,
    open_mask: u16,
    progress: u8,
}

/// The shortest action sequence that completes the episode's task from its current state,
/// never opening a door out of order. `None` when no sequence exists (or the episode has no
/// task). The step limit is not applied here; compare the length with the steps left.
pub fn plan(episode: &Episode) -> Option<Vec<Action>> {
    plan_ordered(episode, &mut |_| [0, 1, 2, 3])
}

/// A shortest plan like [`plan`], but ties between equally short paths broken at random
/// (seeded): the order in which each state's actions are tried is shuffled. What a person
/// does who takes any of several equally short paths; the gate's separation check
/// (`learn::firl::separation`) records its demonstrations with it.
pub fn plan_with_ties(episode: &Episode, seed: u64) -> Option<Vec<Action>> {
    use rand::SeedableRng;
    use rand::seq::SliceRandom;
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(seed);
    plan_ordered(episode, &mut |_| {
        let mut order = [0, 1, 2, 3];
        order.shuffle(&mut rng);
        order
    })
}

/// The breadth-first search behind both planners; `order` gives, for each expanded state,
/// the order in which [`PLAN_ACTIONS`] are tried (the first path found to a state is kept).
// Long (~110 lines): one breadth-first search, its state encoding and path rebuild kept
// together so the visited-state rule reads in one place.
fn plan_ordered(
    episode: &Episode,
    order: &mut dyn FnMut(usize) -> [usize; 4],
) -> Option<Vec<Action>> {
    let order_len = episode.order().len();
    if order_len == 0 || episode.is_done() {
        return None;
    }
    let world = &episode.world;
    let n = world.size();
    let doors: Vec<((usize, usize), DoorState)> = world.doors().map(|(p, _, s)| (p, s)).collect();
    assert!(
        doors.len() <= MAX_PLANNED_DOORS,
        "planner supports at most {MAX_PLANNED_DOORS} doors"
    );
    let door_at = |x: usize, y: usize| doors.iter().position(|&(p, _)| p == (x, y));
    let target_index: Vec<usize> = episode
        .target_positions()
        .iter()
        .map(|&p| door_at(p.0, p.1).expect("target is a door"))
        .collect();
    let all_targets: u16 = target_index.iter().fold(0, |m, &d| m | 1 << d);

    let masks = 1usize << doors.len();
    let index = |s: &State| {
        ((((s.progress as usize) * masks + s.open_mask as usize) * n + s.y) * n + s.x) * 4
            + s.dir as usize
    };
    let mut parent: Vec<u32> = vec![u32::MAX; (order_len + 1) * masks * n * n * 4];
    let start_mask = doors
        .iter()
        .enumerate()
        .filter(|(_, (_, s))| *s == DoorState::Open)
        .fold(0u16, |m, (k, _)| m | 1 << k);
    let start = State {
        x: world.agent_pos.0,
        y: world.agent_pos.1,
        dir: world.agent_dir,
        open_mask: start_mask,
        progress: episode.progress() as u8,
    };
    let is_goal =
        |s: &State| s.progress as usize == order_len && s.open_mask & all_targets == all_targets;
    if is_goal(&start) {
        return Some(Vec::new());
    }
    let mut actions_taken: Vec<u8> = vec![0; parent.len()];
    parent[index(&start)] = index(&start) as u32;
    let mut queue = VecDeque::from([start]);
    let cell_walkable = |x: usize, y: usize, mask: u16| match world.get(x, y) {
        Cell::Empty => true,
        Cell::Door { .. } => door_at(x, y).is_some_and(|d| mask & (1 << d) != 0),
        _ => false,
    };
    while let Some(s) = queue.pop_front() {
        for a in order(index(&s)) {
            let action = PLAN_ACTIONS[a];
            let mut next = s;
            match action {
                Action::Left => next.dir = (s.dir + 3) % 4,
                Action::Right => next.dir = (s.dir + 1) % 4,
                Action::Forward | Action::Toggle => {
                    let (dx, dy) = DIR_TO_VEC[s.dir as usize];
                    let (fx, fy) = ((s.x as i32 + dx) as usize, (s.y as i32 + dy) as usize);
                    if fx >= n || fy >= n {
                        continue;
                    }
                    if action == Action::Forward {
                        if !cell_walkable(fx, fy, s.open_mask) {
                            continue;
                        }
                        (next.x, next.y) = (fx, fy);
                    } else {
                        let Some(d) = door_at(fx, fy) else { continue };
                        if doors[d].1 == DoorState::Locked {
                            continue; // the planner does not fetch keys
                        }
                        let bit = 1u16 << d;
                        if s.open_mask & bit != 0 {
                            next.open_mask &= !bit;
                        } else {
                            match target_index.iter().position(|&t| t == d) {
                                Some(k) if k == s.progress as usize => next.progress += 1,
                                Some(k) if k < s.progress as usize => {}
                                _ => continue, // out of order or a distractor: the episode would fail
                            }
                            next.open_mask |= bit;
                        }
                    }
                }
                _ => unreachable!(),
            }
            let k = index(&next);
            if parent[k] != u32::MAX {
                continue;
            }
            parent[k] = index(&s) as u32;
            actions_taken[k] = a as u8;
            if is_goal(&next) {
                let mut path = Vec::new();
                let mut cur = k;
                let root = index(&start);
                while cur != root {
                    path.push(PLAN_ACTIONS[actions_taken[cur] as usize]);
                    cur = parent[cur] as usize;
                }
                path.reverse();
                return Some(path);
            }
            queue.push_back(next);
        }
    }
    None
}

/// The optimal plan if it fits in the episode's remaining steps.
pub fn plan_within_limit(episode: &Episode) -> Option<Vec<Action>> {
    let plan = plan(episode)?;
    let left = episode
        .max_steps()
        .map_or(usize::MAX, |m| m - episode.steps());
    (plan.len() <= left).then_some(plan)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::env::{Color, Layout, TaskSpec};

    #[test]
    fn plans_are_optimal_on_a_hand_checked_layout() {
        // Agent at (1,1) facing east; red door at (3,1): forward once, then toggle.
        let layout = Layout::from_json(
            r#"{"size": 7, "agent": {"pos": [1, 1], "dir": 0},
                "doors": [{"pos": [3, 1], "color": "red", "state": "closed"},
                          {"pos": [1, 3], "color": "blue", "state": "closed"}],
                "task": ["red", "blue"]}"#,
        )
        .unwrap();
        let ep = Episode::from_layout(&layout).unwrap();
        let p = plan(&ep).unwrap();
        // forward, toggle (red); then right, forward, forward, right faces blue at (1,3) from (2,3).
        use Action::*;
        assert_eq!(
            p,
            vec![Forward, Toggle, Right, Forward, Forward, Right, Toggle]
        );
    }

    #[test]
    fn executing_a_plan_succeeds_with_the_full_reward() {
        let spec = TaskSpec::open_doors(vec![Color::Red, Color::Blue, Color::Yellow]);
        let mut solved = 0;
        for seed in 0..100 {
            let mut ep = spec.generate(seed);
            let Some(actions) = plan_within_limit(&ep) else {
                continue;
            };
            let ret: f32 = actions.iter().map(|&a| ep.step(a).reward).sum();
            assert!(ep.is_success(), "seed {seed}");
            assert_eq!(ret, 3.0);
            solved += 1;
        }
        assert!(solved >= 90, "solved {solved}/100");
    }

    #[test]
    fn an_enclosed_target_is_unsolvable() {
        let layout = Layout::from_json(
            r#"{"size": 5, "agent": {"pos": [1, 1], "dir": 0},
                "walls": [[2, 2], [3, 1]], "doors": [{"pos": [3, 3], "color": "red", "state": "closed"}],
                "objects": [{"type": "ball", "color": "red", "pos": [2, 1]}, {"type": "ball", "color": "blue", "pos": [1, 2]}],
                "task": ["red"]}"#,
        )
        .unwrap();
        assert_eq!(plan(&Episode::from_layout(&layout).unwrap()), None);
    }
}
