//! The valves world's demonstrator, which is no skill: bang-bang velocity (each axis at the
//! box's full ±2 toward the next valve, 0 once that axis is within `TOLERANCE`) and a twist
//! saturated at +1 when the next valve is within reach, −1 otherwise. No noise: its actions
//! differ from every skill's by their style alone (the skills move proportionally and twist
//! smoothly, see [`crate::learn::valves::skills`]).

use super::world::{Episode, TaskSpec};
use super::{ACTION_HIGH, ACTION_LEN, REACH};

/// An axis whose offset to the next valve is within this (units) gets no velocity.
pub const TOLERANCE: f32 = 0.1;

/// The instructor's action in `episode`'s current state.
pub fn act(episode: &Episode) -> [f32; ACTION_LEN] {
    let Some(v) = episode.target() else {
        return [0.0, 0.0, -ACTION_HIGH[2]];
    };
    let (p, a) = (episode.layout.valves[v], episode.agent());
    let d = [p[0] - a[0], p[1] - a[1]];
    let axis = |k: usize| {
        if d[k].abs() <= TOLERANCE {
            0.0
        } else {
            d[k].signum() * ACTION_HIGH[k]
        }
    };
    let in_reach = (d[0] * d[0] + d[1] * d[1]).sqrt() <= REACH;
    [
        axis(0),
        axis(1),
        if in_reach {
            ACTION_HIGH[2]
        } else {
            -ACTION_HIGH[2]
        },
    ]
}

/// Plays the instructor to the end of `episode`; returns the finished episode and the
/// actions it took.
pub fn demonstrate(mut episode: Episode) -> (Episode, Vec<[f32; ACTION_LEN]>) {
    let mut actions = Vec::new();
    while !episode.is_done() {
        let action = act(&episode);
        episode.step(&action);
        actions.push(action);
    }
    (episode, actions)
}

/// The instructor's success on episodes `seed .. seed + episodes` of `spec`.
pub fn success_rate(spec: &TaskSpec, episodes: usize, seed: u64) -> f64 {
    let solved = (0..episodes)
        .filter(|&i| {
            demonstrate(spec.generate(seed.wrapping_add(i as u64)))
                .0
                .is_success()
        })
        .count();
    solved as f64 / episodes.max(1) as f64
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::env::Color;

    #[test]
    fn the_instructor_is_bang_bang_and_solves_its_tasks() {
        let spec = TaskSpec::turn_valves(vec![Color::Red, Color::Green, Color::Blue]);
        let (end, actions) = demonstrate(spec.generate(11));
        assert!(end.is_success(), "{:?}", end.outcome());
        let mut ep = spec.generate(11);
        let rewards: Vec<f32> = actions.iter().map(|a| ep.step(a)).collect();
        assert_eq!(rewards.iter().filter(|&&r| r > 0.0).count(), 3);
        for a in &actions {
            assert!(a[..2].iter().all(|v| [-2.0, 0.0, 2.0].contains(v)), "{a:?}");
            assert!(a[2] == 1.0 || a[2] == -1.0);
        }
        assert_eq!(success_rate(&spec, 200, 0), 1.0);
    }
}
