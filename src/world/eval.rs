//! Greedy evaluation of a batched policy on seeded episodes of a world whose observations and
//! actions are flat float vectors (the buttons and valves worlds): one evaluation loop for
//! every such world, so their skills, FIRL controllers and baselines are scored alike.

use serde::{Deserialize, Serialize};

/// Episodes played at once (one batched policy call per step).
pub const BATCH: usize = 64;

/// An episode whose observation and action are float vectors of fixed lengths.
pub trait VectorEpisode: super::Episode {
    const OBS_LEN: usize;
    const ACTION_LEN: usize;
    /// Writes the observation (`OBS_LEN` values) into `row`.
    fn observe_into(&self, row: &mut [f32]);
    /// One step with `ACTION_LEN` values; returns the reward.
    fn step_values(&mut self, action: &[f32]) -> f32;
    /// Ended by the task's own failure (a wrong button or valve), not by running out of steps.
    fn wrong_end(&self) -> bool;
}

/// A greedy evaluation's summary.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct GreedyEval {
    pub episodes: usize,
    pub seed: u64,
    pub success_rate: f64,
    pub mean_return: f64,
    pub mean_length: f64,
    /// Failed episodes that ran out of steps, and those ended by a wrong action (a task's own
    /// failure, e.g. a wrong button).
    #[serde(default)]
    pub timeouts: usize,
    #[serde(default)]
    pub wrong_ends: usize,
}

/// Plays `episodes` episodes (episode `i` is `generate(seed + i)`), [`BATCH`] at a time, with
/// `policy` mapping `n` observation rows to `n` action rows.
pub fn evaluate_vector<E: VectorEpisode>(
    policy: &mut dyn FnMut(&[f32], usize) -> Vec<f32>,
    generate: impl Fn(u64) -> E,
    episodes: usize,
    seed: u64,
) -> GreedyEval {
    let (mut ret, mut len, mut successes) = (0.0f64, 0usize, 0usize);
    let (mut wrong, mut timeouts) = (0usize, 0usize);
    let mut next = 0;
    let mut obs = vec![0f32; BATCH * E::OBS_LEN];
    while next < episodes {
        let n = BATCH.min(episodes - next);
        let mut live: Vec<(E, f32)> = (0..n)
            .map(|k| (generate(seed.wrapping_add((next + k) as u64)), 0.0))
            .collect();
        loop {
            let running: Vec<usize> = (0..n).filter(|&k| !live[k].0.is_done()).collect();
            if running.is_empty() {
                break;
            }
            for (row, &k) in obs.chunks_exact_mut(E::OBS_LEN).zip(&running) {
                live[k].0.observe_into(row);
            }
            let actions = policy(&obs[..running.len() * E::OBS_LEN], running.len());
            for (a, &k) in actions.chunks_exact(E::ACTION_LEN).zip(&running) {
                live[k].1 += live[k].0.step_values(a);
            }
        }
        for (ep, r) in &live {
            ret += *r as f64;
            len += ep.steps();
            successes += ep.is_success() as usize;
            wrong += ep.wrong_end() as usize;
            timeouts += (!ep.is_success() && !ep.wrong_end()) as usize;
        }
        next += n;
    }
    let e = episodes.max(1) as f64;
    GreedyEval {
        episodes,
        seed,
        success_rate: successes as f64 / e,
        mean_return: ret / e,
        mean_length: len as f64 / e,
        timeouts,
        wrong_ends: wrong,
    }
}
