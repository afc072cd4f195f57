//! Frozen inference: a stored MLP's forward pass in plain Rust, laid out once when a skill or
//! controller is loaded. Through burn's flex backend one grid-skill query (batch 1) cost
//! 30–44 µs: tensor set-up, a dense 147×980 product for a block-diagonal first layer, and
//! libm's `tanhf` on 1,108 units (10 µs alone). Here it costs a few µs. burn stays the
//! training path; every query of a stored network (serving, evaluation, FIRL's match table)
//! runs here, so what is measured is what is served.

use super::mlp::{Activation, LayerWeights, MlpConfig};

/// Output tile of dense layers: 32 accumulators stay in SSE2 registers while the inputs stream.
const TILE: usize = 32;
/// A layer with at most this fraction of nonzero weights is stored sparse.
const SPARSE_AT_MOST: f64 = 0.25;

/// A network ready for inference, built from PyTorch-layout weights.
#[derive(Clone, Debug)]
pub struct FrozenMlp {
    layers: Vec<Layer>,
    activation: Activation,
    /// The widest layer output: the scratch space one row needs.
    width: usize,
}

#[derive(Clone, Debug)]
struct Layer {
    inputs: usize,
    outputs: usize,
    kernel: Kernel,
}

#[derive(Clone, Debug)]
enum Kernel {
    /// Weights tile-major, `[tile][input][TILE]`; outputs (and `bias`) padded with zeros to
    /// whole tiles.
    Dense { weights: Vec<f32>, bias: Vec<f32> },
    /// Per input, its weights from its first to its last nonzero output (the block-diagonal
    /// per-cell layer: 20 of 980 outputs per input).
    Sparse {
        spans: Vec<Span>,
        weights: Vec<f32>,
        bias: Vec<f32>,
    },
}

#[derive(Clone, Copy, Debug)]
struct Span {
    /// First output reached, number of outputs, start in `weights`.
    first: usize,
    len: usize,
    at: usize,
}

impl FrozenMlp {
    /// Lays out `weights` (checked against `config` as burn's `init_with` checks them).
    pub fn new(config: &MlpConfig, weights: &[LayerWeights]) -> Result<FrozenMlp, String> {
        config.check_weights(weights)?;
        let layers: Vec<Layer> = weights.iter().map(Layer::new).collect();
        let width = layers.iter().map(|l| l.outputs).max().unwrap_or(0);
        Ok(FrozenMlp {
            layers,
            activation: config.activation,
            width,
        })
    }

    pub fn inputs(&self) -> usize {
        self.layers[0].inputs
    }

    pub fn outputs(&self) -> usize {
        self.layers[self.layers.len() - 1].outputs
    }

    /// Raw outputs (no activation after the last layer) for `batch` row-major input rows.
    pub fn forward(&self, rows: &[f32], batch: usize) -> Vec<f32> {
        let (d_in, d_out) = (self.inputs(), self.outputs());
        assert_eq!(rows.len(), batch * d_in, "{batch} rows of {d_in} inputs");
        let mut out = vec![0f32; batch * d_out];
        let mut scratch = vec![0f32; 2 * self.width];
        let (a, b) = scratch.split_at_mut(self.width);
        let last = self.layers.len() - 1;
        for (row, y) in rows.chunks_exact(d_in).zip(out.chunks_exact_mut(d_out)) {
            let (mut x, mut h): (&mut [f32], &mut [f32]) = (&mut *a, &mut *b);
            for (k, layer) in self.layers.iter().enumerate() {
                let input: &[f32] = if k == 0 { row } else { &x[..layer.inputs] };
                if k == last {
                    layer.forward(input, y);
                } else {
                    let h = &mut h[..layer.outputs];
                    layer.forward(input, h);
                    activate(self.activation, h);
                }
                std::mem::swap(&mut x, &mut h);
            }
        }
        out
    }
}

impl Layer {
    fn new(w: &LayerWeights) -> Layer {
        let nonzero = w.weight.iter().filter(|&&v| v != 0.0).count();
        let sparse = nonzero as f64 <= SPARSE_AT_MOST * w.weight.len() as f64;
        Layer {
            inputs: w.inputs,
            outputs: w.outputs,
            kernel: if sparse {
                sparse_kernel(w)
            } else {
                dense_kernel(w)
            },
        }
    }

