//! Proximal Policy Optimization (Schulman et al. 2017) on burn's flex backend: separate
//! actor and critic MLPs over the scaled 147-value observation, vectorised seeded
//! environments, GAE, clipped surrogate, value loss, entropy bonus, minibatch epochs,
//! advantage normalisation, global gradient-norm clipping and a linearly annealed learning rate.

use super::eval::{Agent, EvalResult, evaluate};
use super::grad::clip_grad_norm;
use crate::env::grid::VIEW;
use crate::env::memory::MemoryInputs;
use crate::env::vec_env::{VecEnv, VecStep};
use crate::env::{Action, Episode, TaskSpec};
use crate::learn::gae::gae;
use crate::policy::skill::{ObservationSpec, greedy_on_episodes};
use crate::policy::{Activation, CellMlp, CellMlpConfig, CellMlpWeights, Mlp, MlpConfig};
use burn::optim::{AdamConfig, GradientsParams};
use burn::prelude::*;
use burn::tensor::activation::log_softmax;
use rand::seq::SliceRandom;
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use serde::{Deserialize, Serialize};

#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct PpoConfig {
    pub total_steps: u64,
    pub n_envs: usize,
    pub n_steps: usize,
    pub epochs: usize,
    pub minibatches: usize,
    pub learning_rate: f64,
    pub anneal_lr: bool,
    pub gamma: f32,
    pub gae_lambda: f32,
    pub clip: f32,
    pub entropy_coef: f32,
    pub value_coef: f32,
    pub max_grad_norm: f32,
    pub hidden: Vec<usize>,
    /// Features per view cell of a shared first layer (0: plain MLP); see `policy::cell_mlp`.
    pub cell_embed: usize,
    /// Start the shared per-cell layer as value-threshold detectors (`policy::threshold_detectors`).
    #[serde(default)]
    pub cell_detectors: bool,
    /// MiniGrid-style speed shaping for training only: a success pays `1 − 0.9·steps/max_steps`
    /// instead of 1, so the shortest route is preferred.
    pub speed_shaping: bool,
    /// Training-only shaping: subtracted from the reward of every step that returns to a state
    /// (whole world and agent) already visited in the episode. A memoryless greedy policy
    /// that revisits a state loops forever, so this teaches the greedy policy not to loop.
    #[serde(default)]
    pub revisit_penalty: f32,
    /// Training only: this share of new episodes is redrawn until the target door starts out
    /// of view, to train the search for a door the agent cannot see.
    #[serde(default)]
    pub hidden_start_share: f64,
    /// Updates at the start that train only the critic (for a warm-started actor, so a fresh
    /// critic's advantages do not undo it).
    #[serde(default)]
    pub critic_warmup_updates: usize,
    /// The policy reads the episode's door memory (`env::memory`) after the image.
    #[serde(default)]
    pub door_memory: bool,
    /// Training only, with `door_memory`: each door of a new episode is marked as seen before
    /// the start with this probability, as on a later stage of a multi-door task.
    #[serde(default)]
    pub prior_sighting_share: f64,
    /// With `door_memory`, the policy also reads the unseen-cell counts (`env::memory`).
    #[serde(default)]
    pub unseen_cells: bool,
    /// Training only, with `door_memory`: a new episode starts after the views from a few
    /// random poses (cells explored, doors remembered) with this probability.
    #[serde(default)]
    pub prior_view_share: f64,
    pub seed: u64,
    /// Greedy evaluation every this many env steps (0: never) on `eval_episodes` episodes.
    pub eval_every: u64,
    pub eval_episodes: usize,
    /// Stop early once a periodic greedy evaluation reaches this success rate.
    pub stop_at_success: Option<f64>,
    /// Return the actor of the best periodic greedy evaluation rather than the last one.
    pub keep_best: bool,
}

