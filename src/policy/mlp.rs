//! The multilayer perceptron used for skills, critics and controllers: a burn `Module` with
//! its `Config`, plus conversion to and from plain row-major weights in PyTorch's layout.

use super::tanh::tanh;
use burn::module::Param;
use burn::nn::{Linear, LinearConfig};
use burn::prelude::*;
use burn::tensor::activation;
use serde::{Deserialize, Serialize};

/// Hidden-layer nonlinearity (none after the last layer).
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize, Default)]
#[serde(rename_all = "lowercase")]
pub enum Activation {
    #[default]
    Tanh,
    Relu,
}

#[derive(Config, Debug, PartialEq)]
pub struct MlpConfig {
    /// Layer widths from input to output, e.g. `[147, 64, 64, 7]`.
    pub sizes: Vec<usize>,
    #[config(default = "Activation::Tanh")]
    pub activation: Activation,
}

#[derive(Module, Debug)]
pub struct Mlp {
    pub layers: Vec<Linear>,
    /// Stored as a constant: `true` for tanh, `false` for relu.
    tanh: bool,
}

/// One layer's parameters in PyTorch's `nn.Linear` layout: weight `[out, in]` row-major, bias `[out]`.
#[derive(Clone, Debug, PartialEq)]
pub struct LayerWeights {
    pub inputs: usize,
    pub outputs: usize,
    pub weight: Vec<f32>,
    pub bias: Vec<f32>,
}

/// Layers of one network (skills from SB3 or PyTorch have 2 to 4; deeper ones are not
/// small policy nets, and each layer costs a matrix product on every Act).
pub const MAX_LAYERS: usize = 32;

/// The widest layer of one network.
pub const MAX_WIDTH: usize = 65_536;

impl MlpConfig {
    pub fn validate(&self) -> Result<(), String> {
        if self.sizes.len() < 2 {
            return Err("an MLP needs at least an input and an output size".into());
        }
        if self.sizes.len() > MAX_LAYERS + 1 {
            return Err(format!(
                "{} sizes make {} layers; at most {MAX_LAYERS}",
                self.sizes.len(),
                self.sizes.len() - 1
            ));
        }
        if let Some(k) = self.sizes.iter().position(|&s| s == 0 || s > MAX_WIDTH) {
            return Err(format!(
                "layer size sizes[{k}] = {} must be 1..={MAX_WIDTH}",
                self.sizes[k]
            ));
        }
        Ok(())
    }

    pub fn init(&self, device: &Device) -> Mlp {
        let layers = self
            .sizes
            .windows(2)
            .map(|w| LinearConfig::new(w[0], w[1]).init(device))
            .collect();
        Mlp {
            layers,
            tanh: self.activation == Activation::Tanh,
        }
    }

    /// Checks explicit weights (PyTorch layout) against this config: every shape, finite values.
    pub fn check_weights(&self, weights: &[LayerWeights]) -> Result<(), String> {
        self.validate()?;
        if weights.len() != self.sizes.len() - 1 {
            return Err(format!(
                "config has {} layers, weights have {}",
                self.sizes.len() - 1,
                weights.len()
            ));
        }
        for (k, (w, dims)) in weights.iter().zip(self.sizes.windows(2)).enumerate() {
            let (d_in, d_out) = (dims[0], dims[1]);
            if (w.inputs, w.outputs) != (d_in, d_out)
                || w.weight.len() != d_in * d_out
                || w.bias.len() != d_out
            {
                return Err(format!(
                    "layer {k}: expected weight [{d_out}, {d_in}] and bias [{d_out}], got weight of {} values and bias of {}",
                    w.weight.len(),
                    w.bias.len()
                ));
            }
            if let Some(bad) = w.weight.iter().chain(&w.bias).find(|v| !v.is_finite()) {
                return Err(format!("layer {k}: non-finite parameter {bad}"));
            }
        }
        Ok(())
    }

    /// Builds the network from explicit weights (PyTorch layout), checking every shape.
    pub fn init_with(&self, weights: &[LayerWeights], device: &Device) -> Result<Mlp, String> {
        self.check_weights(weights)?;
        let mut layers = Vec::with_capacity(weights.len());
        for w in weights {
            let (d_in, d_out) = (w.inputs, w.outputs);
            // Transpose on the host so burn's [in, out] weight is contiguous.
            let mut in_out = vec![0f32; d_in * d_out];
            for o in 0..d_out {
                for i in 0..d_in {
                    in_out[i * d_out + o] = w.weight[o * d_in + i];
                }
            }
            let weight = Tensor::<2>::from_data(TensorData::new(in_out, [d_in, d_out]), device);
            let bias = Tensor::<1>::from_data(TensorData::new(w.bias.clone(), [d_out]), device);
            layers.push(Linear {
                weight: Param::from_tensor(weight),
                bias: Some(Param::from_tensor(bias)),
            });
        }
        Ok(Mlp {
            layers,
            tanh: self.activation == Activation::Tanh,
        })
    }
}

