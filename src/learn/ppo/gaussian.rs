//! PPO with a diagonal Gaussian policy for continuous actions: an actor MLP that outputs the
//! mean, a state-independent learnable `log_std`, a separate critic MLP, over vectorised
//! seeded environments behind [`ContinuousEnvs`]; the loop itself is [`super::run`].
//!
//! Actions are sampled from the Gaussian and clipped to [−1, 1] for the environment; the
//! unclipped sample is kept for the log-probability (as Stable-Baselines3 does). The greedy
//! policy is the mean, clipped.

pub use super::{EnvStep, EpisodeEnd};
use super::{LoopSettings, UpdateReport, VectorEnvs};
use crate::policy::init::orthogonal_mlp;
use crate::policy::{Activation, Mlp, MlpConfig};
use burn::module::Param;
use burn::prelude::*;
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use rand_distr::StandardNormal;
use serde::{Deserialize, Serialize};

/// `ln(2π) / 2`.
const HALF_LN_TAU: f32 = 0.918_938_5;

/// A batch of independent continuous-action environments stepped together, each starting a
/// fresh seeded episode when one ends: stepped with each environment's row of `actions`
/// (`len() × action_len()`, each value in [−1, 1]).
pub trait ContinuousEnvs: VectorEnvs<f32> {
    fn action_len(&self) -> usize;
}

/// A greedy evaluation's summary (every vector world's).
pub use crate::world::GreedyEval;

#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct GaussianPpoConfig {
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
    /// Starting value of every action dimension's `log_std`.
    pub init_log_std: f32,
    pub seed: u64,
    /// Greedy evaluation every this many env steps (0: never), with the evaluator given to
    /// [`train`].
    pub eval_every: u64,
    /// Stop early once a periodic greedy evaluation reaches this success rate.
    pub stop_at_success: Option<f64>,
    /// Return the actor of the best periodic greedy evaluation rather than the last one.
    pub keep_best: bool,
}

impl Default for GaussianPpoConfig {
    fn default() -> Self {
        GaussianPpoConfig {
            total_steps: 1_000_000,
            n_envs: 16,
            n_steps: 128,
            epochs: 4,
            minibatches: 4,
            learning_rate: 3e-4,
            anneal_lr: true,
            gamma: 0.99,
            gae_lambda: 0.95,
            clip: 0.2,
            entropy_coef: 0.0,
            value_coef: 0.5,
            max_grad_norm: 0.5,
            hidden: vec![64, 64],
            init_log_std: -0.5,
            seed: 0,
            eval_every: 0,
            stop_at_success: None,
            keep_best: true,
        }
    }
}

#[derive(Module, Debug)]
pub struct GaussianActorCritic {
    pub actor: Mlp,
    pub critic: Mlp,
    /// One per action dimension, independent of the state.
    pub log_std: Param<Tensor<1>>,
}

/// One row of the learning curve.
#[derive(Clone, Debug, Serialize)]
pub struct CurvePoint {
    pub env_steps: u64,
    pub wall_seconds: f64,
    /// Over training episodes finished since the previous point (stochastic policy, task
    /// rewards without shaping).
    pub mean_return: f64,
    pub success_rate: f64,
    pub episodes: usize,
    pub policy_loss: f32,
    pub value_loss: f32,
    pub entropy: f32,
    /// Mean standard deviation of the policy.
    pub std: f32,
    pub greedy: Option<GreedyEval>,
}

impl CurvePoint {
    /// The header of [`CurvePoint::line`]'s columns.
    pub const HEADER: &str = "    steps     secs   return  success      std  greedy";

    /// One learning-curve line for logs.
    pub fn line(&self) -> String {
        let greedy = self.greedy.as_ref().map_or(String::new(), |g| {
            format!(
                "{:.1}% (len {:.1}, {} timeouts, {} wrong)",
                100.0 * g.success_rate,
                g.mean_length,
                g.timeouts,
                g.wrong_ends
            )
        });
        format!(
            "{:>9} {:>8.1} {:>8.3} {:>7.1}% {:>8.3}  {greedy}",
            self.env_steps,
            self.wall_seconds,
            self.mean_return,
            100.0 * self.success_rate,
            self.std
        )
    }
}

pub struct GaussianPpoOutcome {
    /// The mean network (the greedy policy before clipping).
    pub actor: Mlp,
    pub actor_config: MlpConfig,
    /// The policy's `log_std` at the end of training.
    pub log_std: Vec<f32>,
    /// Env steps at which the returned actor was taken.
    pub selected_at: u64,
    /// The greedy evaluation of the returned actor, when one ran.
    pub selected_eval: Option<GreedyEval>,
    pub env_steps: u64,
    pub wall_seconds: f64,
    pub curve: Vec<CurvePoint>,
}

