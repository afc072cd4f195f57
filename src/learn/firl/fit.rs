//! Fitting the controller: full-batch Adam on the imitation loss, seeded, with early
//! stopping when the loss plateaus. One demonstration is a few dozen rows, so a fit is a few
//! hundred tiny steps.

use super::controller::{Controller, ControllerConfig};
use super::loss::imitation_loss;
use super::matching::{MatchKernel, MatchTable};
use super::quality::GateThresholds;
use crate::policy::argmax;
use burn::optim::{AdamConfig, GradientsParams};
use burn::prelude::*;
use serde::{Deserialize, Serialize};

#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default)]
pub struct FitConfig {
    pub hidden: Vec<usize>,
    pub learning_rate: f64,
    pub max_epochs: usize,
    /// Stop when the best loss has not improved by `min_delta` (relative) for this many epochs.
    pub patience: usize,
    pub min_delta: f64,
    /// Stop as soon as the loss is at or below this.
    pub target_loss: f64,
    pub seed: u64,
    /// ε of the match indicator for continuous actions: a skill's action matches the
    /// demonstrated one when their distance, in units of each dimension's range, is at most
    /// this ([`super::matching::ActionMatch`]). `None` (the default): chosen from the
    /// demonstration and the pool by the automatic rule of [`super::evidence`]. Unused for
    /// discrete actions.
    pub action_epsilon: Option<f32>,
    /// How a continuous action's distance becomes the indicator: the paper's threshold or
    /// graded ([`MatchKernel`]). `None`: graded with the automatic ε, the threshold with an
    /// explicit one. Unused for discrete actions.
    pub action_match: Option<MatchKernel>,
    /// The quality gate's thresholds ([`super::quality`]).
    pub gate: GateThresholds,
}

impl Default for FitConfig {
    fn default() -> Self {
        FitConfig {
            hidden: vec![32],
            learning_rate: 0.02,
            max_epochs: 2000,
            patience: 50,
            min_delta: 1e-3,
            target_loss: 1e-4,
            seed: 0,
            action_epsilon: None,
            action_match: None,
            gate: GateThresholds::default(),
        }
    }
}

/// Everything a fit needs, already concatenated over demonstrations.
#[derive(Clone, Debug)]
pub struct FitData {
    /// Controller inputs `[T, d]`, row-major.
    pub inputs: Vec<f32>,
    pub input_len: usize,
    pub matches: MatchTable,
    /// `c_t` from the chosen [`super::StepWeighting`].
    pub step_weights: Vec<f32>,
    /// Rewards, for the decisive-step accuracy every variant is judged by.
    pub rewards: Vec<f32>,
}

impl FitData {
    pub fn steps(&self) -> usize {
        self.matches.steps
    }
}

#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct FitReport {
    pub epochs: usize,
    pub final_loss: f64,
    /// Loss per epoch (before that epoch's update).
    pub losses: Vec<f64>,
    /// Fraction of demonstration steps where the greedy skill matches the demonstrator.
    pub matched_fraction: f64,
    /// Fraction of rewarded steps where it does (the steps that decide a stage).
    pub decisive_accuracy: f64,
    /// First epoch after which every rewarded step is matched (None: never).
    pub epochs_to_decisive: Option<usize>,
    pub stop_reason: String,
    pub wall_ms: f64,
}

/// Why a fit ended without a controller: cancelled by its caller, or unable to fit.
#[derive(Clone, Debug, PartialEq, Eq, thiserror::Error)]
pub enum FitError {
    #[error("cancelled")]
    Cancelled,
    #[error("{0}")]
    Invalid(String),
}

fn invalid(msg: impl Into<String>) -> FitError {
    FitError::Invalid(msg.into())
}

pub struct EpochProgress {
    pub epoch: usize,
    pub loss: f64,
}

fn accuracies(weights: &[f32], data: &FitData) -> (f64, f64) {
    let k = data.matches.skills;
    let (mut hit, mut dec_hit, mut dec) = (0usize, 0usize, 0usize);
    for t in 0..data.steps() {
        let chosen = argmax(&weights[t * k..(t + 1) * k]);
        let ok = data.matches.is_match(t, chosen);
        hit += ok as usize;
        if data.rewards[t] > 0.0 {
            dec += 1;
            dec_hit += ok as usize;
        }
    }
    let frac = |a: usize, b: usize| if b == 0 { 1.0 } else { a as f64 / b as f64 };
    (frac(hit, data.steps()), frac(dec_hit, dec))
}