    /// `y = b + Σ_i x_i W[:, i]`, summed in input order by either kernel.
    fn forward(&self, x: &[f32], y: &mut [f32]) {
        match &self.kernel {
            Kernel::Dense { weights, bias } => {
                let column = self.inputs * TILE;
                for (t, y) in y.chunks_mut(TILE).enumerate() {
                    let mut acc: [f32; TILE] = bias[t * TILE..(t + 1) * TILE]
                        .try_into()
                        .expect("a whole tile");
                    let tile = &weights[t * column..(t + 1) * column];
                    // Written as a whole-array update, the tile stays in registers (3.5 µs
                    // for 980×64); a `zip` over the tile's elements did not (25 µs).
                    for (&xi, w) in x.iter().zip(tile.as_chunks::<TILE>().0) {
                        acc = std::array::from_fn(|j| acc[j] + xi * w[j]);
                    }
                    y.copy_from_slice(&acc[..y.len()]);
                }
            }
            Kernel::Sparse {
                spans,
                weights,
                bias,
            } => {
                y.copy_from_slice(bias);
                for (&xi, s) in x.iter().zip(spans) {
                    // A zero input adds nothing (grid observations are mostly zeros).
                    if xi == 0.0 {
                        continue;
                    }
                    let w = &weights[s.at..s.at + s.len];
                    for (a, &w) in y[s.first..s.first + s.len].iter_mut().zip(w) {
                        *a += xi * w;
                    }
                }
            }
        }
    }
}

fn dense_kernel(w: &LayerWeights) -> Kernel {
    let (inputs, outputs) = (w.inputs, w.outputs);
    let tiles = outputs.div_ceil(TILE);
    let mut weights = vec![0f32; tiles * inputs * TILE];
    let mut bias = vec![0f32; tiles * TILE];
    bias[..outputs].copy_from_slice(&w.bias);
    for o in 0..outputs {
        let (t, j) = (o / TILE, o % TILE);
        for i in 0..inputs {
            weights[(t * inputs + i) * TILE + j] = w.weight[o * inputs + i];
        }
    }
    Kernel::Dense { weights, bias }
}

fn sparse_kernel(w: &LayerWeights) -> Kernel {
    let (inputs, outputs) = (w.inputs, w.outputs);
    let at = |i: usize, o: usize| w.weight[o * inputs + i];
    let mut spans = Vec::with_capacity(inputs);
    let mut weights = Vec::new();
    for i in 0..inputs {
        let reached = || (0..outputs).filter(|&o| at(i, o) != 0.0);
        let (first, len) = match (reached().next(), reached().next_back()) {
            (Some(first), Some(end)) => (first, end + 1 - first),
            _ => (0, 0),
        };
        spans.push(Span {
            first,
            len,
            at: weights.len(),
        });
        weights.extend((first..first + len).map(|o| at(i, o)));
    }
    Kernel::Sparse {
        spans,
        weights,
        bias: w.bias.clone(),
    }
}

fn activate(activation: Activation, h: &mut [f32]) {
    match activation {
        Activation::Tanh => h.iter_mut().for_each(|v| *v = tanh(*v)),
        Activation::Relu => h.iter_mut().for_each(|v| *v = v.max(0.0)),
    }
}