impl Default for PpoConfig {
    fn default() -> Self {
        PpoConfig {
            total_steps: 1_000_000,
            n_envs: 16,
            n_steps: 128,
            epochs: 4,
            minibatches: 8,
            learning_rate: 5e-4,
            anneal_lr: true,
            gamma: 0.99,
            gae_lambda: 0.95,
            clip: 0.2,
            entropy_coef: 0.01,
            value_coef: 0.5,
            max_grad_norm: 0.5,
            hidden: vec![64, 64],
            cell_embed: 20,
            cell_detectors: true,
            speed_shaping: true,
            revisit_penalty: 0.0,
            hidden_start_share: 0.0,
            critic_warmup_updates: 0,
            door_memory: false,
            prior_sighting_share: 0.0,
            unseen_cells: false,
            prior_view_share: 0.0,
            seed: 0,
            eval_every: 50_000,
            eval_episodes: 500,
            stop_at_success: None,
            keep_best: true,
        }
    }
}

#[derive(Module, Debug)]
pub struct ActorCritic {
    pub actor: CellMlp,
    pub critic: CellMlp,
}

/// One row of the learning curve.
#[derive(Clone, Debug, Serialize)]
pub struct CurvePoint {
    pub env_steps: u64,
    pub wall_seconds: f64,
    /// Over training episodes finished since the previous point (stochastic policy).
    pub mean_return: f64,
    pub success_rate: f64,
    pub episodes: usize,
    pub policy_loss: f32,
    pub value_loss: f32,
    pub entropy: f32,
    /// Periodic greedy evaluation, when one ran at this point.
    pub greedy: Option<EvalResult>,
}

pub struct PpoOutcome {
    pub actor: Mlp,
    /// Env steps at which the returned actor was taken (the best periodic evaluation).
    pub selected_at: u64,
    pub actor_config: MlpConfig,
    pub env_steps: u64,
    pub wall_seconds: f64,
    pub curve: Vec<CurvePoint>,
    /// Env steps at the first greedy evaluation that reached `stop_at_success` (if any).
    pub steps_to_target: Option<(u64, f64)>,
}

/// Greedy actor over the observation `spec` describes, usable by [`evaluate`].
pub struct GreedyActor<'a> {
    pub net: &'a Mlp,
    pub device: &'a Device,
    pub spec: ObservationSpec,
}

impl Agent for GreedyActor<'_> {
    fn act(&mut self, episodes: &[&Episode]) -> Vec<Action> {
        greedy_on_episodes(self.net, self.device, &self.spec, episodes)
    }
}

/// What a policy trained with `cfg` reads.
pub fn observation_spec(cfg: &PpoConfig) -> ObservationSpec {
    ObservationSpec::with_memory(cfg.memory())
}

impl PpoConfig {
    /// What the policy reads after the image.
    pub fn memory(&self) -> MemoryInputs {
        match (self.door_memory, self.unseen_cells) {
            (false, _) => MemoryInputs::None,
            (true, false) => MemoryInputs::Doors,
            (true, true) => MemoryInputs::DoorsAndUnseen,
        }
    }
}

/// Features of the layer over the door memory.
const MEMORY_FEATURES: usize = 16;

/// Seeds for the periodic greedy evaluations (disjoint from the final evaluation's default).
pub const PERIODIC_EVAL_SEED: u64 = 500_000_000;

fn scalar(t: Tensor<1>) -> f32 {
    t.into_scalar::<f32>()
}

/// A training curriculum: `(first env step, task)` stages in increasing order, the first at 0.
pub type Curriculum = [(u64, TaskSpec)];

/// The actor (`outputs` = 7) or critic (1) network a config trains.
pub fn net_config(cfg: &PpoConfig, outputs: usize) -> CellMlpConfig {
    let cfg_net = CellMlpConfig::new(
        VIEW * VIEW,
        3,
        cfg.cell_embed,
        [cfg.hidden.clone(), vec![outputs]].concat(),
    )
    .with_detectors(cfg.cell_detectors);
    if cfg.door_memory {
        cfg_net
            .with_extra(cfg.memory().len())
            .with_extra_embed(MEMORY_FEATURES)
    } else {
        cfg_net
    }
}

