//! Benchmarks printed by `firl bench`: figures and ratios measured side by side in one run.

use crate::env::task::random_action;
use crate::env::vec_env::{VecEnv, VecStep};
use crate::env::{Action, Color, OBS_LEN, TaskSpec};
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use std::hint::black_box;
use std::time::Instant;

/// Best of `rounds` timings of `f` run `iters` times, in nanoseconds per iteration.
fn best_ns(rounds: usize, iters: usize, mut f: impl FnMut()) -> f64 {
    (0..rounds)
        .map(|_| {
            let t = Instant::now();
            for _ in 0..iters {
                f();
            }
            t.elapsed().as_nanos() as f64 / iters as f64
        })
        .fold(f64::INFINITY, f64::min)
}

/// Single-core environment throughput on the 3-door 9×9 task with random actions.
pub fn env_bench(iters: usize) -> Vec<(String, f64)> {
    let spec = TaskSpec::open_doors(vec![Color::Red, Color::Blue, Color::Yellow]);
    let actions: Vec<Action> = {
        let mut rng = ChaCha8Rng::seed_from_u64(7);
        (0..4096).map(|_| random_action(&mut rng)).collect()
    };
    let mut rows = Vec::new();

    let mut ep = spec.generate(0);
    let (mut k, mut seed) = (0usize, 0u64);
    let step_only = best_ns(5, iters, || {
        if ep.is_done() {
            seed += 1;
            ep = spec.generate(seed);
        }
        black_box(ep.step(actions[k % actions.len()]));
        k += 1;
    });
    rows.push(("step (no observation)".to_string(), step_only));

    let mut obs = [0u8; OBS_LEN];
    let step_obs = best_ns(5, iters, || {
        if ep.is_done() {
            seed += 1;
            ep = spec.generate(seed);
        }
        black_box(ep.step(actions[k % actions.len()]));
        ep.observe_into(&mut obs);
        black_box(&obs);
        k += 1;
    });
    rows.push(("step + observation".to_string(), step_obs));

    let reset = best_ns(5, iters / 10, || {
        seed += 1;
        black_box(spec.generate(seed));
    });
    rows.push(("episode reset (generate)".to_string(), reset));

    let n = 16;
    let mut venv = VecEnv::new(spec.clone(), n, 3);
    let mut out: Vec<VecStep> = Vec::with_capacity(n);
    let mut scaled = vec![0f32; n * OBS_LEN];
    let batch: Vec<Action> = actions[..n].to_vec();
    let vec_step = best_ns(5, iters / n, || {
        venv.step(&batch, &mut out);
        venv.observe(&mut scaled);
        black_box(&scaled);
    }) / n as f64;
    rows.push((
        format!("vectorised step + scaled f32 observation ({n} envs, auto-reset), per env"),
        vec_step,
    ));
    rows
}

pub fn print_env_bench(iters: usize) {
    println!("environment: OpenDoors(red, blue, yellow) 9x9, random actions, one core");
    println!("{:<72} {:>10} {:>14}", "operation", "ns/op", "steps/s");
    for (name, ns) in env_bench(iters) {
        println!("{name:<72} {ns:>10.1} {:>14.0}", 1e9 / ns);
    }
}
