//! The training-time skill network: a per-cell input layer shared by all 49 view cells (a
//! 1×1 convolution, the inductive bias MiniGrid's CNN baselines have) followed by an MLP.
//! It is exported as an exactly equivalent plain MLP whose first layer is block-diagonal, so
//! a stored skill is always an ordinary `Linear`+activation stack.

use super::mlp::{Activation, LayerWeights, Mlp, MlpConfig};
use super::tanh::tanh;
use burn::nn::Linear;
use burn::prelude::*;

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
    /// Inputs after the cells (e.g. the door memory), read by their own layer of
    /// `extra_embed` tanh features beside the per-cell ones. Needs a shared per-cell layer.
    #[config(default = 0)]
    pub extra: usize,
    #[config(default = 0)]
    pub extra_embed: usize,
}

/// A [`CellMlp`]'s weights (PyTorch `[out, in]` layout): the shared per-cell layer, the layer
/// over the extra inputs, and the body.
#[derive(Clone, Debug, PartialEq)]
pub struct CellMlpWeights {
    pub embed: Option<LayerWeights>,
    pub extra: Option<LayerWeights>,
    pub body: Vec<LayerWeights>,
}

#[derive(Module, Debug)]
pub struct CellMlp {
    /// Empty, or the one shared per-cell layer.
    embed: Vec<Linear>,
    /// Empty, or the layer over the extra inputs.
    extra: Vec<Linear>,
    body: Mlp,
    cells: usize,
    channels: usize,
    extra_inputs: usize,
}

impl CellMlpConfig {
    pub fn inputs(&self) -> usize {
        self.cells * self.channels + self.extra
    }

    /// Width of the features the body reads when there is a shared per-cell layer.
    fn embedded(&self) -> usize {
        self.cells * self.embed + self.extra_embed
    }

    fn check(&self) {
        assert!(
            self.extra == 0 || (self.embed > 0 && self.extra_embed > 0),
            "extra inputs need a shared per-cell layer and extra_embed > 0"
        );
    }

    /// Layer sizes of the equivalent plain MLP.
    pub fn exported_sizes(&self) -> Vec<usize> {
        let mut sizes = vec![self.inputs()];
        if self.embed > 0 {
            sizes.push(self.embedded());
        }
        sizes.extend(&self.body);
        sizes
    }

