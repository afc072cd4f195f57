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
    /// Start the shared layer's first units as steep threshold detectors, one between each
    /// pair of neighbouring values of each channel (see `threshold_detectors`).
    #[config(default = false)]
    pub detectors: bool,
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

    /// The inverse of [`CellMlp::export`]: the shared layer and the body from an exported
    /// plain MLP's layers, or an error if the shapes differ from this config's or the first
    /// layer is not one per-cell layer repeated block-diagonally.
    pub fn split_exported(
        &self,
        layers: &[LayerWeights],
    ) -> Result<(Option<LayerWeights>, Vec<LayerWeights>), String> {
        let sizes = self.exported_sizes();
        let actual: Vec<usize> = layers
            .first()
            .map(|l| l.inputs)
            .into_iter()
            .chain(layers.iter().map(|l| l.outputs))
            .collect();
        if actual != sizes {
            return Err(format!("layer sizes {actual:?}, expected {sizes:?}"));
        }
        if self.embed == 0 {
            return Ok((None, layers.to_vec()));
        }
        // Cell 0's block is the shared layer; every other block must repeat it exactly.
        let first = &layers[0];
        let (d, c, inputs) = (self.embed, self.channels, first.inputs);
        let embed = LayerWeights {
            inputs: c,
            outputs: d,
            weight: (0..d)
                .flat_map(|f| first.weight[f * inputs..f * inputs + c].iter().copied())
                .collect(),
            bias: first.bias[..d].to_vec(),
        };
        if block_diagonal(&embed, self.cells) != *first {
            return Err(
                "first layer is not one shared per-cell layer repeated over the cells".into(),
            );
        }
        Ok((Some(embed), layers[1..].to_vec()))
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
            let mut layer =
                crate::learn::init::orthogonal_mlp(&[self.channels, self.embed], 2f32.sqrt(), rng)
                    .remove(0);
            if self.detectors {
                threshold_detectors(&mut layer, &crate::env::grid::OBS_MAX);
            }
            layer
        });
        let body = crate::learn::init::orthogonal_mlp(&self.body_config().sizes, out_gain, rng);
        (embed, body)
    }
}

/// The plain `Linear(cells·channels → cells·features)` that applies one per-cell layer
/// (`[features, channels]`) to every cell: block-diagonal, the same block on each cell.
fn block_diagonal(e: &LayerWeights, cells: usize) -> LayerWeights {
    let (d, c) = (e.outputs, e.inputs);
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
    LayerWeights {
        inputs,
        outputs,
        weight,
        bias,
    }
}

/// Overwrites the first units of a per-cell layer (`[units, channels]`) with detectors
/// `tanh(s·(x − t))` at every midpoint `t = (k + ½)/max` between neighbouring scaled values
/// of each channel, steep enough (±3 at the neighbours) to act as steps. Differences of
/// neighbouring steps are one-hot indicators, so the next layer can single out any one colour
/// or object linearly. Plain tanh units on the scaled value are monotonic in it, and PPO then
/// struggles to tell the middle colours (green … yellow) apart from their neighbours.
pub fn threshold_detectors(layer: &mut LayerWeights, channel_max: &[f32]) {
    let mut unit = 0;
    for (ch, &max) in channel_max.iter().enumerate().take(layer.inputs) {
        let steepness = 6.0 * max;
        for k in 0..max.round() as usize {
            if unit == layer.outputs {
                return;
            }
            let threshold = (k as f32 + 0.5) / max;
            let row = &mut layer.weight[unit * layer.inputs..(unit + 1) * layer.inputs];
            row.iter_mut().for_each(|w| *w = 0.0);
            row[ch] = steepness;
            layer.bias[unit] = -steepness * threshold;
            unit += 1;
        }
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
            let layer = block_diagonal(e, self.cells);
            let outputs = layer.outputs;
            layers.push(layer);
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
        let cfg = CellMlpConfig::new(49, 3, 20, vec![16, 7]).with_detectors(true);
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

    #[test]
    fn split_exported_inverts_export() {
        let device = Device::flex();
        let cfg = CellMlpConfig::new(49, 3, 20, vec![16, 7]).with_detectors(true);
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(6);
        let (embed, body) = cfg.init_layers(1.0, &mut rng);
        let net = cfg.init_with(embed.as_ref(), &body, &device);
        let (_, exported) = net.export();
        let (embed2, body2) = cfg.split_exported(&exported).unwrap();
        assert_eq!(embed2.as_ref(), embed.as_ref());
        assert_eq!(body2, body);
        // A first layer that mixes cells is not a shared per-cell layer.
        let mut mixed = exported.clone();
        mixed[0].weight[5] = 0.5;
        assert!(cfg.split_exported(&mixed).is_err());
        let wrong = CellMlpConfig::new(49, 3, 20, vec![32, 7]);
        assert!(wrong.split_exported(&exported).is_err());
    }

    #[test]
    fn threshold_detectors_separate_every_colour() {
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(1);
        let mut layer = crate::learn::init::orthogonal_mlp(&[3, 20], 1.0, &mut rng).remove(0);
        threshold_detectors(&mut layer, &crate::env::grid::OBS_MAX);
        let unit = |u: usize, x: [f32; 3]| {
            let row = &layer.weight[u * 3..u * 3 + 3];
            (row.iter().zip(&x).map(|(w, v)| w * v).sum::<f32>() + layer.bias[u]).tanh()
        };
        // Colour detectors are units 10..15; colour c (scaled c/5) lies above exactly c of them.
        for colour in 0..6u8 {
            let x = [0.4, f32::from(colour) / 5.0, 0.0];
            let above: Vec<bool> = (10..15).map(|u| unit(u, x) > 0.99).collect();
            let below = (10..15).filter(|&u| unit(u, x) < -0.99).count();
            assert_eq!(above.iter().filter(|&&a| a).count(), usize::from(colour));
            assert_eq!(below, 5 - usize::from(colour));
        }
        // Units past the 17 detectors keep their random initialisation.
        assert!(layer.weight[17 * 3..].iter().any(|w| *w != 0.0));
    }
}
