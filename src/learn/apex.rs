//! APEX-DQN (Horgan et al. 2018, "Distributed Prioritized Experience Replay") on one machine,
//! the paper's value-based baseline: several actor threads with their own ε feed one shared
//! prioritized replay (initial priorities computed by the actors, as in Ape-X), and a learner
//! thread trains a dueling Q-network with n-step double-Q targets.
//!
//! To stay reproducible from its seed, actors and learner run in synchronous rounds: during a
//! round every actor collects a fixed number of steps with the parameters published at the
//! round's start while the learner, concurrently, makes a fixed number of updates on the
//! replay as it was at the start; at the barrier the actors' transitions join the replay in
//! actor order and the learner publishes its parameters. Staleness is one round, as bounded
//! as Ape-X's periodic parameter pulls.
//!
//! One file (~600 lines) for one algorithm: actors, prioritised replay and learner share
//! their buffers and the order of their steps, which is the point of reading it here.

use super::eval::{Agent, EvalResult, evaluate};
use super::grad::clip_grad_norm;
use crate::env::vec_env::scale_obs;
use crate::env::{Action, Episode, OBS_LEN, TaskSpec};
use crate::policy::tanh::tanh;
use crate::policy::{LayerWeights, MlpConfig, argmax};
use burn::nn::Linear;
use burn::optim::{AdamConfig, GradientsParams};
use burn::prelude::*;
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use serde::Serialize;
use std::collections::VecDeque;

#[derive(Clone, Debug, Serialize)]
pub struct ApexConfig {
    pub total_steps: u64,
    pub actors: usize,
    pub envs_per_actor: usize,
    /// Steps per environment per round.
    pub round_steps: usize,
    pub n_step: usize,
    pub gamma: f32,
    pub replay_capacity: usize,
    pub priority_alpha: f32,
    pub importance_beta: f32,
    pub batch: usize,
    pub learning_rate: f64,
    /// Replayed samples per environment step (sets learner updates per round).
    pub samples_per_step: f32,
    pub learning_starts: usize,
    /// Learner updates between target-network copies.
    pub target_update: usize,
    pub hidden: Vec<usize>,
    pub max_grad_norm: f32,
    /// Ape-X's per-actor exploration: ε_i = eps_base^(1 + eps_alpha·i/(N−1)).
    pub eps_base: f32,
    pub eps_alpha: f32,
    /// The same training-only speed shaping as PPO (a success pays 1 − 0.9·steps/max_steps).
    pub speed_shaping: bool,
    pub seed: u64,
    pub eval_every: u64,
    pub eval_episodes: usize,
}

impl Default for ApexConfig {
    fn default() -> Self {
        ApexConfig {
            total_steps: 2_400_000,
            actors: 4,
            envs_per_actor: 8,
            round_steps: 64,
            n_step: 3,
            gamma: 0.99,
            replay_capacity: 1 << 17,
            priority_alpha: 0.6,
            importance_beta: 0.4,
            batch: 128,
            learning_rate: 2.5e-4,
            samples_per_step: 2.0,
            learning_starts: 10_000,
            target_update: 1000,
            hidden: vec![64, 64],
            max_grad_norm: 10.0,
            eps_base: 0.4,
            eps_alpha: 7.0,
            speed_shaping: true,
            seed: 0,
            eval_every: 100_000,
            eval_episodes: 200,
        }
    }
}

/// Dueling Q-network: a tanh trunk, then `Q = V + A − mean(A)`.
#[derive(Module, Debug)]
pub struct DuelingQ {
    trunk: Vec<Linear>,
    value: Linear,
    advantage: Linear,
}

impl DuelingQ {
    pub fn forward(&self, mut x: Tensor<2>) -> Tensor<2> {
        for layer in &self.trunk {
            x = tanh(layer.forward(x));
        }
        let v = self.value.forward(x.clone());
        let a = self.advantage.forward(x);
        let mean = a.clone().mean_dim(1);
        a - mean + v
    }

    /// Host copy: trunk layers, then value, then advantage.
    pub fn export(&self) -> Vec<LayerWeights> {
        let mut layers = self.trunk.clone();
        layers.push(self.value.clone());
        layers.push(self.advantage.clone());
        crate::policy::Mlp::from_layers(layers).export()
    }

