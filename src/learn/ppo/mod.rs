//! Proximal Policy Optimization (Schulman et al. 2017) on burn's flex backend, one training
//! loop for every action distribution: vectorised seeded environments, GAE, clipped surrogate,
//! value loss, entropy bonus, minibatch epochs, per-minibatch advantage normalisation, global
//! gradient-norm clipping, an optionally annealed learning rate, periodic greedy evaluations
//! that keep the best actor and may stop the run early.
//!
//! What differs between distributions is behind [`ActorCritic`]: how the rollout samples an
//! action and how the update scores it. [`categorical`] trains the grid world's discrete
//! skills, [`gaussian`] the continuous worlds' skills.

pub mod categorical;
pub mod gaussian;
mod update;

pub use categorical::{
    ActorCritic as CategoricalActorCritic, Curriculum, CurvePoint, GreedyActor, PERIODIC_EVAL_SEED,
    PpoConfig, PpoOutcome, net_config, observation_spec, train, train_from,
};

use crate::learn::gae::gae;
use crate::policy::Mlp;
use burn::module::Module;
use burn::optim::AdamConfig;
use burn::prelude::*;
use rand_chacha::ChaCha8Rng;

/// Outcome of one batched step for one environment.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct EnvStep {
    /// The reward to learn from (the task's plus any training-only shaping).
    pub reward: f32,
    /// The episode ended on this step (success, failure or step limit); the environment has
    /// already started the next one. Truncation counts as termination: the observation
    /// carries no clock.
    pub done: bool,
    /// Set when the episode ended on this step.
    pub finished: Option<EpisodeEnd>,
}

/// A finished episode, as the task scores it (without shaping).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct EpisodeEnd {
    pub task_return: f32,
    pub length: usize,
    pub success: bool,
}

/// A batch of independent environments stepped together with actions of type `A`, each
/// starting a fresh seeded episode when one ends.
pub trait VectorEnvs<A> {
    fn len(&self) -> usize;
    fn is_empty(&self) -> bool {
        self.len() == 0
    }
    fn obs_len(&self) -> usize;
    /// Writes every environment's observation (`len() × obs_len()`, row-major).
    fn observe(&mut self, out: &mut [f32]);
    /// Steps every environment with its action (`actions` holds each environment's in turn).
    fn step(&mut self, actions: &[A], out: &mut Vec<EnvStep>);
    /// Called before each rollout with the env steps taken so far (a curriculum changes its
    /// stage here).
    fn before_rollout(&mut self, _env_steps: u64) {}
}

/// An actor-critic and its action distribution: what PPO's loop needs to know of a policy.
pub trait ActorCritic: Module {
    /// What the environments are stepped with.
    type EnvAction: Copy;
    /// One value of a sampled action as the rollout stores it (`action_width` per action).
    type Stored: Copy + Default;
    /// The frozen copy that samples a rollout (shared with the thread that computes the
    /// critic's values meanwhile).
    type Sampler: Sync;

    fn action_width(&self) -> usize;
    fn sampler(&self) -> Self::Sampler;
    /// The critic's value of each of the `n` observation `rows`.
    fn values(sampler: &Self::Sampler, rows: &[f32], n: usize, device: &Device) -> Vec<f32>;
    /// Samples one action for each of the `n` observation `rows`: its stored form into
    /// `stored` (`n × action_width`), what the environment is stepped with into `env` (cleared
    /// first), and its log-probability into `logps`.
    #[allow(clippy::too_many_arguments)]
    fn sample(
        sampler: &Self::Sampler,
        rows: &[f32],
        n: usize,
        device: &Device,
        rng: &mut ChaCha8Rng,
        stored: &mut [Self::Stored],
        env: &mut Vec<Self::EnvAction>,
        logps: &mut [f32],
    );
    /// The log-probability of each of a minibatch's stored actions (`[m]`) under the current
    /// policy at observations `x` (`[m, obs_len]`), and the policy's entropy (`[1]`).
    fn log_prob_and_entropy(
        &self,
        x: Tensor<2>,
        stored: &[Self::Stored],
        device: &Device,
    ) -> (Tensor<1>, Tensor<1>);
    /// The critic's value at observations `x` (`[m, obs_len]` → `[m]`).
    fn value(&self, x: Tensor<2>) -> Tensor<1>;
    /// The actor as a plain network on the inference device, for greedy evaluation.
    fn greedy_actor(&self, device: &Device) -> Mlp;
}