/// Trains a policy on the `curriculum`; `on_point` sees every curve point as it is produced.
///
/// Periodic greedy evaluations run on `eval_spec` (the distribution the skill is meant for,
/// which may be harder than the curriculum's stages) with their own seeds.
pub fn train(
    curriculum: &Curriculum,
    eval_spec: &TaskSpec,
    cfg: &PpoConfig,
    on_point: &mut dyn FnMut(&CurvePoint),
) -> PpoOutcome {
    train_from(curriculum, eval_spec, cfg, None, on_point)
}

/// [`train`], with the actor optionally starting from given weights (as
/// [`CellMlpConfig::split_exported`] returns them) instead of fresh ones.
pub fn train_from(
    curriculum: &Curriculum,
    eval_spec: &TaskSpec,
    cfg: &PpoConfig,
    init_actor: Option<&CellMlpWeights>,
    on_point: &mut dyn FnMut(&CurvePoint),
) -> PpoOutcome {
    let started = std::time::Instant::now();
    let train_dev = Device::flex().autodiff();
    let infer_dev = Device::flex();
    let mut rng = ChaCha8Rng::seed_from_u64(cfg.seed);
    let n_actions = Action::COUNT;
    let (actor_config, critic_config) = (net_config(cfg, n_actions), net_config(cfg, 1));
    // Fresh actor layers are drawn even when they are replaced, so that the critic's
    // initialisation and every later draw do not depend on whether training continues.
    let fresh = actor_config.init_layers(0.01, &mut rng);
    let actor = actor_config.init_with(init_actor.unwrap_or(&fresh), &train_dev);
    let critic_weights = critic_config.init_layers(1.0, &mut rng);
    let critic = critic_config.init_with(&critic_weights, &train_dev);
    let spec = observation_spec(cfg);
    let obs_len = spec.len();
    let mut model = ActorCritic { actor, critic };
    let mut optim = AdamConfig::new().with_epsilon(1e-5).init();

    let (n, t_len) = (cfg.n_envs, cfg.n_steps);
    let batch = n * t_len;
    let minibatch = batch / cfg.minibatches.max(1);
    assert!(
        curriculum.first().is_some_and(|(start, _)| *start == 0),
        "curriculum starts at step 0"
    );
    let mut stage = 0;
    let mut envs = VecEnv::new(curriculum[0].1.clone(), n, rng.random());
    if cfg.revisit_penalty != 0.0 {
        envs.track_revisits();
    }
    envs.hidden_starts(cfg.hidden_start_share);
    envs.memory_inputs(cfg.memory(), cfg.prior_sighting_share, cfg.prior_view_share);
    let max_steps = curriculum[0].1.max_steps() as f32;
    let mut obs = vec![0f32; (t_len + 1) * n * obs_len];
    let (mut actions, mut logps, mut values) = (
        vec![0usize; batch],
        vec![0f32; batch],
        vec![0f32; (t_len + 1) * n],
    );
    let (mut rewards, mut ended) = (vec![0f32; batch], vec![false; batch]);
    let mut step_out: Vec<VecStep> = Vec::with_capacity(n);
    let mut chosen = vec![Action::Done; n];
    let updates = cfg.total_steps.div_ceil(batch as u64).max(1);
    let mut env_steps = 0u64;
    let mut curve = Vec::new();
    let mut steps_to_target = None;
    let (mut ep_returns, mut ep_successes) = (Vec::new(), 0usize);
    let mut next_eval = cfg.eval_every;
    let mut best: Option<(f64, Mlp, u64)> = None;
    // Each rollout starts from the last row of the previous one.
    let last_row = t_len * n * obs_len;
    envs.observe(&mut obs[last_row..]);

    for update in 0..updates {
        while stage + 1 < curriculum.len() && env_steps >= curriculum[stage + 1].0 {
            stage += 1;
            envs.set_spec(curriculum[stage].1.clone());
        }
        let lr = if cfg.anneal_lr {
            cfg.learning_rate * (1.0 - update as f64 / updates as f64)
        } else {
            cfg.learning_rate
        };
        // Rollout with a frozen copy on the inference device.
        let actor_inf = model.actor.valid();
        let critic_inf = model.critic.valid();
        obs.copy_within(last_row..last_row + n * obs_len, 0);
        for t in 0..t_len {
            let rows = &obs[t * n * obs_len..(t + 1) * n * obs_len];
            let logits = actor_inf.forward_rows(rows, n, &infer_dev);
            let v = critic_inf.forward_rows(rows, n, &infer_dev);
            values[t * n..(t + 1) * n].copy_from_slice(&v);
            for k in 0..n {
                let l = &logits[k * n_actions..(k + 1) * n_actions];
                let m = l.iter().cloned().fold(f32::NEG_INFINITY, f32::max);
                let z: f32 = l.iter().map(|x| (x - m).exp()).sum();
                let mut u = rng.random::<f32>() * z;
                let mut a = n_actions - 1;
                for (j, x) in l.iter().enumerate() {
                    u -= (x - m).exp();
                    if u <= 0.0 {
                        a = j;
                        break;
                    }
                }
                actions[t * n + k] = a;
                logps[t * n + k] = l[a] - m - z.ln();
                chosen[k] = Action::ALL[a];
            }
            envs.step(&chosen, &mut step_out);
            for (k, s) in step_out.iter().enumerate() {
                let mut r = s.reward;
                if let Some((ret, len, success)) = s.finished {
                    ep_returns.push(ret as f64);
                    ep_successes += success as usize;
                    if success && cfg.speed_shaping {
                        r = r - 1.0 + (1.0 - 0.9 * len as f32 / max_steps);
                    }
                }
                if s.revisit {
                    r -= cfg.revisit_penalty;
                }
                rewards[t * n + k] = r;
                ended[t * n + k] = s.finished.is_some();
            }
            envs.observe(&mut obs[(t + 1) * n * obs_len..(t + 2) * n * obs_len]);
        }
        env_steps += batch as u64;
        let last = critic_inf.forward_rows(&obs[t_len * n * obs_len..], n, &infer_dev);
        values[t_len * n..].copy_from_slice(&last);

        // Generalised advantage estimation; truncation is treated as termination (the
        // observation carries no clock).
        let (adv, returns) = gae(
            &rewards,
            &values,
            &ended,
            n,
            t_len,
            cfg.gamma,
            cfg.gae_lambda,
        );

        // During the critic warm-up the actor's loss terms weigh nothing.
        let actor_weight = if update < cfg.critic_warmup_updates as u64 {
            0.0
        } else {
            1.0
        };
        let mut order: Vec<usize> = (0..batch).collect();
        let (mut pl, mut vl, mut en) = (0.0, 0.0, 0.0);
        for _ in 0..cfg.epochs {
            order.shuffle(&mut rng);
            for mb in order.chunks(minibatch) {
                let m = mb.len();
                let mut x = Vec::with_capacity(m * obs_len);
                for &i in mb {
                    x.extend_from_slice(&obs[i * obs_len..(i + 1) * obs_len]);
                }
                let mut mb_adv: Vec<f32> = mb.iter().map(|&i| adv[i]).collect();
                let mean = mb_adv.iter().sum::<f32>() / m as f32;
                let std = (mb_adv.iter().map(|a| (a - mean).powi(2)).sum::<f32>()
                    / (m as f32 - 1.0).max(1.0))
                .sqrt();
                mb_adv
                    .iter_mut()
                    .for_each(|a| *a = (*a - mean) / (std + 1e-8));
                let x = Tensor::<2>::from_data(TensorData::new(x, [m, obs_len]), &train_dev);
                let act = Tensor::<1, Int>::from_data(
                    TensorData::new(
                        mb.iter().map(|&i| actions[i] as i64).collect::<Vec<_>>(),
                        [m],
                    ),
                    &train_dev,
                );
                let f = |v: Vec<f32>| Tensor::<1>::from_data(TensorData::new(v, [m]), &train_dev);
                let old_logp = f(mb.iter().map(|&i| logps[i]).collect());
                let ret = f(mb.iter().map(|&i| returns[i]).collect());
                let adv_t = f(mb_adv);

                let logp_all = log_softmax(model.actor.forward(x.clone()), 1);
                let logp = logp_all.clone().gather(1, act.reshape([m, 1])).reshape([m]);
                let ratio = (logp - old_logp).exp();
                let surr1 = ratio.clone() * adv_t.clone();
                let surr2 = ratio.clamp(1.0 - cfg.clip, 1.0 + cfg.clip) * adv_t;
                let policy_loss = surr1.min_pair(surr2).mean().neg();
                let entropy = (logp_all.clone().exp() * logp_all)
                    .sum_dim(1)
                    .mean()
                    .neg()
                    .reshape([1]);
                let value = model.critic.forward(x).reshape([m]);
                let value_loss = (value - ret).square().mean().mul_scalar(0.5);
                let loss = (policy_loss.clone() - entropy.clone().mul_scalar(cfg.entropy_coef))
                    .mul_scalar(actor_weight)
                    + value_loss.clone().mul_scalar(cfg.value_coef);
                let mut grads = GradientsParams::from_grads(loss.backward(), &model);
                clip_grad_norm(&model, &mut grads, cfg.max_grad_norm);
                model = optim.step(lr, model, grads);
                pl = scalar(policy_loss);
                vl = scalar(value_loss);
                en = scalar(entropy);
            }
        }

        let mut greedy = None;
        if cfg.eval_every > 0 && env_steps >= next_eval {
            next_eval += cfg.eval_every;
            let (mlp_config, weights) = model.actor.valid().export();
            let net = mlp_config
                .init_with(&weights, &infer_dev)
                .expect("exported shapes");
            let mut agent = GreedyActor {
                net: &net,
                device: &infer_dev,
                spec: spec.clone(),
            };
            let r = evaluate(&mut agent, eval_spec, cfg.eval_episodes, PERIODIC_EVAL_SEED);
            if steps_to_target.is_none() && cfg.stop_at_success.is_some_and(|s| r.success_rate >= s)
            {
                steps_to_target = Some((env_steps, started.elapsed().as_secs_f64()));
            }
            if cfg.keep_best
                && best
                    .as_ref()
                    .is_none_or(|(score, _, _)| r.success_rate >= *score)
            {
                best = Some((r.success_rate, net.clone(), env_steps));
            }
            greedy = Some(r);
        }
        let point = CurvePoint {
            env_steps,
            wall_seconds: started.elapsed().as_secs_f64(),
            mean_return: ep_returns.iter().sum::<f64>() / ep_returns.len().max(1) as f64,
            success_rate: ep_successes as f64 / ep_returns.len().max(1) as f64,
            episodes: ep_returns.len(),
            policy_loss: pl,
            value_loss: vl,
            entropy: en,
            greedy,
        };
        ep_returns.clear();
        ep_successes = 0;
        on_point(&point);
        curve.push(point);
        if steps_to_target.is_some() {
            break;
        }
    }
    let (actor, selected_at) = match best {
        Some((_, net, at)) => (net, at),
        None => {
            let (mlp_config, weights) = model.actor.valid().export();
            (
                mlp_config
                    .init_with(&weights, &infer_dev)
                    .expect("exported shapes"),
                env_steps,
            )
        }
    };
    let actor_config =
        MlpConfig::new(actor_config.exported_sizes()).with_activation(Activation::Tanh);
    PpoOutcome {
        actor,
        selected_at,
        actor_config,
        env_steps,
        wall_seconds: started.elapsed().as_secs_f64(),
        curve,
        steps_to_target,
    }
}