    pub fn from_weights(weights: &[LayerWeights], device: &Device) -> DuelingQ {
        let mut layers: Vec<Linear> = weights
            .iter()
            .map(|w| {
                MlpConfig::new(vec![w.inputs, w.outputs])
                    .init_with(std::slice::from_ref(w), device)
                    .expect("layer shape")
                    .layers
                    .remove(0)
            })
            .collect();
        let advantage = layers.pop().expect("advantage head");
        let value = layers.pop().expect("value head");
        DuelingQ {
            trunk: layers,
            value,
            advantage,
        }
    }

    fn init(cfg: &ApexConfig, rng: &mut impl Rng) -> Vec<LayerWeights> {
        let sizes = [vec![OBS_LEN], cfg.hidden.clone()].concat();
        let mut layers = if sizes.len() > 1 {
            crate::policy::init::orthogonal_mlp(&[sizes.clone(), vec![1]].concat(), 1.0, rng)
        } else {
            Vec::new()
        };
        layers.pop();
        let width = *sizes.last().expect("input size");
        layers.push(crate::policy::init::orthogonal_mlp(&[width, 1], 1.0, rng).remove(0));
        layers.push(
            crate::policy::init::orthogonal_mlp(&[width, Action::COUNT], 0.01, rng).remove(0),
        );
        layers
    }
}

fn q_values(net: &DuelingQ, raw: &[[u8; OBS_LEN]], device: &Device) -> Vec<f32> {
    let mut x = vec![0f32; raw.len() * OBS_LEN];
    for (k, o) in raw.iter().enumerate() {
        scale_obs(o, &mut x[k * OBS_LEN..(k + 1) * OBS_LEN]);
    }
    let x = Tensor::<2>::from_data(TensorData::new(x, [raw.len(), OBS_LEN]), device);
    net.forward(x)
        .into_data()
        .try_into_vec::<f32>()
        .expect("f32")
}

/// Greedy Q-policy, for evaluation.
pub struct GreedyQ {
    pub net: DuelingQ,
    pub device: Device,
}

impl Agent for GreedyQ {
    fn act(&mut self, episodes: &[&Episode]) -> Vec<Action> {
        let raw: Vec<_> = episodes.iter().map(|e| e.observe()).collect();
        q_values(&self.net, &raw, &self.device)
            .chunks(Action::COUNT)
            .map(|q| Action::ALL[argmax(q)])
            .collect()
    }
}

#[derive(Clone)]
struct Transition {
    obs: [u8; OBS_LEN],
    action: u8,
    /// n-step discounted (shaped) reward.
    ret: f32,
    next_obs: [u8; OBS_LEN],
    /// γ^k for the bootstrap, 0 when the episode terminated inside the window.
    discount: f32,
}

/// Proportional prioritized replay over a sum tree (Schaul et al. 2016).
struct Replay {
    capacity: usize,
    tree: Vec<f64>,
    data: Vec<Transition>,
    next: usize,
    alpha: f32,
}

impl Replay {
    fn new(capacity: usize, alpha: f32) -> Replay {
        let capacity = capacity.next_power_of_two();
        Replay {
            capacity,
            tree: vec![0.0; 2 * capacity],
            data: Vec::with_capacity(capacity),
            next: 0,
            alpha,
        }
    }

    fn len(&self) -> usize {
        self.data.len()
    }

    fn set(&mut self, index: usize, priority: f32) {
        let mut node = index + self.capacity;
        self.tree[node] = f64::from(priority.max(1e-6).powf(self.alpha));
        while node > 1 {
            node /= 2;
            self.tree[node] = self.tree[2 * node] + self.tree[2 * node + 1];
        }
    }

    fn push(&mut self, t: Transition, priority: f32) {
        let index = self.next;
        if self.data.len() < self.capacity {
            self.data.push(t);
        } else {
            self.data[index] = t;
        }
        self.set(index, priority);
        self.next = (self.next + 1) % self.capacity;
    }