/// Log-density of `action` under the diagonal Gaussian (`mean`, `exp(log_std)`).
pub fn log_prob(action: &[f32], mean: &[f32], log_std: &[f32]) -> f32 {
    action
        .iter()
        .zip(mean)
        .zip(log_std)
        .map(|((a, m), s)| {
            let z = (a - m) / s.exp();
            -0.5 * z * z - s - HALF_LN_TAU
        })
        .sum()
}

/// Differential entropy of the diagonal Gaussian with `log_std`.
pub fn entropy(log_std: &[f32]) -> f32 {
    log_std.iter().map(|s| 0.5 + HALF_LN_TAU + s).sum()
}

/// [`log_prob`] of each row: `actions` and `mean` are `[m, d]`, `log_std` is `[d]`; → `[m]`.
pub fn log_prob_rows(actions: Tensor<2>, mean: Tensor<2>, log_std: Tensor<1>) -> Tensor<1> {
    let [m, d] = mean.dims();
    let log_std = log_std.reshape([1, d]).repeat_dim(0, m);
    let z = (actions - mean) / log_std.clone().exp();
    (z.square().mul_scalar(-0.5) - log_std)
        .sum_dim(1)
        .reshape([m])
        .sub_scalar(HALF_LN_TAU * d as f32)
}

/// [`entropy`] as a one-element tensor.
pub fn entropy_tensor(log_std: Tensor<1>) -> Tensor<1> {
    let d = log_std.dims()[0];
    log_std
        .sum()
        .reshape([1])
        .add_scalar((0.5 + HALF_LN_TAU) * d as f32)
}

/// Greedy actions of a mean network for `batch` observation rows: the mean, clipped.
pub fn greedy_actions(net: &Mlp, device: &Device, obs: &[f32], batch: usize) -> Vec<f32> {
    if batch == 0 {
        return Vec::new();
    }
    let mut out = net.forward_rows(obs, batch, device);
    out.iter_mut().for_each(|a| *a = clip_action(*a));
    out
}

fn clip_action(a: f32) -> f32 {
    if a.is_nan() { 0.0 } else { a.clamp(-1.0, 1.0) }
}

fn to_vec(t: Tensor<1>) -> Vec<f32> {
    t.into_data().try_into_vec::<f32>().expect("f32 values")
}

/// A periodic greedy evaluation of a mean network.
pub type Evaluator<'a> = super::Evaluator<'a, GreedyEval>;

/// Trains a Gaussian policy on `envs`; `evaluate` (when given) runs the periodic greedy
/// evaluations, and `on_point` sees every curve point as it is produced.
pub fn train(
    envs: &mut dyn ContinuousEnvs,
    cfg: &GaussianPpoConfig,
    evaluate: Option<&mut Evaluator<'_>>,
    on_point: &mut dyn FnMut(&CurvePoint),
) -> GaussianPpoOutcome {
    let started = std::time::Instant::now();
    let train_dev = Device::flex().autodiff();
    let infer_dev = Device::flex();
    let mut rng = ChaCha8Rng::seed_from_u64(cfg.seed);
    let (obs_len, act_len) = (envs.obs_len(), envs.action_len());
    let sizes = |out: usize| [vec![obs_len], cfg.hidden.clone(), vec![out]].concat();
    let actor_config = MlpConfig::new(sizes(act_len)).with_activation(Activation::Tanh);
    let critic_config = MlpConfig::new(sizes(1)).with_activation(Activation::Tanh);
    let actor = actor_config
        .init_with(
            &orthogonal_mlp(&actor_config.sizes, 0.01, &mut rng),
            &train_dev,
        )
        .expect("consistent shapes");
    let critic = critic_config
        .init_with(
            &orthogonal_mlp(&critic_config.sizes, 1.0, &mut rng),
            &train_dev,
        )
        .expect("consistent shapes");
    let log_std = Param::from_tensor(Tensor::<1>::from_data(
        TensorData::new(vec![cfg.init_log_std; act_len], [act_len]),
        &train_dev,
    ));
    let model = GaussianActorCritic {
        actor,
        critic,
        log_std,
    };

    let mut curve = Vec::new();
    let mut on_update = |model: &GaussianActorCritic, r: UpdateReport<GreedyEval>| {
        let std_now = to_vec(model.log_std.val().exp());
        let point = CurvePoint {
            env_steps: r.env_steps,
            wall_seconds: r.wall_seconds,
            mean_return: r.mean_return,
            success_rate: r.success_rate,
            episodes: r.episodes,
            policy_loss: r.policy_loss,
            value_loss: r.value_loss,
            entropy: r.entropy,
            std: std_now.iter().sum::<f32>() / act_len as f32,
            greedy: r.greedy,
        };
        on_point(&point);
        curve.push(point);
    };
    let trained = super::run(
        model,
        envs,
        &cfg.loop_settings(),
        &mut rng,
        evaluate,
        &mut on_update,
    );
    let log_std = to_vec(trained.model.log_std.val());
    let (actor, selected_at, selected_eval) = match trained.best {
        Some((eval, net, at)) => (net, at, Some(eval)),
        None => (
            super::ActorCritic::greedy_actor(&trained.model, &infer_dev),
            trained.env_steps,
            trained.last_eval,
        ),
    };
    GaussianPpoOutcome {
        actor,
        actor_config,
        log_std,
        selected_at,
        selected_eval,
        env_steps: trained.env_steps,
        wall_seconds: started.elapsed().as_secs_f64(),
        curve,
    }
}

