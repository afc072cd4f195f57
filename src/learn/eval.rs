//! Evaluation: run an agent greedily on seeded episodes and summarise success and return.

use crate::env::{Action, Episode, TaskSpec};
use crate::policy::Skill;
use serde::Serialize;

/// Anything that picks actions for a batch of live episodes.
pub trait Agent {
    fn act(&mut self, episodes: &[&Episode]) -> Vec<Action>;
}

impl Agent for Skill {
    fn act(&mut self, episodes: &[&Episode]) -> Vec<Action> {
        self.act_episodes(episodes)
    }
}

#[derive(Clone, Debug, Serialize, PartialEq)]
pub struct EvalResult {
    pub episodes: usize,
    pub seed: u64,
    pub success_rate: f64,
    pub mean_return: f64,
    pub std_return: f64,
    pub mean_length: f64,
    /// Failed episodes that ran out of steps, and those ended by opening a wrong door.
    pub timeouts: usize,
    pub wrong_doors: usize,
}

/// Plays `episodes` episodes (episode `i` from seed `seed + i`), `batch` at a time.
pub fn evaluate(agent: &mut dyn Agent, spec: &TaskSpec, episodes: usize, seed: u64) -> EvalResult {
    const BATCH: usize = 64;
    let (mut returns, mut lengths, mut successes) = (Vec::new(), Vec::new(), 0usize);
    let (mut timeouts, mut wrong_doors) = (0usize, 0usize);
    let mut next = 0;
    while next < episodes {
        let n = BATCH.min(episodes - next);
        let mut live: Vec<Episode> = (0..n)
            .map(|k| spec.generate(seed.wrapping_add((next + k) as u64)))
            .collect();
        let mut ret = vec![0f32; n];
        while live.iter().any(|e| !e.is_done()) {
            let idx: Vec<usize> = (0..n).filter(|&k| !live[k].is_done()).collect();
            let refs: Vec<&Episode> = idx.iter().map(|&k| &live[k]).collect();
            let actions = agent.act(&refs);
            for (&k, action) in idx.iter().zip(actions) {
                let t = live[k].step(action);
                ret[k] += t.reward;
                timeouts += t.truncated as usize;
                wrong_doors += (t.reward < 0.0) as usize;
            }
        }
        for (k, ep) in live.iter().enumerate() {
            returns.push(ret[k] as f64);
            lengths.push(ep.steps() as f64);
            successes += ep.is_success() as usize;
        }
        next += n;
    }
    let mean = |v: &[f64]| v.iter().sum::<f64>() / v.len().max(1) as f64;
    let mean_return = mean(&returns);
    let var = returns
        .iter()
        .map(|r| (r - mean_return).powi(2))
        .sum::<f64>()
        / returns.len().max(1) as f64;
    EvalResult {
        episodes,
        seed,
        success_rate: successes as f64 / episodes.max(1) as f64,
        mean_return,
        std_return: var.sqrt(),
        mean_length: mean(&lengths),
        timeouts,
        wrong_doors,
    }
}

/// A uniformly random agent, the floor every learner must beat.
pub struct RandomAgent(pub rand_chacha::ChaCha8Rng);

impl Agent for RandomAgent {
    fn act(&mut self, episodes: &[&Episode]) -> Vec<Action> {
        episodes
            .iter()
            .map(|_| crate::env::task::random_action(&mut self.0))
            .collect()
    }
}