    /// Leaf whose prefix-sum interval contains `mass`.
    fn find(&self, mut mass: f64) -> usize {
        let mut node = 1;
        while node < self.capacity {
            let left = self.tree[2 * node];
            if mass < left || self.tree[2 * node + 1] <= 0.0 {
                node *= 2;
            } else {
                mass -= left;
                node = 2 * node + 1;
            }
        }
        (node - self.capacity).min(self.data.len() - 1)
    }

    /// Stratified sample of `batch` indices with normalised importance weights.
    fn sample(&self, batch: usize, beta: f32, rng: &mut impl Rng) -> (Vec<usize>, Vec<f32>) {
        let total = self.tree[1];
        let n = self.len() as f64;
        let segment = total / batch as f64;
        let mut idx = Vec::with_capacity(batch);
        let mut w = Vec::with_capacity(batch);
        for b in 0..batch {
            let mass = segment * (b as f64 + rng.random::<f64>());
            let i = self.find(mass.min(total * (1.0 - 1e-12)));
            let p = self.tree[i + self.capacity] / total;
            idx.push(i);
            w.push((n * p).powf(-f64::from(beta)) as f32);
        }
        let max = w.iter().copied().fold(f32::MIN, f32::max);
        w.iter_mut().for_each(|x| *x /= max);
        (idx, w)
    }
}

/// One pending step of an n-step window: observation, action, reward, the actor's Q(s, a).
type WindowStep = ([u8; OBS_LEN], u8, f32, f32);

/// One actor: its environments, exploration rate, n-step windows and generator.
struct Actor {
    episodes: Vec<Episode>,
    windows: Vec<VecDeque<WindowStep>>,
    eps: f32,
    rng: ChaCha8Rng,
    spec: TaskSpec,
}

#[derive(Default)]
struct RoundOutput {
    transitions: Vec<(Transition, f32)>,
    /// Success of every episode that ended this round.
    finished: Vec<bool>,
}

impl Actor {
    fn new(spec: &TaskSpec, n: usize, eps: f32, seed: u64) -> Actor {
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        let episodes = (0..n).map(|_| spec.generate(rng.random())).collect();
        Actor {
            episodes,
            windows: vec![VecDeque::new(); n],
            eps,
            rng,
            spec: spec.clone(),
        }
    }

    fn round(&mut self, net: &DuelingQ, device: &Device, cfg: &ApexConfig) -> RoundOutput {
        let mut out = RoundOutput::default();
        let n = self.episodes.len();
        let mut obs: Vec<[u8; OBS_LEN]> = self.episodes.iter().map(|e| e.observe()).collect();
        let mut q = q_values(net, &obs, device);
        for _ in 0..cfg.round_steps {
            let mut actions = Vec::with_capacity(n);
            for k in 0..n {
                let qk = &q[k * Action::COUNT..(k + 1) * Action::COUNT];
                let a = if self.rng.random::<f32>() < self.eps {
                    self.rng.random_range(0..Action::COUNT)
                } else {
                    argmax(qk)
                };
                actions.push(a);
            }
            let mut ended = vec![None; n];
            for k in 0..n {
                let ep = &mut self.episodes[k];
                let t = ep.step(Action::ALL[actions[k]]);
                let mut r = t.reward;
                if t.terminated && ep.is_success() && cfg.speed_shaping {
                    let max = ep.max_steps().unwrap_or(1) as f32;
                    r = r - 1.0 + (1.0 - 0.9 * ep.steps() as f32 / max);
                }
                let q_sa = q[k * Action::COUNT + actions[k]];
                self.windows[k].push_back((obs[k], actions[k] as u8, r, q_sa));
                if t.done() {
                    ended[k] = Some((t.terminated, ep.is_success()));
                }
            }
            // Observations after the step (the final one for ended episodes).
            let after: Vec<[u8; OBS_LEN]> = self.episodes.iter().map(|e| e.observe()).collect();
            let q_after = q_values(net, &after, device);
            for k in 0..n {
                let max_next = q_after[k * Action::COUNT..(k + 1) * Action::COUNT]
                    .iter()
                    .copied()
                    .fold(f32::MIN, f32::max);
                let window_full = self.windows[k].len() >= cfg.n_step;
                match ended[k] {
                    Some((terminated, success)) => {
                        let bootstrap = if terminated { 0.0 } else { max_next };
                        while !self.windows[k].is_empty() {
                            out.transitions
                                .push(self.emit(k, &after[k], bootstrap, terminated, cfg));
                        }
                        out.finished.push(success);
                    }
                    None if window_full => {
                        out.transitions
                            .push(self.emit(k, &after[k], max_next, false, cfg));
                    }
                    None => {}
                }
            }
            for (episode, end) in self.episodes.iter_mut().zip(&ended) {
                if end.is_some() {
                    *episode = self.spec.generate(self.rng.random());
                }
            }
            obs = self.episodes.iter().map(|e| e.observe()).collect();
            q = if ended.iter().any(Option::is_some) {
                q_values(net, &obs, device)
            } else {
                q_after
            };
        }
        out
    }