impl GaussianPpoConfig {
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
            critic_warmup_updates: 0,
            eval_every: self.eval_every,
            stop_at_success: self.stop_at_success,
            keep_best: self.keep_best,
        }
    }
}

impl super::ActorCritic for GaussianActorCritic {
    /// Each action dimension clipped to [−1, 1].
    type EnvAction = f32;
    /// Each dimension of the unclipped sample.
    type Stored = f32;
    /// The actor and critic, and `log_std` and `std`.
    type Sampler = (Mlp, Mlp, Vec<f32>, Vec<f32>);

    fn action_width(&self) -> usize {
        self.log_std.dims()[0]
    }

    fn sampler(&self) -> Self::Sampler {
        let log_std = to_vec(self.log_std.val());
        let std = log_std.iter().map(|s| s.exp()).collect();
        (self.actor.valid(), self.critic.valid(), log_std, std)
    }

    fn values(sampler: &Self::Sampler, rows: &[f32], n: usize, device: &Device) -> Vec<f32> {
        sampler.1.forward_rows(rows, n, device)
    }

    fn sample(
        (actor, _, log_std, std): &Self::Sampler,
        rows: &[f32],
        n: usize,
        device: &Device,
        rng: &mut ChaCha8Rng,
        stored: &mut [f32],
        env: &mut Vec<f32>,
        logps: &mut [f32],
    ) {
        let act_len = log_std.len();
        let mean = actor.forward_rows(rows, n, device);
        env.clear();
        for k in 0..n {
            let m = &mean[k * act_len..(k + 1) * act_len];
            let a = &mut stored[k * act_len..(k + 1) * act_len];
            for j in 0..act_len {
                a[j] = m[j] + std[j] * rng.sample::<f32, _>(StandardNormal);
                env.push(clip_action(a[j]));
            }
            logps[k] = log_prob(a, m, log_std);
        }
    }

    fn log_prob_and_entropy(
        &self,
        x: Tensor<2>,
        stored: &[f32],
        device: &Device,
    ) -> (Tensor<1>, Tensor<1>) {
        let d = self.action_width();
        let m = stored.len() / d;
        let actions = Tensor::<2>::from_data(TensorData::new(stored.to_vec(), [m, d]), device);
        let mu = self.actor.forward(x);
        let logp = log_prob_rows(actions, mu, self.log_std.val());
        (logp, entropy_tensor(self.log_std.val()))
    }

    fn value(&self, x: Tensor<2>) -> Tensor<1> {
        let m = x.dims()[0];
        self.critic.forward(x).reshape([m])
    }