    /// The inverse of [`CellMlp::export`]: the shared layer, the extra layer and the body
    /// from an exported plain MLP's layers, or an error if the shapes differ from this
    /// config's or the first layer is not one per-cell layer repeated block-diagonally (plus
    /// the extra block).
    pub fn split_exported(&self, layers: &[LayerWeights]) -> Result<CellMlpWeights, String> {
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
            return Ok(CellMlpWeights {
                embed: None,
                extra: None,
                body: layers.to_vec(),
            });
        }
        // Cell 0's block is the shared layer; every other block must repeat it exactly.
        let first = &layers[0];
        let block = |row0: usize, rows: usize, col0: usize, cols: usize| LayerWeights {
            inputs: cols,
            outputs: rows,
            weight: (row0..row0 + rows)
                .flat_map(|f| {
                    first.weight[f * first.inputs + col0..f * first.inputs + col0 + cols]
                        .iter()
                        .copied()
                })
                .collect(),
            bias: first.bias[row0..row0 + rows].to_vec(),
        };
        let embed = block(0, self.embed, 0, self.channels);
        let extra = (self.extra > 0).then(|| {
            block(
                self.cells * self.embed,
                self.extra_embed,
                self.cells * self.channels,
                self.extra,
            )
        });
        if first_layer(&embed, extra.as_ref(), self.cells) != *first {
            return Err(
                "first layer is not one shared per-cell layer repeated over the cells".into(),
            );
        }
        Ok(CellMlpWeights {
            embed: Some(embed),
            extra,
            body: layers[1..].to_vec(),
        })
    }

    /// Weights for this config (which has extra inputs) from those of the same network
    /// without them, or with fewer extra inputs (the new ones last): the new inputs get zero
    /// weights (a network without extra inputs gets a fresh extra layer whose features the
    /// body's first layer ignores), so the widened network computes exactly what the
    /// original did.
    pub fn widen(&self, narrow: &CellMlpWeights, rng: &mut impl rand::Rng) -> CellMlpWeights {
        self.check();
        if let Some(old) = &narrow.extra {
            assert!(
                old.inputs <= self.extra && old.outputs == self.extra_embed,
                "extra layer {}→{} cannot widen to {}→{}",
                old.inputs,
                old.outputs,
                self.extra,
                self.extra_embed
            );
            let mut wider = narrow.clone();
            wider.extra = Some(zero_inputs_after(old, self.extra));
            return wider;
        }
        let extra =
            crate::policy::init::orthogonal_mlp(&[self.extra, self.extra_embed], 2f32.sqrt(), rng)
                .remove(0);
        let mut body = narrow.body.clone();
        body[0] = zero_inputs_after(&body[0], body[0].inputs + self.extra_embed);
        CellMlpWeights {
            embed: narrow.embed.clone(),
            extra: Some(extra),
            body,
        }
    }

    /// Weights for this config from those of the same network with narrower hidden layers
    /// (same depth, inputs and outputs): each new hidden unit gets fresh orthogonal input
    /// weights and zero weights out of it, so the wider network computes exactly what the
    /// narrow one did and training can put the extra units to use.
    pub fn widen_body(
        &self,
        narrow: &CellMlpWeights,
        rng: &mut impl rand::Rng,
    ) -> Result<CellMlpWeights, String> {
        let widths: Vec<usize> = narrow.body.iter().map(|l| l.outputs).collect();
        let fits = widths.len() == self.body.len()
            && widths.last() == self.body.last()
            && widths.iter().zip(&self.body).all(|(n, w)| n <= w)
            && narrow.body[0].inputs == self.body_config().sizes[0];
        if !fits {
            return Err(format!(
                "hidden widths {:?} cannot widen to {:?}",
                &widths[..widths.len() - 1],
                &self.body[..self.body.len() - 1]
            ));
        }
        let mut inputs = narrow.body[0].inputs;
        let body = narrow
            .body
            .iter()
            .zip(&self.body)
            .map(|(old, &outputs)| {
                // The old units' rows, zero on the new inputs, then the new units' rows.
                let mut weight = Vec::with_capacity(outputs * inputs);
                for row in old.weight.chunks(old.inputs) {
                    weight.extend_from_slice(row);
                    weight.resize(weight.len() + inputs - old.inputs, 0.0);
                }
                let added = outputs - old.outputs;
                if added > 0 {
                    weight.extend(crate::policy::init::orthogonal(
                        added,
                        inputs,
                        2f32.sqrt(),
                        rng,
                    ));
                }
                let mut bias = old.bias.clone();
                bias.resize(outputs, 0.0);
                let layer = LayerWeights {
                    inputs,
                    outputs,
                    weight,
                    bias,
                };
                inputs = outputs;
                layer
            })
            .collect();
        Ok(CellMlpWeights {
            embed: narrow.embed.clone(),
            extra: narrow.extra.clone(),
            body,
        })
    }

    fn body_config(&self) -> MlpConfig {
        let first = if self.embed > 0 {
            self.embedded()
        } else {
            self.inputs()
        };
        MlpConfig::new([vec![first], self.body.clone()].concat()).with_activation(Activation::Tanh)
    }

    /// Builds the network from its weights.
    pub fn init_with(&self, weights: &CellMlpWeights, device: &Device) -> CellMlp {
        self.check();
        let single = |w: &LayerWeights| {
            MlpConfig::new(vec![w.inputs, w.outputs])
                .init_with(std::slice::from_ref(w), device)
                .expect("layer shape")
                .layers
                .remove(0)
        };
        let embed = weights.embed.as_ref().map(single).into_iter().collect();
        let extra = weights.extra.as_ref().map(single).into_iter().collect();
        let body = self
            .body_config()
            .init_with(&weights.body, device)
            .expect("body shapes");
        CellMlp {
            embed,
            extra,
            body,
            cells: self.cells,
            channels: self.channels,
            extra_inputs: self.extra,
        }
    }

    /// Fresh, seeded layers (orthogonal, see `policy::init`).
    pub fn init_layers(&self, out_gain: f32, rng: &mut impl rand::Rng) -> CellMlpWeights {
        self.check();
        let embed = (self.embed > 0).then(|| {
            let mut layer =
                crate::policy::init::orthogonal_mlp(&[self.channels, self.embed], 2f32.sqrt(), rng)
                    .remove(0);
            if self.detectors {
                threshold_detectors(&mut layer, &crate::env::grid::OBS_MAX);
            }
            layer
        });
        let body = crate::policy::init::orthogonal_mlp(&self.body_config().sizes, out_gain, rng);
        // Drawn last, so configs without extra inputs draw exactly what they always did.
        let extra = (self.extra > 0).then(|| {
            crate::policy::init::orthogonal_mlp(&[self.extra, self.extra_embed], 2f32.sqrt(), rng)
                .remove(0)
        });
        CellMlpWeights { embed, extra, body }
    }
}