    /// Pops the oldest step of window `k` as an n-step transition to `next_obs`, with its
    /// Ape-X initial priority `|G + γ^k·max Q(s') − Q(s, a)|` from the actor's own network.
    fn emit(
        &mut self,
        k: usize,
        next_obs: &[u8; OBS_LEN],
        max_next: f32,
        terminated: bool,
        cfg: &ApexConfig,
    ) -> (Transition, f32) {
        let window = &mut self.windows[k];
        let (mut ret, mut disc) = (0.0f32, 1.0f32);
        for &(_, _, r, _) in window.iter() {
            ret += disc * r;
            disc *= cfg.gamma;
        }
        let discount = if terminated { 0.0 } else { disc };
        let (obs, action, _, q_sa) = window.pop_front().expect("non-empty window");
        let priority = (ret + discount * max_next - q_sa).abs();
        (
            Transition {
                obs,
                action,
                ret,
                next_obs: *next_obs,
                discount,
            },
            priority,
        )
    }
}

#[derive(Clone, Debug, Serialize)]
pub struct ApexPoint {
    pub env_steps: u64,
    pub learner_steps: u64,
    pub wall_seconds: f64,
    /// Training episodes finished since the previous point (ε-greedy actors).
    pub train_success: f64,
    pub greedy: Option<EvalResult>,
}

pub struct ApexOutcome {
    pub weights: Vec<LayerWeights>,
    pub curve: Vec<ApexPoint>,
    pub env_steps: u64,
    pub learner_steps: u64,
    pub wall_seconds: f64,
}

impl ApexOutcome {
    pub fn greedy_policy(&self) -> GreedyQ {
        let device = Device::flex();
        GreedyQ {
            net: DuelingQ::from_weights(&self.weights, &device),
            device,
        }
    }
}

