//! PPO's update: epochs of shuffled minibatches over one rollout. The actor's loss and the
//! critic's share no parameter, so their forward and backward passes run on two threads at
//! once; the sum of the two losses that one backward pass used to take gives every parameter
//! the same gradient bits as its own loss alone (the sum's backward passes the seed to both
//! terms unchanged), and the gradients are then clipped and applied together as before.

use super::{ActorCritic, LoopSettings, Rollout};
use crate::learn::grad::clip_grad_norm;
use burn::module::{ModuleVisitor, Param};
use burn::optim::{GradientsParams, ModuleOptimizer};
use burn::prelude::*;
use rand::seq::SliceRandom;
use rand_chacha::ChaCha8Rng;
use std::sync::mpsc;

/// The PPO epochs over one rollout.
pub(super) struct Minibatches<'a> {
    pub cfg: &'a LoopSettings,
    pub lr: f64,
    pub minibatch: usize,
    pub obs_len: usize,
    pub width: usize,
    pub actor_weight: f32,
    pub device: &'a Device,
}

/// What the critic's thread is given per minibatch, and what it returns.
struct CriticWork<M> {
    model: M,
    x: Tensor<2>,
    returns: Tensor<1>,
}
type CriticResult = (Tensor<1>, GradientsParams);

impl Minibatches<'_> {
    /// Runs the epochs; returns the updated model and the last minibatch's policy loss, value
    /// loss and entropy.
    pub fn epochs<M: ActorCritic>(
        &self,
        mut model: M,
        optim: &mut ModuleOptimizer,
        buf: &Rollout<M::Stored>,
        adv: &[f32],
        returns: &[f32],
        rng: &mut ChaCha8Rng,
    ) -> (M, (f32, f32, f32)) {
        let (cfg, obs_len, width) = (self.cfg, self.obs_len, self.width);
        let device = self.device;
        let value_coef = cfg.value_coef;
        let mut order: Vec<usize> = (0..adv.len()).collect();
        let mut last = None;
        let model = std::thread::scope(|scope| {
            let (work_tx, work_rx) = mpsc::channel::<CriticWork<M>>();
            let (done_tx, done_rx) = mpsc::channel::<CriticResult>();
            scope.spawn(move || {
                for w in work_rx {
                    let value_loss = (w.model.value(w.x) - w.returns)
                        .square()
                        .mean()
                        .mul_scalar(0.5);
                    let loss = value_loss.clone().mul_scalar(value_coef);
                    let grads = GradientsParams::from_grads(loss.backward(), &w.model);
                    if done_tx.send((value_loss, grads)).is_err() {
                        return;
                    }
                }
            });
            for _ in 0..cfg.epochs {
                order.shuffle(rng);
                for mb in order.chunks(self.minibatch) {
                    let m = mb.len();
                    let mut x = Vec::with_capacity(m * obs_len);
                    let mut stored = Vec::with_capacity(m * width);
                    for &i in mb {
                        x.extend_from_slice(&buf.obs[i * obs_len..(i + 1) * obs_len]);
                        stored.extend_from_slice(&buf.stored[i * width..(i + 1) * width]);
                    }
                    let t1 = |v: Vec<f32>| Tensor::<1>::from_data(TensorData::new(v, [m]), device);
                    let x = Tensor::<2>::from_data(TensorData::new(x, [m, obs_len]), device);
                    work_tx
                        .send(CriticWork {
                            model: model.clone(),
                            x: x.clone(),
                            returns: t1(mb.iter().map(|&i| returns[i]).collect()),
                        })
                        .expect("the critic's thread runs until the epochs end");
                    let old_logp = t1(mb.iter().map(|&i| buf.logps[i]).collect());
                    let adv_t = t1(normalised(mb.iter().map(|&i| adv[i]).collect()));

                    let (logp, entropy) = model.log_prob_and_entropy(x, &stored, device);
                    let ratio = (logp - old_logp).exp();
                    let surr1 = ratio.clone() * adv_t.clone();
                    let surr2 = ratio.clamp(1.0 - cfg.clip, 1.0 + cfg.clip) * adv_t;
                    let policy_loss = surr1.min_pair(surr2).mean().neg();
                    let actor_loss = (policy_loss.clone()
                        - entropy.clone().mul_scalar(cfg.entropy_coef))
                    .mul_scalar(self.actor_weight);
                    let mut grads = GradientsParams::from_grads(actor_loss.backward(), &model);
                    let (value_loss, critic_grads) = done_rx
                        .recv()
                        .expect("the critic's thread answers every minibatch");
                    model.visit(&mut Merge {
                        from: critic_grads,
                        into: &mut grads,
                    });
                    clip_grad_norm(&model, &mut grads, cfg.max_grad_norm);
                    model = optim.step(self.lr, model, grads);
                    last = Some((policy_loss, value_loss, entropy));
                }
            }
            model
        });
        // No epochs (or an empty rollout): nothing was trained, and the losses read 0.
        let stats = last.map_or((0.0, 0.0, 0.0), |(pl, vl, en)| {
            (
                pl.into_scalar::<f32>(),
                vl.into_scalar::<f32>(),
                en.into_scalar::<f32>(),
            )
        });
        (model, stats)
    }
}

/// Moves every parameter's gradient in `from` into `into`.
struct Merge<'a> {
    from: GradientsParams,
    into: &'a mut GradientsParams,
}

impl ModuleVisitor for Merge<'_> {
    fn visit_float<const D: usize>(&mut self, param: &Param<Tensor<D>>) {
        if let Some(g) = self.from.remove::<D>(param.id) {
            self.into.register::<D>(param.id, g);
        }
    }
}

/// A minibatch's advantages normalised to mean 0 and (sample) standard deviation 1.
fn normalised(mut adv: Vec<f32>) -> Vec<f32> {
    let m = adv.len() as f32;
    let mean = adv.iter().sum::<f32>() / m;
    let std = (adv.iter().map(|a| (a - mean).powi(2)).sum::<f32>() / (m - 1.0).max(1.0)).sqrt();
    adv.iter_mut().for_each(|a| *a = (*a - mean) / (std + 1e-8));
    adv
}