/// The settings of the loop every distribution shares.
#[derive(Clone, Debug)]
pub struct LoopSettings {
    pub total_steps: u64,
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
    /// Updates at the start that train only the critic.
    pub critic_warmup_updates: usize,
    /// Greedy evaluation every this many env steps (0: never).
    pub eval_every: u64,
    /// Stop early once a periodic greedy evaluation reaches this success rate.
    pub stop_at_success: Option<f64>,
    /// Return the actor of the best periodic greedy evaluation rather than the last one.
    pub keep_best: bool,
}

/// A greedy evaluation's summary, as the loop compares them.
pub trait Scored: Clone {
    fn success_rate(&self) -> f64;
}

impl Scored for crate::learn::eval::EvalResult {
    fn success_rate(&self) -> f64 {
        self.success_rate
    }
}

impl Scored for crate::world::GreedyEval {
    fn success_rate(&self) -> f64 {
        self.success_rate
    }
}

/// What one update reports (a learning-curve point, before a distribution adds its own).
pub struct UpdateReport<E> {
    pub env_steps: u64,
    pub wall_seconds: f64,
    /// Over training episodes finished since the previous report (stochastic policy, task
    /// rewards without shaping).
    pub mean_return: f64,
    pub success_rate: f64,
    pub episodes: usize,
    /// The last minibatch's policy loss, value loss and entropy.
    pub policy_loss: f32,
    pub value_loss: f32,
    pub entropy: f32,
    /// The greedy evaluation of this update, when one ran.
    pub greedy: Option<E>,
}

/// The end of a run.
pub struct Trained<M, E> {
    pub model: M,
    /// The best periodic evaluation, its actor and the env steps it was taken at (with
    /// `keep_best`).
    pub best: Option<(E, Mlp, u64)>,
    pub last_eval: Option<E>,
    pub env_steps: u64,
}

/// A periodic greedy evaluation of an actor.
pub type Evaluator<'a, E> = dyn FnMut(&Mlp) -> E + 'a;

/// The rollout buffer of one update.
struct Rollout<S> {
    /// `(n_steps + 1) × n_envs` rows: the last row bootstraps and starts the next rollout.
    obs: Vec<f32>,
    stored: Vec<S>,
    logps: Vec<f32>,
    /// `(n_steps + 1) × n_envs`.
    values: Vec<f32>,
    rewards: Vec<f32>,
    dones: Vec<bool>,
}

/// Statistics of finished training episodes since the last report.
#[derive(Default)]
struct EpisodeStats {
    returns: Vec<f64>,
    successes: usize,
}

