//! A batch of independent button episodes stepped together, with automatic resets and the
//! training-only reward shaping, for Gaussian PPO (`learn::ppo::gaussian::ContinuousEnvs`).

use crate::learn::ppo::VectorEnvs;
use crate::learn::ppo::gaussian::{ContinuousEnvs, EnvStep, EpisodeEnd};
use crate::robot::instructor::{Occupancy, field_at};
use crate::robot::task::{Episode, TaskSpec};
use crate::robot::world::{AGENT_RADIUS, BUTTON_RADIUS, REACH};
use crate::robot::{ACTION_LEN, OBS_LEN};
use parry2d::math::Vector;
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use serde::{Deserialize, Serialize};

/// Training seeds have this bit set; evaluation and demonstration seeds stay below it, so no
/// training episode is ever an evaluation episode.
pub const TRAINING_SEED_BIT: u64 = 1 << 63;

/// Reward shaping for training only; evaluation scores the task's own rewards.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Shaping {
    /// Each step also pays this times the decrease of the route length (metres) from the agent
    /// to the next button's reach, so moving toward the next button pays. The route length is
    /// the instructor's grid distance field (around walls and buttons), so the shaping does not
    /// lead into dead ends behind walls.
    pub progress: f32,
    /// Charged for every step that starts with the next button in reach and does not press
    /// it, so the policy's mean (the greedy action) presses rather than relying on sampling
    /// noise to press.
    #[serde(default)]
    pub idle_in_reach: f32,
    /// Charged for every press with the next button out of reach, so the policy's mean
    /// presses only where it should (a press near another unpressed button fails the task).
    #[serde(default)]
    pub stray_press: f32,
    /// MiniGrid-style: pressing the last button pays `1 − 0.9·steps/max_steps` instead of 1,
    /// so the quicker route is preferred.
    pub speed: bool,
}

impl Default for Shaping {
    fn default() -> Self {
        Shaping {
            progress: 1.0,
            idle_in_reach: 0.1,
            stray_press: 0.05,
            speed: true,
        }
    }
}

pub struct RobotEnvs {
    spec: TaskSpec,
    episodes: Vec<Episode>,
    /// Per episode: its occupancy grid and the distance field to its next button.
    fields: Vec<Field>,
    /// The task reward so far of each running episode.
    returns: Vec<f32>,
    shaping: Shaping,
    seeds: ChaCha8Rng,
}

impl RobotEnvs {
    /// `n` episodes of `spec`; every episode seed is drawn from a stream seeded by `seed`
    /// (with `TRAINING_SEED_BIT` set).
    pub fn new(spec: TaskSpec, n: usize, seed: u64, shaping: Shaping) -> RobotEnvs {
        let mut seeds = ChaCha8Rng::seed_from_u64(seed);
        let episodes: Vec<Episode> = (0..n)
            .map(|_| spec.generate(seeds.random::<u64>() | TRAINING_SEED_BIT))
            .collect();
        RobotEnvs {
            spec,
            fields: episodes.iter().map(Field::new).collect(),
            episodes,
            returns: vec![0.0; n],
            shaping,
            seeds,
        }
    }

    pub fn episodes(&self) -> &[Episode] {
        &self.episodes
    }
}

/// An episode's occupancy grid and the distance field to the button it was computed for.
struct Field {
    occupancy: Occupancy,
    target: Option<(usize, Vec<f32>)>,
}

impl Field {
    fn new(ep: &Episode) -> Field {
        Field {
            occupancy: Occupancy::new(&ep.world),
            target: None,
        }
    }

    /// The route length from the agent to the next button's reach (the straight gap where
    /// the grid has no route), and the button.
    fn route_to_next(&mut self, ep: &Episode) -> Option<(usize, f32)> {
        let k = ep.next_target()?;
        if self.target.as_ref().is_none_or(|(t, _)| *t != k) {
            let b = ep.world.buttons[k].pos;
            let reach = BUTTON_RADIUS + AGENT_RADIUS + REACH;
            let field = self
                .occupancy
                .distance_field(Vector::new(b[0], b[1]), reach);
            self.target = Some((k, field));
        }
        let (_, field) = self.target.as_ref().expect("set above");
        let pos = Vector::new(ep.world.agent[0], ep.world.agent[1]);
        Some((
            k,
            field_at(field, pos).unwrap_or_else(|| ep.world.gap_to_button(k)),
        ))
    }
}