/// `tanh` as Eigen's `ptanh_float` computes it: a 13/6 rational approximation on
/// [-7.905, 7.905] (beyond it tanh rounds to ±1 within 3e-7). Branch-free, so the
/// activation loop vectorises: 0.8 µs for 1,108 units against 10.5 µs for libm's `tanhf`.
/// Measured against f64 tanh over every f32 in [-12, 12]: at most 4.7e-7 off (libm 1e-7).
pub fn tanh(x: f32) -> f32 {
    let x = x.clamp(-7.905_311, 7.905_311);
    let x2 = x * x;
    let mut p = -2.760_768_5e-16f32;
    p = p * x2 + 2.000_188e-13;
    p = p * x2 - 8.604_672e-11;
    p = p * x2 + 5.122_297e-8;
    p = p * x2 + 1.485_722_4e-5;
    p = p * x2 + 6.372_619_3e-4;
    p = p * x2 + 4.893_524_6e-3;
    let mut q = 1.198_258_4e-6f32;
    q = q * x2 + 1.185_347_1e-4;
    q = q * x2 + 2.268_434_6e-3;
    q = q * x2 + 4.893_525e-3;
    x * p / q
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::env::{Action, Color, TaskSpec};
    use crate::policy::{ObservationKind, SkillPackage, argmax};
    use burn::prelude::Device;
    use rand::{Rng, SeedableRng};
    use rand_chacha::ChaCha8Rng;
    use std::path::{Path, PathBuf};

    /// Every committed skill package: the grid pools and the buttons skills.
    fn committed_packages() -> Vec<PathBuf> {
        let root = Path::new(env!("CARGO_MANIFEST_DIR")).join("skills");
        let mut found = Vec::new();
        for dir in ["", "memory", "unseen", "robot"] {
            for entry in std::fs::read_dir(root.join(dir)).unwrap() {
                let path = entry.unwrap().path();
                if path.join("skill.json").is_file() {
                    found.push(path);
                }
            }
        }
        found.sort();
        found
    }

    /// Scaled observations of a 3-door task played by the skill itself (burn's greedy action,
    /// a random one a quarter of the time), so the rows are those it meets when acting.
    fn grid_rows(package: &SkillPackage, episodes: u64) -> Vec<f32> {
        let spec = &package.meta.observation;
        let net = package
            .network
            .init_with(&package.weights, &Device::flex())
            .unwrap();
        let task = TaskSpec::open_doors(vec![Color::Red, Color::Blue, Color::Yellow]);
        let mut rng = ChaCha8Rng::seed_from_u64(3);
        let mut rows = Vec::new();
        for seed in 0..episodes {
            let mut ep = task.generate(seed);
            while !ep.is_done() {
                let at = rows.len();
                rows.resize(at + spec.len(), 0.0);
                spec.write_scaled(&ep, &mut rows[at..]);
                let logits = net.forward_rows(&rows[at..], 1, &Device::flex());
                let action = if rng.random::<f32>() < 0.25 {
                    Action::ALL[rng.random_range(0..Action::COUNT)]
                } else {
                    Action::ALL[argmax(&logits)]
                };
                let t = ep.step(action);
                if t.terminated || t.truncated {
                    break;
                }
            }
        }
        rows
    }

    #[test]
    fn matches_burn_on_every_committed_skill() {
        let packages = committed_packages();
        assert!(packages.len() >= 24, "{packages:?}");
        let mut rng = ChaCha8Rng::seed_from_u64(11);
        for dir in packages {
            let package = SkillPackage::load(&dir).unwrap();
            let n_in = package.network.sizes[0];
            let mut rows = match package.meta.observation.kind {
                ObservationKind::Box => Vec::new(),
                _ => grid_rows(&package, 40),
            };
            // Plus random rows in [-1, 1] (the buttons skills' whole input range).
            rows.extend((0..200 * n_in).map(|_| rng.random_range(-1.0f32..=1.0)));
            let batch = rows.len() / n_in;
            let burn = package
                .network
                .init_with(&package.weights, &Device::flex())
                .unwrap();
            let want = burn.forward_rows(&rows, batch, &Device::flex());
            let frozen = FrozenMlp::new(&package.network, &package.weights).unwrap();
            let got = frozen.forward(&rows, batch);
            let d_out = frozen.outputs();
            // Relative to the output's size (logits reach tens). Seen: at most 1.2e-5 on the grid
            // skills (gemm's FMA and blocked sums against ours in input order; libm's tanhf
            // instead of ours changes that little), 7e-7 on the buttons skills; 4.3e-5 on
            // skills/unseen/red on an AVX2-only machine, whose gemm kernels block the sums
            // otherwise. The argmax check below is exact.
            let worst = want
                .iter()
                .zip(&got)
                .map(|(a, b)| (a - b).abs() / a.abs().max(1.0))
                .fold(0f32, f32::max);
            assert!(
                worst < 1e-4,
                "{}: logits differ by up to {worst}",
                dir.display()
            );
            for (b, (w, g)) in want.chunks(d_out).zip(got.chunks(d_out)).enumerate() {
                assert_eq!(
                    argmax(w),
                    argmax(g),
                    "{} row {b}: {w:?} vs {g:?}",
                    dir.display()
                );
            }
        }
    }

    #[test]
    fn dense_and_sparse_kernels_sum_alike() {
        // A block-diagonal layer (3 inputs → 4 outputs per block) with a dense extra input.
        let (inputs, outputs) = (13, 16);
        let mut rng = ChaCha8Rng::seed_from_u64(5);
        let weight = (0..inputs * outputs)
            .map(|k| {
                let (o, i) = (k / inputs, k % inputs);
                if i == 12 || i / 3 == o / 4 {
                    rng.random_range(-1.0..1.0)
                } else {
                    0.0
                }
            })
            .collect();
        let w = LayerWeights {
            inputs,
            outputs,
            weight,
            bias: vec![0.25; outputs],
        };
        let x: Vec<f32> = (0..inputs)
            .map(|i| {
                if i % 4 == 1 {
                    0.0
                } else {
                    i as f32 * 0.3 - 1.0
                }
            })
            .collect();
        let run = |kernel| {
            let mut y = vec![0f32; outputs];
            Layer {
                inputs,
                outputs,
                kernel,
            }
            .forward(&x, &mut y);
            y
        };
        let (dense, sparse) = (run(dense_kernel(&w)), run(sparse_kernel(&w)));
        assert_eq!(dense, sparse);
        for (o, y) in dense.iter().enumerate() {
            let exact: f64 = 0.25
                + (0..inputs)
                    .map(|i| x[i] as f64 * w.weight[o * inputs + i] as f64)
                    .sum::<f64>();
            assert!(
                (*y as f64 - exact).abs() < 1e-5,
                "output {o}: {y} vs {exact}"
            );
        }
        assert!(matches!(Layer::new(&w).kernel, Kernel::Dense { .. }));
    }

    #[test]
    fn tanh_is_within_5e_7_of_the_exact_value() {
        let mut worst = 0f64;
        for k in -240_000..=240_000 {
            let x = k as f32 * 5e-5;
            worst = worst.max((tanh(x) as f64 - (x as f64).tanh()).abs());
        }
        assert!(worst < 5e-7, "{worst}");
        assert_eq!(
            (tanh(30.0), tanh(-30.0)),
            (tanh(7.905_311), -tanh(7.905_311))
        );
        assert!(tanh(f32::INFINITY) > 0.999_999);
    }
}