/// Trains `model` on `envs` with `cfg`, drawing samples and minibatch orders from `rng`;
/// `evaluate` (when given) runs the periodic greedy evaluations, `on_update` sees the model
/// and the report after every update. The run stops after `cfg.total_steps` env steps, or
/// at the first evaluation that reaches `cfg.stop_at_success`.
pub fn run<M: ActorCritic, E: Scored>(
    mut model: M,
    envs: &mut dyn VectorEnvs<M::EnvAction>,
    cfg: &LoopSettings,
    rng: &mut ChaCha8Rng,
    mut evaluate: Option<&mut Evaluator<'_, E>>,
    on_update: &mut dyn FnMut(&M, UpdateReport<E>),
) -> Trained<M, E> {
    let started = std::time::Instant::now();
    let train_dev = Device::flex().autodiff();
    let infer_dev = Device::flex();
    let mut optim = AdamConfig::new().with_epsilon(1e-5).init();
    let (n, t_len, obs_len) = (envs.len(), cfg.n_steps, envs.obs_len());
    let width = model.action_width();
    let batch = n * t_len;
    let minibatch = (batch / cfg.minibatches.max(1)).max(1);
    let updates = cfg.total_steps.div_ceil(batch as u64).max(1);
    let mut buf = Rollout {
        obs: vec![0.0; (t_len + 1) * n * obs_len],
        stored: vec![M::Stored::default(); batch * width],
        logps: vec![0.0; batch],
        values: vec![0.0; (t_len + 1) * n],
        rewards: vec![0.0; batch],
        dones: vec![false; batch],
    };
    let mut env_steps = 0u64;
    let mut selection = Selection {
        next_eval: cfg.eval_every,
        best: None,
        last_eval: None,
    };
    envs.observe(&mut buf.obs[t_len * n * obs_len..]);

    for update in 0..updates {
        envs.before_rollout(env_steps);
        let lr = if cfg.anneal_lr {
            cfg.learning_rate * (1.0 - update as f64 / updates as f64)
        } else {
            cfg.learning_rate
        };
        let stats = rollout(envs, &model, &infer_dev, rng, &mut buf, t_len);
        env_steps += batch as u64;
        let (adv, returns) = gae(
            &buf.rewards,
            &buf.values,
            &buf.dones,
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
        let step = update::Minibatches {
            cfg,
            lr,
            minibatch,
            obs_len,
            width,
            actor_weight,
            device: &train_dev,
        };
        let (updated, (pl, vl, en)) = step.epochs(model, &mut optim, &buf, &adv, &returns, rng);
        model = updated;

        let greedy = match evaluate.as_deref_mut() {
            Some(eval) => selection.evaluate(&model, env_steps, cfg, eval, &infer_dev),
            None => None,
        };
        let reached = greedy
            .as_ref()
            .is_some_and(|g| cfg.stop_at_success.is_some_and(|s| g.success_rate() >= s));
        let episodes = stats.returns.len();
        let report = UpdateReport {
            env_steps,
            wall_seconds: started.elapsed().as_secs_f64(),
            mean_return: stats.returns.iter().sum::<f64>() / episodes.max(1) as f64,
            success_rate: stats.successes as f64 / episodes.max(1) as f64,
            episodes,
            policy_loss: pl,
            value_loss: vl,
            entropy: en,
            greedy,
        };
        on_update(&model, report);
        if reached {
            break;
        }
    }
    Trained {
        model,
        best: selection.best,
        last_eval: selection.last_eval,
        env_steps,
    }
}

/// The periodic greedy evaluations and the actor they select.
struct Selection<E> {
    next_eval: u64,
    best: Option<(E, Mlp, u64)>,
    last_eval: Option<E>,
}

impl<E: Scored> Selection<E> {
    /// Evaluates the actor when the next evaluation is due, keeping it if it is the best so
    /// far (the later of equals); returns the evaluation, if one ran.
    fn evaluate<M: ActorCritic>(
        &mut self,
        model: &M,
        env_steps: u64,
        cfg: &LoopSettings,
        eval: &mut Evaluator<'_, E>,
        device: &Device,
    ) -> Option<E> {
        if cfg.eval_every == 0 || env_steps < self.next_eval {
            return None;
        }
        self.next_eval += cfg.eval_every;
        let net = model.greedy_actor(device);
        let r = eval(&net);
        if cfg.keep_best
            && self
                .best
                .as_ref()
                .is_none_or(|(b, _, _)| r.success_rate() >= b.success_rate())
        {
            self.best = Some((r.clone(), net, env_steps));
        }
        self.last_eval = Some(r.clone());
        Some(r)
    }
}

/// Fills `buf` with `t_len` steps of every environment, sampling from the current policy.
fn rollout<M: ActorCritic>(
    envs: &mut dyn VectorEnvs<M::EnvAction>,
    model: &M,
    device: &Device,
    rng: &mut ChaCha8Rng,
    buf: &mut Rollout<M::Stored>,
    t_len: usize,
) -> EpisodeStats {
    let (n, obs_len, width) = (envs.len(), envs.obs_len(), model.action_width());
    let sampler = model.sampler();
    let mut env_actions: Vec<M::EnvAction> = Vec::with_capacity(n);
    let mut out = Vec::with_capacity(n);
    let mut stats = EpisodeStats::default();
    // The first row is already observed (the last row of the previous rollout).
    let last = t_len * n * obs_len;
    buf.obs.copy_within(last..last + n * obs_len, 0);
    // The critic's values of each step's observations are computed on a second thread while
    // the actor samples and the environments step: the same calls, so the same bits.
    let sampler = &sampler;
    std::thread::scope(|scope| {
        let (rows_tx, rows_rx) = std::sync::mpsc::channel::<Vec<f32>>();
        let (values_tx, values_rx) = std::sync::mpsc::channel::<Vec<f32>>();
        scope.spawn(move || {
            for rows in rows_rx {
                if values_tx
                    .send(M::values(sampler, &rows, n, device))
                    .is_err()
                {
                    return;
                }
            }
        });
        let values_of = |t: usize, buf: &mut Rollout<M::Stored>| {
            let v = values_rx
                .recv()
                .expect("the critic's thread answers every step");
            buf.values[t * n..(t + 1) * n].copy_from_slice(&v);
        };
        for t in 0..t_len {
            let rows = &buf.obs[t * n * obs_len..(t + 1) * n * obs_len];
            rows_tx
                .send(rows.to_vec())
                .expect("the critic's thread runs until the rollout ends");
            M::sample(
                sampler,
                rows,
                n,
                device,
                rng,
                &mut buf.stored[t * n * width..(t + 1) * n * width],
                &mut env_actions,
                &mut buf.logps[t * n..(t + 1) * n],
            );
            envs.step(&env_actions, &mut out);
            for (k, s) in out.iter().enumerate() {
                buf.rewards[t * n + k] = s.reward;
                buf.dones[t * n + k] = s.done;
                if let Some(end) = s.finished {
                    stats.returns.push(end.task_return as f64);
                    stats.successes += end.success as usize;
                }
            }
            envs.observe(&mut buf.obs[(t + 1) * n * obs_len..(t + 2) * n * obs_len]);
            values_of(t, buf);
        }
    });
    let v = M::values(sampler, &buf.obs[last..], n, device);
    buf.values[t_len * n..].copy_from_slice(&v);
    stats
}

#[cfg(test)]
mod tests {
    use super::gaussian::GaussianActorCritic;
    use super::*;
    use crate::policy::{Activation, MlpConfig};
    use burn::module::Param;
    use rand::SeedableRng;

    /// Each environment observes how many steps it has taken.
    struct Counter(Vec<f32>);

    impl VectorEnvs<f32> for Counter {
        fn len(&self) -> usize {
            self.0.len()
        }
        fn obs_len(&self) -> usize {
            1
        }
        fn observe(&mut self, out: &mut [f32]) {
            out.copy_from_slice(&self.0);
        }
        fn step(&mut self, _: &[f32], out: &mut Vec<EnvStep>) {
            out.clear();
            for c in &mut self.0 {
                *c += 1.0;
                out.push(EnvStep::default());
            }
        }
    }

    #[test]
    fn each_rollout_starts_where_the_last_one_left_the_environments() {
        let device = Device::flex();
        let mlp = |out| {
            MlpConfig::new(vec![1, 4, out])
                .with_activation(Activation::Tanh)
                .init(&device)
        };
        let model = GaussianActorCritic {
            actor: mlp(1),
            critic: mlp(1),
            log_std: Param::from_tensor(Tensor::<1>::zeros([1], &device)),
        };
        let (n, t_len) = (2, 3);
        let mut counter = Counter(vec![0.0; n]);
        let mut buf = Rollout {
            obs: vec![f32::NAN; (t_len + 1) * n],
            stored: vec![0.0; t_len * n],
            logps: vec![0.0; t_len * n],
            values: vec![0.0; (t_len + 1) * n],
            rewards: vec![0.0; t_len * n],
            dones: vec![false; t_len * n],
        };
        let mut rng = ChaCha8Rng::seed_from_u64(0);
        counter.observe(&mut buf.obs[t_len * n..]);
        for first in [0.0, 3.0] {
            rollout(&mut counter, &model, &device, &mut rng, &mut buf, t_len);
            let rows: Vec<f32> = (0..=t_len).map(|t| first + t as f32).collect();
            let expected: Vec<f32> = rows.iter().flat_map(|&r| [r, r]).collect();
            assert_eq!(buf.obs, expected, "rollout from step {first}");
        }
    }
}