/// Trains on `spec`; periodic greedy evaluations use seeds from `eval_seed`.
// Long (~110 lines): APEX-DQN's actor/learner loop in the order of the algorithm (act,
// store, sample, learn, sync, evaluate), sharing its buffers and counters.
pub fn train(
    spec: &TaskSpec,
    cfg: &ApexConfig,
    eval_seed: u64,
    on_point: &mut dyn FnMut(&ApexPoint),
) -> ApexOutcome {
    let started = std::time::Instant::now();
    let mut rng = ChaCha8Rng::seed_from_u64(cfg.seed);
    let mut published = DuelingQ::init(cfg, &mut rng);
    let train_dev = Device::flex().autodiff();
    let mut model = DuelingQ::from_weights(&published, &train_dev);
    let mut target = DuelingQ::from_weights(&published, &Device::flex());
    let mut optim = AdamConfig::new().with_epsilon(1.5e-4).init();
    let mut replay = Replay::new(cfg.replay_capacity, cfg.priority_alpha);
    let actors_n = cfg.actors.max(1);
    let mut actors: Vec<Actor> = (0..actors_n)
        .map(|i| {
            let frac = if actors_n > 1 {
                i as f32 / (actors_n - 1) as f32
            } else {
                0.0
            };
            let eps = cfg.eps_base.powf(1.0 + cfg.eps_alpha * frac);
            Actor::new(
                spec,
                cfg.envs_per_actor,
                eps,
                cfg.seed.wrapping_mul(1000).wrapping_add(i as u64 + 1),
            )
        })
        .collect();
    let per_round = (actors_n * cfg.envs_per_actor * cfg.round_steps) as u64;
    let updates_per_round =
        ((per_round as f32 * cfg.samples_per_step) / cfg.batch as f32).ceil() as usize;
    let (mut env_steps, mut learner_steps) = (0u64, 0u64);
    let mut next_eval = cfg.eval_every;
    let (mut succ, mut finished) = (0usize, 0usize);
    let mut curve = Vec::new();
    let mut learn_rng = ChaCha8Rng::seed_from_u64(cfg.seed ^ 0x5eed);
    while env_steps < cfg.total_steps {
        let learn_now = replay.len() >= cfg.learning_starts.max(cfg.batch);
        let weights_now = published.clone();
        let (outputs, trained) = std::thread::scope(|scope| {
            let mut model = model;
            let handles: Vec<_> = actors
                .iter_mut()
                .map(|actor| {
                    let weights = &weights_now;
                    scope.spawn(move || {
                        let device = Device::flex();
                        let net = DuelingQ::from_weights(weights, &device);
                        actor.round(&net, &device, cfg)
                    })
                })
                .collect();
            if learn_now {
                for _ in 0..updates_per_round {
                    model =
                        learner_step(model, &target, &mut optim, &mut replay, cfg, &mut learn_rng);
                    learner_steps += 1;
                    if learner_steps % cfg.target_update as u64 == 0 {
                        target = DuelingQ::from_weights(&model.valid().export(), &Device::flex());
                    }
                }
            }
            let outputs: Vec<RoundOutput> = handles
                .into_iter()
                .map(|h| h.join().expect("actor thread"))
                .collect();
            (outputs, model)
        });
        model = trained;
        for out in outputs {
            for (t, p) in out.transitions {
                replay.push(t, p);
            }
            finished += out.finished.len();
            succ += out.finished.iter().filter(|&&f| f).count();
        }
        env_steps += per_round;
        published = model.valid().export();
        if cfg.eval_every > 0 && (env_steps >= next_eval || env_steps >= cfg.total_steps) {
            next_eval += cfg.eval_every;
            let device = Device::flex();
            let mut policy = GreedyQ {
                net: DuelingQ::from_weights(&published, &device),
                device,
            };
            let greedy = evaluate(&mut policy, spec, cfg.eval_episodes, eval_seed);
            let point = ApexPoint {
                env_steps,
                learner_steps,
                wall_seconds: started.elapsed().as_secs_f64(),
                train_success: succ as f64 / finished.max(1) as f64,
                greedy: Some(greedy),
            };
            (succ, finished) = (0, 0);
            on_point(&point);
            curve.push(point);
        }
    }
    ApexOutcome {
        weights: published,
        curve,
        env_steps,
        learner_steps,
        wall_seconds: started.elapsed().as_secs_f64(),
    }
}

