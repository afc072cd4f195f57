//! The controller `π_φ(w | s^m)`: a small MLP from the (minimal) observation to one weight in
//! [0, 1] per skill (sigmoid outputs). The agent runs the skill with the largest weight.

use crate::policy::{Activation, FrozenMlp, LayerWeights, Mlp, MlpConfig, argmax};
use burn::prelude::*;
use burn::tensor::activation::sigmoid;
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use serde::{Deserialize, Serialize};

#[derive(Config, Debug)]
pub struct ControllerConfig {
    /// Length of the controller's input (3 door flags for the paper's task).
    pub inputs: usize,
    /// Number of skills in the pool (`k`).
    pub skills: usize,
    #[config(default = "vec![32]")]
    pub hidden: Vec<usize>,
}

#[derive(Module, Debug)]
pub struct Controller {
    pub mlp: Mlp,
}

impl ControllerConfig {
    pub fn mlp_config(&self) -> MlpConfig {
        MlpConfig::new([vec![self.inputs], self.hidden.clone(), vec![self.skills]].concat())
            .with_activation(Activation::Tanh)
    }

    /// Seeded orthogonal initialisation (reproducible from `seed` alone).
    pub fn init(&self, seed: u64, device: &Device) -> Controller {
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        let sizes = self.mlp_config().sizes;
        let layers = crate::policy::init::orthogonal_mlp(&sizes, 1.0, &mut rng);
        self.init_with(&layers, device).expect("fresh layers fit")
    }

    pub fn init_with(
        &self,
        layers: &[LayerWeights],
        device: &Device,
    ) -> Result<Controller, String> {
        Ok(Controller {
            mlp: self.mlp_config().init_with(layers, device)?,
        })
    }
}

impl Controller {
    /// `[batch, inputs] → [batch, k]` weights in (0, 1).
    pub fn forward(&self, x: Tensor<2>) -> Tensor<2> {
        sigmoid(self.mlp.forward(x))
    }

    /// Row-major weights for row-major inputs.
    pub fn weights(&self, inputs: &[f32], batch: usize, device: &Device) -> Vec<f32> {
        let d_in = inputs.len() / batch.max(1);
        let x = Tensor::<2>::from_data(TensorData::new(inputs.to_vec(), [batch, d_in]), device);
        self.forward(x)
            .into_data()
            .try_into_vec::<f32>()
            .expect("f32 weights")
    }

    pub fn export(&self) -> Vec<LayerWeights> {
        self.mlp.export()
    }
}

/// A fitted controller frozen for acting: its MLP as a [`FrozenMlp`], then the sigmoid burn's
/// flex backend computes.
pub struct FrozenController(FrozenMlp);

impl FrozenController {
    pub fn new(config: &ControllerConfig, controller: &Controller) -> FrozenController {
        let net = FrozenMlp::new(&config.mlp_config(), &controller.export())
            .expect("a controller fits its config");
        FrozenController(net)
    }

    /// Row-major weights in (0, 1) for row-major inputs.
    pub fn weights(&self, inputs: &[f32], batch: usize) -> Vec<f32> {
        let mut w = self.0.forward(inputs, batch);
        w.iter_mut().for_each(|v| *v = sigmoid_f32(*v));
        w
    }
}

/// burn-flex's `sigmoid_f32`, term for term (ties between weights pick the skill).
fn sigmoid_f32(x: f32) -> f32 {
    if x >= 0.0 {
        1.0 / (1.0 + (-x).exp())
    } else {
        let e = x.exp();
        e / (1.0 + e)
    }
}

/// How a skill is chosen from the weights.
#[derive(Clone, Copy, Debug, Default, PartialEq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case", tag = "kind")]
pub enum Selection {
    /// `argmax w`; ties go to the skill listed first in the pool.
    #[default]
    Greedy,
    /// Skill `i` with probability `w_i / Σ w` (seeded by the caller's generator).
    Sample,
}

impl Selection {
    pub fn choose(&self, weights: &[f32], rng: &mut impl Rng) -> usize {
        match self {
            Selection::Greedy => argmax(weights),
            Selection::Sample => {
                let total: f32 = weights.iter().map(|w| w.max(0.0)).sum();
                if total.is_nan() || total <= 0.0 {
                    return argmax(weights);
                }
                let mut u = rng.random::<f32>() * total;
                for (i, w) in weights.iter().enumerate() {
                    u -= w.max(0.0);
                    if u < 0.0 {
                        return i;
                    }
                }
                weights.len() - 1
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn greedy_selection_is_argmax_with_low_ties() {
        let mut rng = ChaCha8Rng::seed_from_u64(0);
        assert_eq!(Selection::Greedy.choose(&[0.2, 0.7, 0.1], &mut rng), 1);
        assert_eq!(Selection::Greedy.choose(&[0.5, 0.5, 0.1], &mut rng), 0);
    }

    #[test]
    fn sampling_follows_the_weights() {
        let mut rng = ChaCha8Rng::seed_from_u64(1);
        let counts = (0..4000).fold([0usize; 3], |mut c, _| {
            c[Selection::Sample.choose(&[0.1, 0.3, 0.0], &mut rng)] += 1;
            c
        });
        assert_eq!(counts[2], 0);
        assert!(
            (counts[1] as f64 / 4000.0 - 0.75).abs() < 0.03,
            "{counts:?}"
        );
    }

    #[test]
    fn outputs_are_weights_in_unit_interval() {
        let device = Device::flex();
        let c = ControllerConfig::new(3, 4).init(7, &device);
        let w = c.weights(&[0.0, 1.0, 0.0, 1.0, 1.0, 1.0], 2, &device);
        assert_eq!(w.len(), 8);
        assert!(w.iter().all(|v| *v > 0.0 && *v < 1.0));
        let again = ControllerConfig::new(3, 4).init(7, &device);
        assert_eq!(again.weights(&[0.0, 1.0, 0.0], 1, &device), w[..4].to_vec());
    }
}
