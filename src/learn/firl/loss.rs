//! The imitation losses. With controller weights `w_t` and match indicators `I_t`:
//!
//! `L = 1/T Σ_t c_t Σ_i (w_{t,i} − I(a_{t,i}, a^d_t))²`
//!
//! where the per-step weight `c_t` is what distinguishes the variants. The paper's plain loss
//! is `c_t = 1`; its reward-augmented loss `L'` is `c_t = r^d_t`, which puts all the weight on
//! the steps that earned reward (in OpenDoors: the toggles that open the next door), exactly
//! the steps where the right skill is unambiguous. `L'` is only meaningful for rewards ≥ 0;
//! the other variants cover demonstrations with negative or sparse-to-none rewards. With
//! several demonstrations the steps are concatenated, so `T` is their total length.

use burn::prelude::*;
use serde::{Deserialize, Serialize};

#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize, Default)]
#[serde(rename_all = "snake_case", tag = "kind")]
pub enum StepWeighting {
    /// `c_t = 1`: the plain imitation loss `L`.
    Uniform,
    /// `c_t = r_t`: the paper's reward-augmented `L'`, exactly as written. Negative rewards
    /// would reward disagreement, so fits refuse them (use `positive_reward`).
    #[default]
    Reward,
    /// `c_t = max(r_t, 0)`: `L'` that ignores penalties.
    PositiveReward,
    /// `c_t = max(1 + λ·r_t, 0)`: every step counts, rewarded steps count more.
    Affine { lambda: f32 },
    /// `c_t = max(Σ_{u ≥ t} γ^{u−t} r_u, 0)` within each demonstration: steps leading to a
    /// reward share its credit (useful when rewards are sparse).
    ReturnToGo { gamma: f32 },
}

impl StepWeighting {
    /// Per-step weights for one demonstration's rewards.
    pub fn weights(&self, rewards: &[f32]) -> Result<Vec<f32>, String> {
        Ok(match *self {
            StepWeighting::Uniform => vec![1.0; rewards.len()],
            StepWeighting::Reward => {
                if let Some(t) = rewards.iter().position(|r| *r < 0.0) {
                    return Err(format!(
                        "the reward-augmented loss needs rewards >= 0, step {t} has {}; choose the positive-reward, return-to-go or plain loss (spec.fit.loss LOSS_POSITIVE_REWARD, LOSS_RETURN_TO_GO or LOSS_PLAIN; `firl task create --loss positive-reward|return-to-go|plain`)",
                        rewards[t]
                    ));
                }
                rewards.to_vec()
            }
            StepWeighting::PositiveReward => rewards.iter().map(|r| r.max(0.0)).collect(),
            StepWeighting::Affine { lambda } => rewards
                .iter()
                .map(|r| (1.0 + lambda * r).max(0.0))
                .collect(),
            StepWeighting::ReturnToGo { gamma } => {
                let mut out = vec![0.0; rewards.len()];
                let mut acc = 0.0f32;
                for t in (0..rewards.len()).rev() {
                    acc = rewards[t] + gamma * acc;
                    out[t] = acc.max(0.0);
                }
                out
            }
        })
    }

    pub fn name(&self) -> String {
        match self {
            StepWeighting::Uniform => "uniform (L)".into(),
            StepWeighting::Reward => "reward (L')".into(),
            StepWeighting::PositiveReward => "positive_reward".into(),
            StepWeighting::Affine { lambda } => format!("affine (lambda {lambda})"),
            StepWeighting::ReturnToGo { gamma } => format!("return_to_go (gamma {gamma})"),
        }
    }
}

/// The loss on tensors: `weights`, `targets` `[T, k]`, `step_weights` `[T]` → scalar `[1]`.
pub fn imitation_loss(
    weights: Tensor<2>,
    targets: Tensor<2>,
    step_weights: Tensor<1>,
) -> Tensor<1> {
    let [steps, _] = weights.dims();
    let per_step = (weights - targets)
        .powi_scalar(2)
        .sum_dim(1)
        .squeeze_dim::<1>(1);
    (per_step * step_weights).sum() / steps as f32
}

/// The same loss on the host, for reports and tests.
pub fn imitation_loss_host(weights: &[f32], targets: &[f32], step_weights: &[f32]) -> f64 {
    let steps = step_weights.len();
    let k = weights.len() / steps.max(1);
    let total: f64 = (0..steps)
        .map(|t| {
            let sq: f64 = (0..k)
                .map(|i| f64::from(weights[t * k + i] - targets[t * k + i]).powi(2))
                .sum();
            f64::from(step_weights[t]) * sq
        })
        .sum();
    total / steps.max(1) as f64
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn hand_computed_losses() {
        // T = 2, k = 2. w = [[0.5, 0.25], [1, 0]], I = [[1, 0], [0, 0]].
        // Squared errors per step: 0.25 + 0.0625 = 0.3125 and 1.0.
        let (w, i) = ([0.5, 0.25, 1.0, 0.0], [1.0, 0.0, 0.0, 0.0]);
        let plain = imitation_loss_host(&w, &i, &[1.0, 1.0]);
        assert!((plain - (0.3125 + 1.0) / 2.0).abs() < 1e-12);
        // Reward-augmented with r = [0, 1]: only the second step counts.
        let weighted = imitation_loss_host(&w, &i, &[0.0, 1.0]);
        assert!((weighted - 0.5).abs() < 1e-12);

        let device = Device::flex();
        let t = |v: &[f32]| Tensor::<2>::from_data(TensorData::new(v.to_vec(), [2, 2]), &device);
        let c = Tensor::<1>::from_data(TensorData::new(vec![0.0f32, 1.0], [2]), &device);
        let on_tensors = imitation_loss(t(&w), t(&i), c).into_scalar::<f32>();
        assert!((f64::from(on_tensors) - 0.5).abs() < 1e-6);
    }

    #[test]
    fn step_weight_variants() {
        let r = [0.0, 1.0, -1.0];
        assert_eq!(StepWeighting::Uniform.weights(&r).unwrap(), vec![1.0; 3]);
        assert!(
            StepWeighting::Reward
                .weights(&r)
                .unwrap_err()
                .contains("step 2")
        );
        assert_eq!(
            StepWeighting::Reward.weights(&[0.0, 1.0]).unwrap(),
            vec![0.0, 1.0]
        );
        assert_eq!(
            StepWeighting::PositiveReward.weights(&r).unwrap(),
            vec![0.0, 1.0, 0.0]
        );
        assert_eq!(
            StepWeighting::Affine { lambda: 2.0 }.weights(&r).unwrap(),
            vec![1.0, 3.0, 0.0]
        );
        // Return to go with γ = 0.5 on [0, 1, 0, 1]: [0.5 + 0.125, 1 + 0.25, 0.5, 1].
        let rtg = StepWeighting::ReturnToGo { gamma: 0.5 }
            .weights(&[0.0, 1.0, 0.0, 1.0])
            .unwrap();
        assert_eq!(rtg, vec![0.625, 1.25, 0.5, 1.0]);
    }
}