fn learner_step(
    model: DuelingQ,
    target: &DuelingQ,
    optim: &mut burn::optim::ModuleOptimizer,
    replay: &mut Replay,
    cfg: &ApexConfig,
    rng: &mut ChaCha8Rng,
) -> DuelingQ {
    let m = cfg.batch;
    let (idx, is_w) = replay.sample(m, cfg.importance_beta, rng);
    let obs: Vec<[u8; OBS_LEN]> = idx.iter().map(|&i| replay.data[i].obs).collect();
    let next: Vec<[u8; OBS_LEN]> = idx.iter().map(|&i| replay.data[i].next_obs).collect();
    let infer = Device::flex();
    // Double Q: the online network picks the next action, the target network values it.
    let online_next = q_values(&model.valid(), &next, &infer);
    let target_next = q_values(target, &next, &infer);
    let y: Vec<f32> = idx
        .iter()
        .enumerate()
        .map(|(b, &i)| {
            let t = &replay.data[i];
            let a_star = argmax(&online_next[b * Action::COUNT..(b + 1) * Action::COUNT]);
            t.ret + t.discount * target_next[b * Action::COUNT + a_star]
        })
        .collect();
    let device = Device::flex().autodiff();
    let mut x = vec![0f32; m * OBS_LEN];
    for (k, o) in obs.iter().enumerate() {
        scale_obs(o, &mut x[k * OBS_LEN..(k + 1) * OBS_LEN]);
    }
    let x = Tensor::<2>::from_data(TensorData::new(x, [m, OBS_LEN]), &device);
    let a: Vec<i64> = idx
        .iter()
        .map(|&i| i64::from(replay.data[i].action))
        .collect();
    let a = Tensor::<1, Int>::from_data(TensorData::new(a, [m]), &device);
    let q_sa = model.forward(x).gather(1, a.reshape([m, 1])).reshape([m]);
    let y_t = Tensor::<1>::from_data(TensorData::new(y, [m]), &device);
    let w_t = Tensor::<1>::from_data(TensorData::new(is_w, [m]), &device);
    let td = y_t - q_sa;
    let td_host = td.clone().into_data().try_into_vec::<f32>().expect("f32");
    // Huber loss (δ = 1), weighted by importance sampling.
    let abs = td.clone().abs();
    let quadratic = abs.clone().clamp_max(1.0);
    let huber = quadratic.clone().square().mul_scalar(0.5) + (abs - quadratic);
    let loss = (huber * w_t).mean();
    let mut grads = GradientsParams::from_grads(loss.backward(), &model);
    clip_grad_norm(&model, &mut grads, cfg.max_grad_norm);
    let model = optim.step(cfg.learning_rate, model, grads);
    for (&i, d) in idx.iter().zip(td_host) {
        replay.set(i, d.abs());
    }
    model
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn sum_tree_samples_in_proportion_to_priority() {
        let mut replay = Replay::new(4, 1.0);
        let t = Transition {
            obs: [0; OBS_LEN],
            action: 0,
            ret: 0.0,
            next_obs: [0; OBS_LEN],
            discount: 0.0,
        };
        for p in [1.0, 3.0, 0.0, 4.0] {
            replay.push(t.clone(), p);
        }
        let mut rng = ChaCha8Rng::seed_from_u64(3);
        let mut counts = [0usize; 4];
        for _ in 0..2000 {
            let (idx, w) = replay.sample(4, 0.4, &mut rng);
            assert!(w.iter().all(|x| *x > 0.0 && *x <= 1.0));
            idx.iter().for_each(|&i| counts[i] += 1);
        }
        let total = 8000.0;
        assert!(
            (counts[0] as f64 / total - 1.0 / 8.0).abs() < 0.02,
            "{counts:?}"
        );
        assert!((counts[3] as f64 / total - 0.5).abs() < 0.02, "{counts:?}");
        assert!(counts[2] < 10, "{counts:?}");
    }

    #[test]
    fn dueling_head_round_trips_and_centres_advantages() {
        let cfg = ApexConfig {
            hidden: vec![8],
            ..ApexConfig::default()
        };
        let mut rng = ChaCha8Rng::seed_from_u64(0);
        let w = DuelingQ::init(&cfg, &mut rng);
        let device = Device::flex();
        let net = DuelingQ::from_weights(&w, &device);
        assert_eq!(net.export(), w);
        let q = q_values(&net, &[[1u8; OBS_LEN]], &device);
        // mean(Q) = V because the advantages are centred.
        let v_only = {
            let h = &w[0];
            let x: Vec<f32> = (0..OBS_LEN)
                .map(|k| 1.0 / crate::env::OBS_MAX[k % 3])
                .collect();
            let hidden: Vec<f32> = (0..h.outputs)
                .map(|o| {
                    (h.bias[o]
                        + (0..OBS_LEN)
                            .map(|i| h.weight[o * OBS_LEN + i] * x[i])
                            .sum::<f32>())
                    .tanh()
                })
                .collect();
            w[1].bias[0]
                + hidden
                    .iter()
                    .zip(&w[1].weight)
                    .map(|(a, b)| a * b)
                    .sum::<f32>()
        };
        let mean = q.iter().sum::<f32>() / q.len() as f32;
        assert!((mean - v_only).abs() < 1e-4, "{mean} vs {v_only}");
    }
}