/// The plain first layer `Linear(cells·channels + extra → cells·features + extra features)`
/// that applies one per-cell layer (`[features, channels]`) to every cell and the extra layer
/// to the extra inputs: block-diagonal, the same block on each cell, the extra block last.
fn first_layer(e: &LayerWeights, extra: Option<&LayerWeights>, cells: usize) -> LayerWeights {
    let (d, c) = (e.outputs, e.inputs);
    let (xi, xo) = extra.map_or((0, 0), |x| (x.inputs, x.outputs));
    let (inputs, outputs) = (cells * c + xi, cells * d + xo);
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
    if let Some(x) = extra {
        for f in 0..xo {
            for k in 0..xi {
                weight[(cells * d + f) * inputs + cells * c + k] = x.weight[f * xi + k];
            }
            bias[cells * d + f] = x.bias[f];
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
        let image = self.cells * self.channels;
        let x = match self.embed.first() {
            Some(embed) => {
                let cells = if self.extra_inputs > 0 {
                    x.clone().slice([0..batch, 0..image])
                } else {
                    x.clone()
                };
                let per_cell = cells.reshape([batch * self.cells, self.channels]);
                let features = tanh(embed.forward(per_cell));
                let width = features.dims()[1];
                let features = features.reshape([batch, self.cells * width]);
                match self.extra.first() {
                    Some(extra) => {
                        let rest = x.slice([0..batch, image..image + self.extra_inputs]);
                        Tensor::cat(vec![features, tanh(extra.forward(rest))], 1)
                    }
                    None => features,
                }
            }
            None => x,
        };
        self.body.forward(x)
    }

    /// The equivalent plain MLP (config and PyTorch-layout weights).
    pub fn export(&self) -> (MlpConfig, Vec<LayerWeights>) {
        let mut layers = Vec::new();
        let mut sizes = vec![self.cells * self.channels + self.extra_inputs];
        if let Some(embed) = self.embed.first() {
            let plain = |l: &Linear| Mlp::from_layers(vec![l.clone()]).export().remove(0);
            let extra = self.extra.first().map(plain);
            let layer = first_layer(&plain(embed), extra.as_ref(), self.cells);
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
        let d_in = self.cells * self.channels + self.extra_inputs;
        let x = Tensor::<2>::from_data(TensorData::new(rows.to_vec(), [batch, d_in]), device);
        self.forward(x)
            .into_data()
            .try_into_vec::<f32>()
            .expect("f32 output")
    }
}

/// `layer` with zero-weight inputs appended up to `inputs`.
fn zero_inputs_after(layer: &LayerWeights, inputs: usize) -> LayerWeights {
    LayerWeights {
        inputs,
        outputs: layer.outputs,
        weight: layer
            .weight
            .chunks_exact(layer.inputs)
            .flat_map(|row| {
                row.iter()
                    .copied()
                    .chain(std::iter::repeat_n(0.0, inputs - layer.inputs))
            })
            .collect(),
        bias: layer.bias.clone(),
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
        let weights = cfg.init_layers(1.0, &mut rng);
        let net = cfg.init_with(&weights, &device);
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
        let weights = cfg.init_layers(1.0, &mut rng);
        let net = cfg.init_with(&weights, &device);
        let (_, exported) = net.export();
        assert_eq!(cfg.split_exported(&exported).unwrap(), weights);
        // A first layer that mixes cells is not a shared per-cell layer.
        let mut mixed = exported.clone();
        mixed[0].weight[5] = 0.5;
        assert!(cfg.split_exported(&mixed).is_err());
        let wrong = CellMlpConfig::new(49, 3, 20, vec![32, 7]);
        assert!(wrong.split_exported(&exported).is_err());
    }

    fn memory_config() -> CellMlpConfig {
        CellMlpConfig::new(49, 3, 20, vec![16, 7])
            .with_detectors(true)
            .with_extra(24)
            .with_extra_embed(8)
    }

    fn rows(batch: usize, inputs: usize) -> Vec<f32> {
        (0..batch * inputs)
            .map(|k| ((k * 37) % 11) as f32 / 10.0 - 0.3)
            .collect()
    }

    #[test]
    fn extra_inputs_export_and_split_back_exactly() {
        let device = Device::flex();
        let cfg = memory_config();
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(8);
        let weights = cfg.init_layers(1.0, &mut rng);
        let net = cfg.init_with(&weights, &device);
        let (mlp_cfg, exported) = net.export();
        assert_eq!(mlp_cfg.sizes, vec![171, 49 * 20 + 8, 16, 7]);
        let plain = mlp_cfg.init_with(&exported, &device).unwrap();
        let x = rows(3, 171);
        let (a, b) = (
            net.forward_rows(&x, 3, &device),
            plain.forward_rows(&x, 3, &device),
        );
        for (p, q) in a.iter().zip(&b) {
            assert!((p - q).abs() < 1e-5, "{a:?} vs {b:?}");
        }
        // The extra inputs matter.
        let mut y = x.clone();
        y[147] += 1.0;
        assert_ne!(net.forward_rows(&y, 3, &device)[..7], a[..7]);
        assert_eq!(cfg.split_exported(&exported).unwrap(), weights);
        // A weight linking an extra input to a cell feature breaks the block structure.
        let mut mixed = exported.clone();
        mixed[0].weight[150] = 0.5;
        assert!(cfg.split_exported(&mixed).is_err());
    }

    #[test]
    fn widening_keeps_the_narrow_networks_outputs() {
        let device = Device::flex();
        let narrow_cfg = CellMlpConfig::new(49, 3, 20, vec![16, 7]).with_detectors(true);
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(9);
        let narrow = narrow_cfg.init_layers(1.0, &mut rng);
        let wide_cfg = memory_config();
        let wide = wide_cfg.widen(&narrow, &mut rng);
        let (narrow_net, wide_net) = (
            narrow_cfg.init_with(&narrow, &device),
            wide_cfg.init_with(&wide, &device),
        );
        let x = rows(2, 147);
        let mut with_memory = Vec::new();
        for row in x.chunks(147) {
            with_memory.extend_from_slice(row);
            with_memory.extend((0..24).map(|k| k as f32 / 24.0));
        }
        assert_eq!(
            narrow_net.forward_rows(&x, 2, &device),
            wide_net.forward_rows(&with_memory, 2, &device)
        );
    }

    #[test]
    fn widening_the_extra_inputs_keeps_the_outputs() {
        let device = Device::flex();
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(10);
        let narrow_cfg = memory_config();
        let narrow = narrow_cfg.init_layers(1.0, &mut rng);
        let wide_cfg = CellMlpConfig {
            extra: narrow_cfg.extra + 4,
            ..narrow_cfg.clone()
        };
        let wide = wide_cfg.widen(&narrow, &mut rng);
        assert_eq!(wide.body, narrow.body, "only the extra layer changes");
        let x = rows(2, 147 + narrow_cfg.extra);
        let mut with_more = Vec::new();
        for row in x.chunks(147 + narrow_cfg.extra) {
            with_more.extend_from_slice(row);
            with_more.extend([0.5, -1.0, 2.0, 0.25]);
        }
        assert_eq!(
            narrow_cfg
                .init_with(&narrow, &device)
                .forward_rows(&x, 2, &device),
            wide_cfg
                .init_with(&wide, &device)
                .forward_rows(&with_more, 2, &device)
        );
    }

    #[test]
    fn widening_the_hidden_layers_keeps_the_outputs() {
        let device = Device::flex();
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(11);
        let narrow_cfg = memory_config();
        let mut narrow = narrow_cfg.init_layers(1.0, &mut rng);
        // Non-zero biases and output weights, so a misplaced copy would show.
        for layer in &mut narrow.body {
            layer
                .bias
                .iter_mut()
                .enumerate()
                .for_each(|(k, b)| *b = 0.01 * k as f32);
        }
        let mut wide_body = narrow_cfg.body.clone();
        let hidden = wide_body.len() - 1;
        wide_body[..hidden].iter_mut().for_each(|w| *w *= 2);
        let wide_cfg = CellMlpConfig {
            body: wide_body,
            ..narrow_cfg.clone()
        };
        let wide = wide_cfg.widen_body(&narrow, &mut rng).unwrap();
        assert_eq!(wide.embed, narrow.embed);
        assert_eq!(wide.extra, narrow.extra);
        let sizes: Vec<usize> = wide.body.iter().map(|l| l.outputs).collect();
        assert_eq!(sizes, wide_cfg.body);
        // The new units are live (non-zero inputs), but nothing reads them yet.
        let first = &wide.body[0];
        let new_row = &first.weight[narrow.body[0].outputs * first.inputs..];
        assert!(new_row.iter().any(|&w| w != 0.0));
        let x = rows(3, narrow_cfg.inputs());
        let narrow_out = narrow_cfg
            .init_with(&narrow, &device)
            .forward_rows(&x, 3, &device);
        let wide_out = wide_cfg
            .init_with(&wide, &device)
            .forward_rows(&x, 3, &device);
        for (a, b) in narrow_out.iter().zip(&wide_out) {
            assert!((a - b).abs() < 1e-5, "{a} vs {b}");
        }
        for body in [vec![8, 7], vec![32, 32, 7]] {
            let other = CellMlpConfig {
                body,
                ..narrow_cfg.clone()
            };
            let err = other.widen_body(&narrow, &mut rng).unwrap_err();
            assert!(err.contains("cannot widen"), "{err}");
        }
    }

    #[test]
    fn threshold_detectors_separate_every_colour() {
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(1);
        let mut layer = crate::policy::init::orthogonal_mlp(&[3, 20], 1.0, &mut rng).remove(0);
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