impl Mlp {
    /// Wraps existing layers (tanh between them).
    pub fn from_layers(layers: Vec<Linear>) -> Mlp {
        Mlp { layers, tanh: true }
    }

    /// `[batch, in] → [batch, out]`.
    pub fn forward(&self, mut x: Tensor<2>) -> Tensor<2> {
        let last = self.layers.len() - 1;
        for (k, layer) in self.layers.iter().enumerate() {
            x = layer.forward(x);
            if k < last {
                x = if self.tanh {
                    tanh(x)
                } else {
                    activation::relu(x)
                };
            }
        }
        x
    }

    /// Parameters in PyTorch layout, at full precision.
    /// The config this network was made from.
    pub fn config(&self) -> MlpConfig {
        let outputs = self.layers.iter().map(|l| l.weight.dims()[1]);
        let inputs = self.layers.first().map(|l| l.weight.dims()[0]);
        let activation = if self.tanh {
            Activation::Tanh
        } else {
            Activation::Relu
        };
        MlpConfig::new(inputs.into_iter().chain(outputs).collect()).with_activation(activation)
    }

    pub fn export(&self) -> Vec<LayerWeights> {
        self.layers
            .iter()
            .map(|l| {
                let [d_in, d_out] = l.weight.val().dims();
                let weight = l
                    .weight
                    .val()
                    .transpose()
                    .into_data()
                    .try_into_vec::<f32>()
                    .expect("f32 weights");
                let bias = match &l.bias {
                    Some(b) => b.val().into_data().try_into_vec::<f32>().expect("f32 bias"),
                    None => vec![0.0; d_out],
                };
                LayerWeights {
                    inputs: d_in,
                    outputs: d_out,
                    weight,
                    bias,
                }
            })
            .collect()
    }

    /// Runs a batch given as row-major `f32` values; returns the row-major outputs.
    pub fn forward_rows(&self, rows: &[f32], batch: usize, device: &Device) -> Vec<f32> {
        let d_in = rows.len() / batch.max(1);
        let x = Tensor::<2>::from_data(TensorData::new(rows.to_vec(), [batch, d_in]), device);
        self.forward(x)
            .into_data()
            .try_into_vec::<f32>()
            .expect("f32 output")
    }
}

/// Index of the largest value; ties go to the lowest index, NaN never wins.
pub fn argmax(values: &[f32]) -> usize {
    let mut best = 0;
    for (k, &v) in values.iter().enumerate().skip(1) {
        if v > values[best] || values[best].is_nan() {
            best = k;
        }
    }
    best
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn torch_layout_round_trip_and_reference_forward() {
        let device = Device::flex();
        let cfg = MlpConfig::new(vec![3, 2, 2]);
        let weights = vec![
            LayerWeights {
                inputs: 3,
                outputs: 2,
                weight: vec![1.0, 2.0, 3.0, -4.0, 5.0, -6.0],
                bias: vec![0.5, -0.5],
            },
            LayerWeights {
                inputs: 2,
                outputs: 2,
                weight: vec![1.0, 0.0, 0.0, 2.0],
                bias: vec![0.0, 1.0],
            },
        ];
        let net = cfg.init_with(&weights, &device).unwrap();
        assert_eq!(net.export(), weights);
        let out = net.forward_rows(&[1.0, 1.0, 1.0], 1, &device);
        // Reference: h = tanh(W1 x + b1) = tanh([6.5, -5.5]); y = W2 h + b2.
        let h = [6.5f32.tanh(), (-5.5f32).tanh()];
        assert!(
            (out[0] - h[0]).abs() < 1e-6 && (out[1] - (2.0 * h[1] + 1.0)).abs() < 1e-6,
            "{out:?}"
        );
    }

    #[test]
    fn rejects_mismatched_weights() {
        let cfg = MlpConfig::new(vec![3, 2]);
        let bad = vec![LayerWeights {
            inputs: 3,
            outputs: 2,
            weight: vec![0.0; 5],
            bias: vec![0.0; 2],
        }];
        assert!(
            cfg.init_with(&bad, &Device::flex())
                .unwrap_err()
                .contains("layer 0")
        );
    }

    #[test]
    fn argmax_breaks_ties_low() {
        assert_eq!(argmax(&[0.1, 0.9, 0.9]), 1);
        assert_eq!(argmax(&[f32::NAN, 0.2]), 1);
    }
}
