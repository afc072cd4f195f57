//! A fitted controller playing a world whose skills read flat float vectors and act
//! continuously (the buttons and valves worlds): the controller weighs the skills on `s^m`,
//! the heaviest skill acts, one batched skill call per skill and step.

use super::{ControllerInput, FirlModel};
use crate::policy::{Observation, Skill, SkillAction, argmax};
use crate::world::eval::{GreedyEval, VectorEpisode, evaluate_vector};

/// The batched policy (`n` observation rows → `n` action rows of `E::ACTION_LEN`) of `model`
/// over `pool`; `minimal` reads `s^m` off an observation row.
pub fn controller_policy<'a, E: VectorEpisode>(
    pool: &'a [&'a Skill],
    model: &'a FirlModel,
    minimal: impl Fn(&[f32]) -> Vec<f32> + 'a,
) -> impl FnMut(&[f32], usize) -> Vec<f32> + 'a {
    assert!(matches!(model.input, ControllerInput::Minimal { .. }));
    assert_eq!(pool.len(), model.skills());
    let k = pool.len();
    move |rows: &[f32], n: usize| {
        let len = rows.len() / n.max(1);
        let inputs: Vec<f32> = rows.chunks_exact(len).flat_map(&minimal).collect();
        let w = model.weights(&inputs, n);
        let choice: Vec<usize> = w.chunks_exact(k).map(argmax).collect();
        let mut actions = vec![0f32; n * E::ACTION_LEN];
        for (s, skill) in pool.iter().enumerate() {
            let members: Vec<usize> = (0..n).filter(|&b| choice[b] == s).collect();
            if members.is_empty() {
                continue;
            }
            let obs: Vec<Observation> = members
                .iter()
                .map(|&b| Observation::Vector(rows[b * len..(b + 1) * len].to_vec()))
                .collect();
            let refs: Vec<&Observation> = obs.iter().collect();
            for (&b, a) in members.iter().zip(skill.act(&refs)) {
                let SkillAction::Continuous(a) = a else {
                    unreachable!("a vector world's skills act continuously")
                };
                actions[b * E::ACTION_LEN..(b + 1) * E::ACTION_LEN].copy_from_slice(&a);
            }
        }
        actions
    }
}

/// Greedy success of `model` over `pool` on `episodes` episodes (`generate(seed + i)`).
pub fn evaluate_controller<E: VectorEpisode>(
    pool: &[&Skill],
    model: &FirlModel,
    minimal: impl Fn(&[f32]) -> Vec<f32>,
    generate: impl Fn(u64) -> E,
    episodes: usize,
    seed: u64,
) -> GreedyEval {
    let mut policy = controller_policy::<E>(pool, model, minimal);
    evaluate_vector(&mut policy, generate, episodes, seed)
}
