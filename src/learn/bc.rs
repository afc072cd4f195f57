//! Behaviour cloning, the paper's imitation baseline: a policy over the full observation
//! fitted by cross-entropy to the demonstrated actions (no skills, no environment steps).

use crate::demo::{DemoStep, Demonstration};
use crate::env::OBS_LEN;
use crate::env::vec_env::scale_obs;
use crate::policy::{Activation, Mlp, MlpConfig};
use burn::optim::{AdamConfig, GradientsParams};
use burn::prelude::*;
use burn::tensor::activation::log_softmax;
use rand::SeedableRng;
use rand::seq::SliceRandom;
use rand_chacha::ChaCha8Rng;
use serde::Serialize;

#[derive(Clone, Debug, Serialize)]
pub struct BcConfig {
    pub hidden: Vec<usize>,
    pub epochs: usize,
    pub minibatch: usize,
    pub learning_rate: f64,
    pub seed: u64,
}

impl Default for BcConfig {
    fn default() -> Self {
        BcConfig {
            hidden: vec![64, 64],
            epochs: 300,
            minibatch: 32,
            learning_rate: 1e-3,
            seed: 0,
        }
    }
}

pub struct BcOutcome {
    pub policy: Mlp,
    pub config: MlpConfig,
    /// Mean cross-entropy per epoch.
    pub losses: Vec<f64>,
    /// Training accuracy after the last epoch.
    pub accuracy: f64,
}

pub fn train_bc(demos: &[Demonstration], cfg: &BcConfig) -> BcOutcome {
    let steps: Vec<_> = demos.iter().flat_map(|d| &d.steps).collect();
    assert!(
        !steps.is_empty(),
        "behaviour cloning needs demonstration steps"
    );
    let n_actions = crate::env::Action::COUNT;
    let config = MlpConfig::new([vec![OBS_LEN], cfg.hidden.clone(), vec![n_actions]].concat())
        .with_activation(Activation::Tanh);
    let mut rng = ChaCha8Rng::seed_from_u64(cfg.seed);
    let layers = crate::policy::init::orthogonal_mlp(&config.sizes, 0.01, &mut rng);
    let device = Device::flex().autodiff();
    let mut model = config.init_with(&layers, &device).expect("fresh layers");
    let mut optim = AdamConfig::new().init();
    let mut x_all = vec![0f32; steps.len() * OBS_LEN];
    for (k, s) in steps.iter().enumerate() {
        let image = s
            .image()
            .expect("behaviour cloning reads grid demonstrations");
        scale_obs(image, &mut x_all[k * OBS_LEN..(k + 1) * OBS_LEN]);
    }
    let mut order: Vec<usize> = (0..steps.len()).collect();
    let mut losses = Vec::with_capacity(cfg.epochs);
    for _ in 0..cfg.epochs {
        order.shuffle(&mut rng);
        let (mut total, mut batches) = (0.0, 0);
        for mb in order.chunks(cfg.minibatch.max(1)) {
            let m = mb.len();
            let mut x = Vec::with_capacity(m * OBS_LEN);
            for &i in mb {
                x.extend_from_slice(&x_all[i * OBS_LEN..(i + 1) * OBS_LEN]);
            }
            let x = Tensor::<2>::from_data(TensorData::new(x, [m, OBS_LEN]), &device);
            let a: Vec<i64> = mb.iter().map(|&i| discrete(steps[i]) as i64).collect();
            let a = Tensor::<1, Int>::from_data(TensorData::new(a, [m]), &device);
            let logp = log_softmax(model.forward(x), 1).gather(1, a.reshape([m, 1]));
            let loss = logp.mean().neg();
            total += f64::from(loss.clone().into_scalar::<f32>());
            batches += 1;
            let grads = GradientsParams::from_grads(loss.backward(), &model);
            model = optim.step(cfg.learning_rate, model, grads);
        }
        losses.push(total / batches as f64);
    }
    let policy: Mlp = model.valid();
    let infer = Device::flex();
    let logits = policy.forward_rows(&x_all, steps.len(), &infer);
    let correct = logits
        .chunks(n_actions)
        .zip(&steps)
        .filter(|(l, s)| crate::policy::argmax(l) == discrete(s))
        .count();
    BcOutcome {
        policy,
        config,
        losses,
        accuracy: correct as f64 / steps.len() as f64,
    }
}

fn discrete(step: &DemoStep) -> usize {
    step.action
        .discrete()
        .expect("behaviour cloning reads discrete demonstrations")
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn fits_its_training_demonstrations() {
        let spec = crate::env::TaskSpec::open_doors(vec![crate::env::Color::Red]);
        let demos = crate::demo::record_with_instructor(&spec, 2, 11).demonstrations;
        let out = train_bc(
            &demos,
            &BcConfig {
                epochs: 200,
                ..BcConfig::default()
            },
        );
        assert!(out.losses.last().unwrap() < &out.losses[0]);
        assert!(out.accuracy >= 0.9, "accuracy {}", out.accuracy);
    }
}