/// Fits a fresh controller. `on_epoch` sees every epoch's loss and returns `false` to cancel.
// Long (~100 lines): the fit's epoch loop with its early stop, cancel and progress in one
// place, as the loss is defined in the paper.
pub fn fit_controller(
    data: &FitData,
    cfg: &FitConfig,
    on_epoch: &mut dyn FnMut(&EpochProgress) -> bool,
) -> Result<(Controller, ControllerConfig, FitReport), FitError> {
    let started = std::time::Instant::now();
    let (steps, k) = (data.steps(), data.matches.skills);
    if steps == 0 {
        return Err(invalid("no demonstration steps to fit on"));
    }
    if k == 0 {
        return Err(invalid("the pool has no skills"));
    }
    if data.inputs.len() != steps * data.input_len {
        return Err(invalid(format!(
            "inputs hold {} values, expected {steps} steps x {}",
            data.inputs.len(),
            data.input_len
        )));
    }
    if data.inputs.iter().any(|v| !v.is_finite()) {
        return Err(invalid("controller inputs contain NaN or infinite values"));
    }
    if !data.step_weights.iter().any(|c| *c > 0.0) {
        return Err(invalid(
            "every step weight is zero: the reward-augmented loss weighs each step by its reward and no demonstration step has a positive one; choose the plain or the return-to-go loss (spec.fit.loss LOSS_PLAIN or LOSS_RETURN_TO_GO; `firl task create --loss plain|return-to-go`)",
        ));
    }
    let config = ControllerConfig::new(data.input_len, k).with_hidden(cfg.hidden.clone());
    let device = Device::flex().autodiff();
    let mut model = config.init(cfg.seed, &device);
    let mut optim = AdamConfig::new().init();
    let x = Tensor::<2>::from_data(
        TensorData::new(data.inputs.clone(), [steps, data.input_len]),
        &device,
    );
    let targets = Tensor::<2>::from_data(
        TensorData::new(data.matches.matched.clone(), [steps, k]),
        &device,
    );
    let c = Tensor::<1>::from_data(TensorData::new(data.step_weights.clone(), [steps]), &device);

    let mut losses = Vec::new();
    let (mut best, mut best_model, mut since_best) = (f64::INFINITY, model.clone(), 0usize);
    let mut epochs_to_decisive = None;
    let mut stop_reason = format!("max_epochs {}", cfg.max_epochs);
    for epoch in 0..cfg.max_epochs {
        let w = model.forward(x.clone());
        let w_host = w.clone().into_data().try_into_vec::<f32>().expect("f32");
        if epochs_to_decisive.is_none() && accuracies(&w_host, data).1 >= 1.0 {
            epochs_to_decisive = Some(epoch);
        }
        let loss = imitation_loss(w, targets.clone(), c.clone());
        let value = f64::from(loss.clone().into_scalar::<f32>());
        losses.push(value);
        if !on_epoch(&EpochProgress { epoch, loss: value }) {
            return Err(FitError::Cancelled);
        }
        if value < best * (1.0 - cfg.min_delta) {
            (best, best_model, since_best) = (value, model.clone(), 0);
        } else {
            since_best += 1;
        }
        if value <= cfg.target_loss {
            stop_reason = format!("loss {value:.2e} <= target {:.0e}", cfg.target_loss);
            break;
        }
        if since_best >= cfg.patience {
            stop_reason = format!(
                "plateau: no {} relative improvement in {} epochs",
                cfg.min_delta, cfg.patience
            );
            break;
        }
        let grads = GradientsParams::from_grads(loss.backward(), &model);
        model = optim.step(cfg.learning_rate, model, grads);
    }
    let model = if losses.last().is_some_and(|l| *l <= best) {
        model
    } else {
        best_model
    };
    let model: Controller = model.valid();
    let infer = Device::flex();
    let w = model.weights(&data.inputs, steps, &infer);
    let (matched_fraction, decisive_accuracy) = accuracies(&w, data);
    let final_loss =
        super::loss::imitation_loss_host(&w, &data.matches.matched, &data.step_weights);
    Ok((
        model,
        config,
        FitReport {
            epochs: losses.len(),
            final_loss,
            losses,
            matched_fraction,
            decisive_accuracy,
            epochs_to_decisive,
            stop_reason,
            wall_ms: started.elapsed().as_secs_f64() * 1e3,
        },
    ))
}