    fn greedy_actor(&self, device: &Device) -> Mlp {
        self.actor
            .config()
            .init_with(&self.actor.valid().export(), device)
            .expect("exported shapes")
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn gaussian_log_prob_and_entropy_match_hand_computed_values() {
        // One dimension: N(0.5, e^-1) at 1.0: z = 0.5 e, log p = −z²/2 + 1 − ln(2π)/2.
        let z = 0.5 * 1f32.exp();
        let one = -0.5 * z * z + 1.0 - 0.918_938_5;
        let two = -0.5 * 0.25 - 0.0 - 0.918_938_5; // N(0, 1) at −0.5
        let lp = log_prob(&[1.0, -0.5], &[0.5, 0.0], &[-1.0, 0.0]);
        assert!((lp - (one + two)).abs() < 1e-5, "{lp}");
        // Entropy: Σ (1/2 + ln(2π)/2 + log σ) = 2·1.4189385 − 1.
        let h = entropy(&[-1.0, 0.0]);
        assert!((h - (2.0 * 1.418_938_5 - 1.0)).abs() < 1e-5, "{h}");
        // The tensor forms agree with the host ones.
        let dev = Device::flex();
        let t2 = |v: Vec<f32>| Tensor::<2>::from_data(TensorData::new(v, [2, 2]), &dev);
        let log_std = Tensor::<1>::from_data(TensorData::new(vec![-1.0, 0.0], [2]), &dev);
        let rows = log_prob_rows(
            t2(vec![1.0, -0.5, 0.5, 0.0]),
            t2(vec![0.5, 0.0, 0.5, 0.0]),
            log_std.clone(),
        );
        let rows = to_vec(rows);
        assert!((rows[0] - lp).abs() < 1e-5, "{rows:?}");
        // At the mean: only the normalisers.
        assert!(
            (rows[1] - (1.0 - 2.0 * 0.918_938_5)).abs() < 1e-5,
            "{rows:?}"
        );
        assert!((entropy_tensor(log_std).into_scalar::<f32>() - h).abs() < 1e-5);
    }

    /// A trivial task: the observation is a target in [−0.8, 0.8], the reward for an action is
    /// `−(a − target)²`, and every episode is one step long.
    struct Target {
        targets: Vec<f32>,
        rng: ChaCha8Rng,
    }

    impl VectorEnvs<f32> for Target {
        fn len(&self) -> usize {
            self.targets.len()
        }
        fn obs_len(&self) -> usize {
            1
        }
        fn observe(&mut self, out: &mut [f32]) {
            out.copy_from_slice(&self.targets);
        }
        fn step(&mut self, actions: &[f32], out: &mut Vec<EnvStep>) {
            out.clear();
            for (t, a) in self.targets.iter_mut().zip(actions) {
                let r = -(a - *t).powi(2);
                out.push(EnvStep {
                    reward: r,
                    done: true,
                    finished: Some(EpisodeEnd {
                        task_return: r,
                        length: 1,
                        success: r > -0.01,
                    }),
                });
                *t = self.rng.random_range(-0.8..0.8);
            }
        }
    }

    impl ContinuousEnvs for Target {
        fn action_len(&self) -> usize {
            1
        }
    }

    fn greedy_error(net: &Mlp) -> f64 {
        let dev = Device::flex();
        let xs: Vec<f32> = (0..17).map(|k| -0.8 + 0.1 * k as f32).collect();
        let a = greedy_actions(net, &dev, &xs, xs.len());
        xs.iter()
            .zip(&a)
            .map(|(x, a)| ((x - a) as f64).powi(2))
            .sum::<f64>()
            / xs.len() as f64
    }

    #[test]
    fn tiny_run_learns_a_trivial_task() {
        let mut rng = ChaCha8Rng::seed_from_u64(1);
        let targets = (0..16).map(|_| rng.random_range(-0.8..0.8)).collect();
        let mut envs = Target { targets, rng };
        let cfg = GaussianPpoConfig {
            total_steps: 16 * 32 * 40,
            n_steps: 32,
            epochs: 4,
            minibatches: 4,
            learning_rate: 3e-3,
            hidden: vec![16],
            gamma: 0.0,
            seed: 3,
            eval_every: 16 * 32 * 10,
            ..GaussianPpoConfig::default()
        };
        let mut evals = Vec::new();
        let mut eval = |net: &Mlp| {
            let e = greedy_error(net);
            evals.push(e);
            GreedyEval {
                episodes: 17,
                seed: 0,
                success_rate: -e,
                mean_return: -e,
                mean_length: 1.0,
                timeouts: 0,
                wrong_ends: 0,
            }
        };
        let mut points = Vec::new();
        let out = train(&mut envs, &cfg, Some(&mut eval), &mut |p| {
            points.push(p.clone())
        });
        assert_eq!(out.env_steps, 16 * 32 * 40);
        assert_eq!(points.len(), 40);
        let (first, last) = (points[0].mean_return, points[39].mean_return);
        // An untrained policy (mean ≈ 0, σ ≈ 0.6) loses about E[t²] + σ² ≈ 0.57.
        assert!(first < -0.3, "{first}");
        assert!(last > -0.1, "stochastic return {first} -> {last}");
        assert!(points[39].std < points[0].std, "σ shrinks");
        assert_eq!(evals.len(), 4);
        assert!(greedy_error(&out.actor) < 0.02, "{evals:?}");
    }
}