impl VectorEnvs<f32> for RobotEnvs {
    fn len(&self) -> usize {
        self.episodes.len()
    }

    fn obs_len(&self) -> usize {
        OBS_LEN
    }

    fn observe(&mut self, out: &mut [f32]) {
        for (ep, row) in self.episodes.iter().zip(out.chunks_exact_mut(OBS_LEN)) {
            ep.observe_into(row);
        }
    }

    fn step(&mut self, actions: &[f32], out: &mut Vec<EnvStep>) {
        assert_eq!(actions.len(), self.episodes.len() * ACTION_LEN);
        out.clear();
        for (k, action) in actions.chunks_exact(ACTION_LEN).enumerate() {
            let ep = &mut self.episodes[k];
            let field = &mut self.fields[k];
            let before = field.route_to_next(ep);
            let in_reach =
                ep.next_target().is_some() && ep.world.button_in_reach() == ep.next_target();
            let (idle, stray) = (action[2] <= 0.0 && in_reach, action[2] > 0.0 && !in_reach);
            let t = ep.step(action);
            self.returns[k] += t.reward;
            let mut reward = t.reward;
            if let (Some((target, g0)), Some((now, g1))) = (before, field.route_to_next(ep))
                && target == now
            {
                reward += self.shaping.progress * (g0 - g1);
            }
            if idle {
                reward -= self.shaping.idle_in_reach;
            }
            if stray {
                reward -= self.shaping.stray_press;
            }
            if ep.is_success() && self.shaping.speed {
                reward -= 0.9 * ep.steps() as f32 / ep.max_steps() as f32;
            }
            let mut s = EnvStep {
                reward,
                done: t.done(),
                finished: None,
            };
            if t.done() {
                s.finished = Some(EpisodeEnd {
                    task_return: self.returns[k],
                    length: ep.steps(),
                    success: ep.is_success(),
                });
                self.returns[k] = 0.0;
                self.episodes[k] = self
                    .spec
                    .generate(self.seeds.random::<u64>() | TRAINING_SEED_BIT);
                self.fields[k] = Field::new(&self.episodes[k]);
            }
            out.push(s);
        }
    }
}

impl ContinuousEnvs for RobotEnvs {
    fn action_len(&self) -> usize {
        ACTION_LEN
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::env::Color;
    use crate::robot::instructor::Instructor;

    #[test]
    fn shaping_pays_progress_and_speed_and_episodes_restart() {
        let spec = TaskSpec::press_one(Color::Red);
        let mut envs = RobotEnvs::new(spec.clone(), 2, 9, Shaping::default());
        let first = envs.episodes()[0].clone();
        let mut instructors: Vec<Instructor> = envs
            .episodes()
            .iter()
            .map(|ep| Instructor::new(ep, 0))
            .collect();
        let (mut shaped, mut task, mut ended) = (0.0, 0.0, None);
        let mut out = Vec::new();
        for _ in 0..100 {
            let actions: Vec<f32> = envs
                .episodes()
                .iter()
                .zip(&mut instructors)
                .flat_map(|(ep, i)| i.act(ep))
                .collect();
            envs.step(&actions, &mut out);
            shaped += out[0].reward;
            if let Some(end) = out[0].finished {
                task = end.task_return;
                ended = Some(end);
                break;
            }
        }
        let end = ended.expect("the instructor finishes");
        assert!(end.success && task == 1.0);
        // Shaped: the route length closed (at least the start gap, as far as the start
        // route) plus 1 − 0.9·t/100; the instructor never idles in reach.
        let gap0 = first.world.gap_to_button(0);
        let mut f = Field::new(&first);
        let route0 = f.route_to_next(&first).unwrap().1;
        let expect = route0 + 1.0 - 0.9 * end.length as f32 / 100.0;
        assert!(route0 >= gap0 - 0.15, "{route0} vs {gap0}");
        assert!((shaped - expect).abs() < 0.1, "{shaped} vs {expect}");
        assert_ne!(envs.episodes()[0].world, first.world, "a fresh episode");
        assert_eq!(envs.episodes()[0].steps(), 0);
    }
}
