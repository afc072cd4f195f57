//! The training-time skill network: a per-cell input layer shared by all 49 view cells (a
//! 1×1 convolution, the inductive bias MiniGrid's CNN baselines have) followed by an MLP.
//! It is exported as an exactly equivalent plain MLP whose first layer is block-diagonal, so
//! a stored skill is always an ordinary `Linear`+activation stack.

use super::mlp::{Activation, LayerWeights, Mlp, MlpConfig};
use burn::nn::Linear;
use burn::prelude::*;
use burn::tensor::activation::tanh;

#[derive(Config, Debug)]
pub struct CellMlpConfig {
    /// Number of cells (49 for a 7×7 view) and values per cell (3).
    pub cells: usize,
    pub channels: usize,
    /// Features per cell from the shared layer; 0 means no shared layer (a plain MLP).
    pub embed: usize,
    /// Widths after the shared layer, ending with the output size.
    pub body: Vec<usize>,
}

#[derive(Module, Debug)]
pub struct CellMlp {
    /// Empty, or the one shared per-cell layer.
    embed: Vec<Linear>,
    body: Mlp,
    cells: usize,
    channels: usize,
}

impl CellMlpConfig {
    pub fn inputs(&self) -> usize {
        self.cells * self.channels
    }

    /// Layer sizes of the equivalent plain MLP.
    pub fn exported_sizes(&self) -> Vec<usize> {
        let mut sizes = vec![self.inputs()];
        if self.embed > 0 {
            sizes.push(self.cells * self.embed);
        }
        sizes.extend(&self.body);
        sizes
    }

    fn body_config(&self) -> MlpConfig {
        let first = if self.embed > 0 {
            self.cells * self.embed
        } else {
            self.inputs()
        };
        MlpConfig::new([vec![first], self.body.clone()].concat()).with_activation(Activation::Tanh)
    }

    /// Builds the network from the shared layer's weights (`[embed, channels]`, PyTorch
    /// layout) and the body's layers.
    pub fn init_with(
        &self,
        embed: Option<&LayerWeights>,
        body: &[LayerWeights],
        device: &Device,
    ) -> CellMlp {
        let embed = embed
            .map(|e| {
                MlpConfig::new(vec![self.channels, self.embed])
                    .init_with(std::slice::from_ref(e), device)
                    .expect("embed shape")
                    .layers
                    .remove(0)
            })
            .into_iter()
            .collect();
        let body = self
            .body_config()
            .init_with(body, device)
            .expect("body shapes");
        CellMlp {
            embed,
            body,
            cells: self.cells,
            channels: self.channels,
        }
    }

    /// Fresh, seeded layers (orthogonal, see `learn::init`).
    pub fn init_layers(
        &self,
        out_gain: f32,
        rng: &mut impl rand::Rng,
    ) -> (Option<LayerWeights>, Vec<LayerWeights>) {
        let embed = (self.embed > 0).then(|| {
            crate::learn::init::orthogonal_mlp(&[self.channels, self.embed], 2f32.sqrt(), rng)
                .remove(0)
        });
        let body = crate::learn::init::orthogonal_mlp(&self.body_config().sizes, out_gain, rng);
        (embed, body)
    }
}

impl CellMlp {
    pub fn forward(&self, x: Tensor<2>) -> Tensor<2> {
        let [batch, _] = x.dims();
        let x = match self.embed.first() {
            Some(embed) => {
                let per_cell = x.reshape([batch * self.cells, self.channels]);
                let features = tanh(embed.forward(per_cell));
                let width = features.dims()[1];
                features.reshape([batch, self.cells * width])
            }
            None => x,
        };
        self.body.forward(x)
    }

    /// The equivalent plain MLP (config and PyTorch-layout weights).
    pub fn export(&self) -> (MlpConfig, Vec<LayerWeights>) {
        let mut layers = Vec::new();
        let mut sizes = vec![self.cells * self.channels];
        if let Some(embed) = self.embed.first() {
            let e = &Mlp::from_layers(vec![embed.clone()]).export()[0];
            let (d, c, cells) = (e.outputs, self.channels, self.cells);
            let (inputs, outputs) = (cells * c, cells * d);
            let mut weight = vec![0f32; outputs * inputs];
            let mut bias = vec![0f32; outputs];
            for cell in 0..cells {
                for f in 0..d {
                    for ch in 0..c {
                        weight[(cell * d + f) * inputs + cell * c + ch] = e.weight[f * c + ch];
                    }
                    bias[cell * d + f] = e.bias[f];
                }
            }
            layers.push(LayerWeights {
                inputs,
                outputs,
                weight,
                bias,
            });
            sizes.push(outputs);
        }
        let body = self.body.export();
        sizes.extend(body.iter().map(|l| l.outputs));
        layers.extend(body);
        (
            MlpConfig::new(sizes).with_activation(Activation::Tanh),
            layers,
        )
    }

    pub fn forward_rows(&self, rows: &[f32], batch: usize, device: &Device) -> Vec<f32> {
        let d_in = self.cells * self.channels;
        let x = Tensor::<2>::from_data(TensorData::new(rows.to_vec(), [batch, d_in]), device);
        self.forward(x)
            .into_data()
            .try_into_vec::<f32>()
            .expect("f32 output")
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::SeedableRng;

    #[test]
    fn exported_plain_mlp_computes_the_same_function() {
        let device = Device::flex();
        let cfg = CellMlpConfig::new(49, 3, 4, vec![16, 7]);
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(5);
        let (embed, body) = cfg.init_layers(1.0, &mut rng);
        let net = cfg.init_with(embed.as_ref(), &body, &device);
        let (mlp_cfg, weights) = net.export();
        assert_eq!(mlp_cfg.sizes, cfg.exported_sizes());
        let plain = mlp_cfg.init_with(&weights, &device).unwrap();
        let rows: Vec<f32> = (0..2 * 147)
            .map(|k| ((k * 37) % 11) as f32 / 10.0)
            .collect();
        let a = net.forward_rows(&rows, 2, &device);
        let b = plain.forward_rows(&rows, 2, &device);
        for (x, y) in a.iter().zip(&b) {
            assert!((x - y).abs() < 1e-5, "{a:?} vs {b:?}");
        }
    }
}
