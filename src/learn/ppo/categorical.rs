//! PPO with a categorical policy over the grid world's seven actions: separate actor and
//! critic per-cell MLPs over the scaled 147-value observation (plus the memory inputs a
//! config asks for), a curriculum of task stages and the grid world's training-only shaping;
//! the loop itself is [`super::run`].

use super::{EnvStep, EpisodeEnd, LoopSettings, UpdateReport, VectorEnvs};
use crate::env::grid::VIEW;
use crate::env::memory::MemoryInputs;
use crate::env::vec_env::{VecEnv, VecStep};
use crate::env::{Action, Episode, TaskSpec};
use crate::learn::eval::{Agent, EvalResult, evaluate};
use crate::policy::skill::{ObservationSpec, greedy_on_episodes};
use crate::policy::{Activation, CellMlp, CellMlpConfig, CellMlpWeights, Mlp, MlpConfig};
use burn::prelude::*;
use burn::tensor::activation::log_softmax;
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
    let (actor_config, critic_config) = (net_config(cfg, Action::COUNT), net_config(cfg, 1));
    // Fresh actor layers are drawn even when they are replaced, so that the critic's
    // initialisation and every later draw do not depend on whether training continues.
    let fresh = actor_config.init_layers(0.01, &mut rng);
    let actor = actor_config.init_with(init_actor.unwrap_or(&fresh), &train_dev);
    let critic_weights = critic_config.init_layers(1.0, &mut rng);
    let critic = critic_config.init_with(&critic_weights, &train_dev);
    let spec = observation_spec(cfg);
    let model = ActorCritic { actor, critic };
    let mut envs = GridEnvs::new(curriculum, cfg, rng.random());

    let mut eval = |net: &Mlp| {
        let mut agent = GreedyActor {
            net,
            device: &infer_dev,
            spec: spec.clone(),
        };
        evaluate(&mut agent, eval_spec, cfg.eval_episodes, PERIODIC_EVAL_SEED)
    };
    let mut curve = Vec::new();
    let mut steps_to_target = None;
    let mut on_update = |_: &ActorCritic, r: UpdateReport<EvalResult>| {
        if steps_to_target.is_none()
            && let Some(g) = &r.greedy
            && cfg.stop_at_success.is_some_and(|s| g.success_rate >= s)
        {
            steps_to_target = Some((r.env_steps, r.wall_seconds));
        }
        let point = CurvePoint {
            env_steps: r.env_steps,
            wall_seconds: r.wall_seconds,
            mean_return: r.mean_return,
            success_rate: r.success_rate,
            episodes: r.episodes,
            policy_loss: r.policy_loss,
            value_loss: r.value_loss,
            entropy: r.entropy,
            greedy: r.greedy,
        };
        on_point(&point);
        curve.push(point);
    };
    let trained = super::run(
        model,
        &mut envs,
        &cfg.loop_settings(),
        &mut rng,
        Some(&mut eval),
        &mut on_update,
    );
    let (actor, selected_at) = match trained.best {
        Some((_, net, at)) => (net, at),
        None => (
            super::ActorCritic::greedy_actor(&trained.model, &infer_dev),
            trained.env_steps,
        ),
    };
    let actor_config =
        MlpConfig::new(actor_config.exported_sizes()).with_activation(Activation::Tanh);
    PpoOutcome {
        actor,
        selected_at,
        actor_config,
        env_steps: trained.env_steps,
        wall_seconds: started.elapsed().as_secs_f64(),
        curve,
        steps_to_target,
    }
}

impl PpoConfig {
    /// The settings of PPO's loop.
    fn loop_settings(&self) -> LoopSettings {
        LoopSettings {
            total_steps: self.total_steps,
            n_steps: self.n_steps,
            epochs: self.epochs,
            minibatches: self.minibatches,
            learning_rate: self.learning_rate,
            anneal_lr: self.anneal_lr,
            gamma: self.gamma,
            gae_lambda: self.gae_lambda,
            clip: self.clip,
            entropy_coef: self.entropy_coef,
            value_coef: self.value_coef,
            max_grad_norm: self.max_grad_norm,
            critic_warmup_updates: self.critic_warmup_updates,
            eval_every: self.eval_every,
            stop_at_success: self.stop_at_success,
            keep_best: self.keep_best,
        }
    }
}

impl super::ActorCritic for ActorCritic {
    type EnvAction = Action;
    /// The index of the sampled action.
    type Stored = usize;
    type Sampler = (CellMlp, CellMlp);

    fn action_width(&self) -> usize {
        1
    }

