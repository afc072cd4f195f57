//! Seeded orthogonal initialisation (as in CleanRL/SB3 PPO), computed on the host so a run is
//! reproducible from its seed alone.

use crate::policy::LayerWeights;
use rand::Rng;
use rand_distr::StandardNormal;

/// An `outputs × inputs` matrix (row-major) with orthonormal rows or columns, scaled by `gain`.
pub fn orthogonal(outputs: usize, inputs: usize, gain: f32, rng: &mut impl Rng) -> Vec<f32> {
    // Orthonormalise the shorter side's vectors with modified Gram–Schmidt.
    let (count, len) = if outputs <= inputs {
        (outputs, inputs)
    } else {
        (inputs, outputs)
    };
    let mut vecs: Vec<Vec<f64>> = (0..count)
        .map(|_| (0..len).map(|_| rng.sample(StandardNormal)).collect())
        .collect();
    for i in 0..count {
        let (done, rest) = vecs.split_at_mut(i);
        let v = &mut rest[0];
        for u in done.iter() {
            let dot: f64 = v.iter().zip(u).map(|(a, b)| a * b).sum();
            v.iter_mut().zip(u).for_each(|(a, b)| *a -= dot * b);
        }
        let norm = v.iter().map(|x| x * x).sum::<f64>().sqrt().max(1e-12);
        v.iter_mut().for_each(|x| *x /= norm);
    }
    let mut m = vec![0f32; outputs * inputs];
    for o in 0..outputs {
        for i in 0..inputs {
            let v = if outputs <= inputs {
                vecs[o][i]
            } else {
                vecs[i][o]
            };
            m[o * inputs + i] = gain * v as f32;
        }
    }
    m
}

/// Layers for `sizes` with orthogonal weights: gain √2 on hidden layers, `out_gain` on the last;
/// zero biases.
pub fn orthogonal_mlp(sizes: &[usize], out_gain: f32, rng: &mut impl Rng) -> Vec<LayerWeights> {
    let last = sizes.len() - 2;
    sizes
        .windows(2)
        .enumerate()
        .map(|(k, w)| LayerWeights {
            inputs: w[0],
            outputs: w[1],
            weight: orthogonal(
                w[1],
                w[0],
                if k == last { out_gain } else { 2f32.sqrt() },
                rng,
            ),
            bias: vec![0.0; w[1]],
        })
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::SeedableRng;

    #[test]
    fn rows_are_orthonormal() {
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(1);
        for (o, i) in [(4, 9), (9, 4), (5, 5)] {
            let m = orthogonal(o, i, 1.0, &mut rng);
            let (count, dot) = if o <= i {
                (
                    o,
                    Box::new(|a: usize, b: usize| {
                        (0..i).map(|k| m[a * i + k] * m[b * i + k]).sum::<f32>()
                    }) as Box<dyn Fn(usize, usize) -> f32>,
                )
            } else {
                (
                    i,
                    Box::new(|a: usize, b: usize| {
                        (0..o).map(|k| m[k * i + a] * m[k * i + b]).sum::<f32>()
                    }) as Box<dyn Fn(usize, usize) -> f32>,
                )
            };
            for a in 0..count {
                for b in 0..count {
                    let expected = if a == b { 1.0 } else { 0.0 };
                    assert!((dot(a, b) - expected).abs() < 1e-5);
                }
            }
        }
    }
}