    fn sampler(&self) -> Self::Sampler {
        (self.actor.valid(), self.critic.valid())
    }

    fn values(sampler: &Self::Sampler, rows: &[f32], n: usize, device: &Device) -> Vec<f32> {
        sampler.1.forward_rows(rows, n, device)
    }

    fn sample(
        sampler: &Self::Sampler,
        rows: &[f32],
        n: usize,
        device: &Device,
        rng: &mut ChaCha8Rng,
        stored: &mut [usize],
        env: &mut Vec<Action>,
        logps: &mut [f32],
    ) {
        let n_actions = Action::COUNT;
        let logits = sampler.0.forward_rows(rows, n, device);
        env.clear();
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
            stored[k] = a;
            logps[k] = l[a] - m - z.ln();
            env.push(Action::ALL[a]);
        }
    }

    fn log_prob_and_entropy(
        &self,
        x: Tensor<2>,
        stored: &[usize],
        device: &Device,
    ) -> (Tensor<1>, Tensor<1>) {
        let m = stored.len();
        let act = Tensor::<1, Int>::from_data(
            TensorData::new(stored.iter().map(|&a| a as i64).collect::<Vec<_>>(), [m]),
            device,
        );
        let logp_all = log_softmax(self.actor.forward(x), 1);
        let logp = logp_all.clone().gather(1, act.reshape([m, 1])).reshape([m]);
        let entropy = (logp_all.clone().exp() * logp_all)
            .sum_dim(1)
            .mean()
            .neg()
            .reshape([1]);
        (logp, entropy)
    }

    fn value(&self, x: Tensor<2>) -> Tensor<1> {
        let m = x.dims()[0];
        self.critic.forward(x).reshape([m])
    }

    fn greedy_actor(&self, device: &Device) -> Mlp {
        let (mlp_config, weights) = self.actor.valid().export();
        mlp_config
            .init_with(&weights, device)
            .expect("exported shapes")
    }
}

/// The grid world's vectorised episodes through a curriculum, with the training-only shaping
/// of a [`PpoConfig`].
struct GridEnvs<'a> {
    envs: VecEnv,
    curriculum: &'a Curriculum,
    stage: usize,
    /// The first stage's step limit, for the speed shaping.
    max_steps: f32,
    speed_shaping: bool,
    revisit_penalty: f32,
    out: Vec<VecStep>,
}

impl<'a> GridEnvs<'a> {
    fn new(curriculum: &'a Curriculum, cfg: &PpoConfig, seed: u64) -> Self {
        assert!(
            curriculum.first().is_some_and(|(start, _)| *start == 0),
            "curriculum starts at step 0"
        );
        let mut envs = VecEnv::new(curriculum[0].1.clone(), cfg.n_envs, seed);
        if cfg.revisit_penalty != 0.0 {
            envs.track_revisits();
        }
        envs.hidden_starts(cfg.hidden_start_share);
        envs.memory_inputs(cfg.memory(), cfg.prior_sighting_share, cfg.prior_view_share);
        GridEnvs {
            envs,
            curriculum,
            stage: 0,
            max_steps: curriculum[0].1.max_steps() as f32,
            speed_shaping: cfg.speed_shaping,
            revisit_penalty: cfg.revisit_penalty,
            out: Vec::with_capacity(cfg.n_envs),
        }
    }
}

impl VectorEnvs<Action> for GridEnvs<'_> {
    fn len(&self) -> usize {
        self.envs.len()
    }

    fn obs_len(&self) -> usize {
        self.envs.obs_len()
    }

    fn observe(&mut self, out: &mut [f32]) {
        self.envs.observe(out);
    }

    fn step(&mut self, actions: &[Action], out: &mut Vec<EnvStep>) {
        self.envs.step(actions, &mut self.out);
        out.clear();
        for s in &self.out {
            let mut reward = s.reward;
            if let Some((_, len, true)) = s.finished
                && self.speed_shaping
            {
                reward = reward - 1.0 + (1.0 - 0.9 * len as f32 / self.max_steps);
            }
            if s.revisit {
                reward -= self.revisit_penalty;
            }
            out.push(EnvStep {
                reward,
                done: s.finished.is_some(),
                finished: s.finished.map(|(task_return, length, success)| EpisodeEnd {
                    task_return,
                    length,
                    success,
                }),
            });
        }
    }

    fn before_rollout(&mut self, env_steps: u64) {
        while self.stage + 1 < self.curriculum.len()
            && env_steps >= self.curriculum[self.stage + 1].0
        {
            self.stage += 1;
            self.envs.set_spec(self.curriculum[self.stage].1.clone());
        }
    }
}
