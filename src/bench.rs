//! Benchmarks printed by `firl bench`: figures and ratios measured side by side in one run.

use crate::env::memory::MemoryInputs;
use crate::env::task::random_action;
use crate::env::vec_env::{VecEnv, VecStep};
use crate::env::{Action, Color, OBS_LEN, TaskSpec};
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use std::hint::black_box;
use std::time::Instant;

mod canned;
pub mod cluster;
pub mod local_cluster;
mod ppo;
pub mod scale;
mod service;
pub use ppo::{buttons_ppo_bench, grid_ppo_bench};
pub use service::service_bench;

/// The `q`-quantile (0..=1) of `sorted`, the nearest index; `sorted` is not empty.
fn percentile(sorted: &[f64], q: f64) -> f64 {
    sorted[((sorted.len() - 1) as f64 * q).round() as usize]
}

/// Latencies (µs) of `n` sequential unary Acts of `request` (`firl bench service` and
/// `firl bench scale`).
async fn act_latencies(
    client: &mut crate::client::Client,
    request: &crate::api::v1::ActRequest,
    n: usize,
) -> anyhow::Result<Vec<f64>> {
    let mut lat = Vec::with_capacity(n);
    for _ in 0..n {
        let t = Instant::now();
        client.acting.act(request.clone()).await?;
        lat.push(t.elapsed().as_secs_f64() * 1e6);
    }
    Ok(lat)
}

/// Best of `rounds` timings of `f` run `iters` times (at least once), in nanoseconds per
/// iteration.
fn best_ns(rounds: usize, iters: usize, mut f: impl FnMut()) -> f64 {
    // Rows that run a share of --iters (resets, per-env steps) run at least once.
    let iters = iters.max(1);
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

/// The env and fit benchmarks' task: the paper's three doors on 9×9 (scripts/minigrid_env_bench.py
/// builds the same).
fn bench_task() -> TaskSpec {
    TaskSpec::open_doors(vec![Color::Red, Color::Blue, Color::Yellow])
}

/// The benchmark's seeded stream of random actions.
fn random_actions() -> Vec<Action> {
    let mut rng = ChaCha8Rng::seed_from_u64(7);
    (0..4096).map(|_| random_action(&mut rng)).collect()
}

/// Single-core environment throughput on the 3-door 9×9 task with random actions.
// Over 100 lines: the rows are measured side by side in one run on shared state (the
// episode, the action list), which is the point of the comparison.
pub fn env_bench(iters: usize) -> Vec<(String, f64)> {
    let spec = bench_task();
    let actions = random_actions();
    let mut rows = Vec::new();

    rows.push((
        "step (no observation; door memory and explored cells recorded)".to_string(),
        episode_step_ns(
            &spec,
            &actions,
            (5, iters),
            MemoryInputs::DoorsAndUnseen,
            false,
        ),
    ));

    // The world's dynamics alone: the rest of an episode step is the task's scoring and the
    // updates of the door memory and the explored cells.
    let mut world = spec.generate(0).world;
    let mut k = 0;
    let world_only = best_ns(5, iters, || {
        black_box(world.step(actions[k % actions.len()]));
        k += 1;
    });
    rows.push((
        "  of which the world's dynamics (no scoring, no agent records)".to_string(),
        world_only,
    ));

    // What a memoryless policy's episode pays: no records are kept.
    rows.push((
        "  the same tracking nothing (a memoryless policy's episode)".to_string(),
        episode_step_ns(&spec, &actions, (5, iters), MemoryInputs::None, false),
    ));

    rows.push((
        "step + observation".to_string(),
        episode_step_ns(
            &spec,
            &actions,
            (5, iters),
            MemoryInputs::DoorsAndUnseen,
            true,
        ),
    ));
    // What a Minigrid step computes: the world, the task's reward and the observation, with
    // no agent records (those are firl's, for the policies that read them).
    rows.push((
        BARE_STEP_OBS.to_string(),
        episode_step_ns(&spec, &actions, (5, iters), MemoryInputs::None, true),
    ));

    let mut seed = 0;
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
    let mut per_env_step = |venv: &mut VecEnv| {
        best_ns(5, iters / n, || {
            venv.step(&batch, &mut out);
            venv.observe(&mut scaled);
            black_box(&scaled);
        }) / n as f64
    };
    rows.push((
        format!("vectorised step + scaled f32 observation ({n} envs, auto-reset), per env"),
        per_env_step(&mut venv),
    ));
    venv.track_revisits();
    rows.push((
        "  the same with revisit tracking (--revisit-penalty)".to_string(),
        per_env_step(&mut venv),
    ));
    for (label, memory) in [
        (
            "  the same with the door memory in the observation (171 values)",
            MemoryInputs::Doors,
        ),
        (
            "  the same with the door memory and unseen-cell counts (175 values)",
            MemoryInputs::DoorsAndUnseen,
        ),
    ] {
        let mut envs = VecEnv::new(spec.clone(), n, 3);
        envs.memory_inputs(memory, 0.0, 0.0);
        let mut memory_rows = vec![0f32; n * envs.obs_len()];
        let ns = best_ns(5, iters / n, || {
            envs.step(&batch, &mut out);
            envs.observe(&mut memory_rows);
            black_box(&memory_rows);
        });
        rows.push((label.to_string(), ns / n as f64));
    }
    rows
}

/// Best of `rounds` windows of `iters` steps: ns of a step (and its observation with
/// `observe`) on `spec`'s episodes (seeds 0, 1, … as they end, resets included), `actions` in
/// turn, the episodes keeping the records `tracks` names.
fn episode_step_ns(
    spec: &TaskSpec,
    actions: &[Action],
    (rounds, iters): (usize, usize),
    tracks: MemoryInputs,
    observe: bool,
) -> f64 {
    let new_episode = |seed: u64| {
        let mut ep = spec.generate(seed);
        ep.track(tracks);
        ep
    };
    let (mut seed, mut k) = (0, 0);
    let mut ep = new_episode(seed);
    let mut obs = [0u8; OBS_LEN];
    best_ns(rounds, iters, || {
        if ep.is_done() {
            seed += 1;
            ep = new_episode(seed);
        }
        black_box(ep.step(actions[k % actions.len()]));
        if observe {
            ep.observe_into(&mut obs);
            black_box(&obs);
        }
        k += 1;
    })
}

/// Rounds of Minigrid's timing, each right after one window of each of firl's two step +
/// observation rows.
const MINIGRID_ROUNDS: usize = 3;

/// The row Minigrid's own step is compared with.
const BARE_STEP_OBS: &str = "step + observation, tracking nothing (what a Minigrid step computes)";

/// `firl bench env`: the rows, and with `minigrid` (a Python with Minigrid) rounds of
/// Minigrid's own steps/s on the same task (scripts/minigrid_env_bench.py), each after a
/// window of firl's step + observation rows, and the ratios.
pub fn print_env_bench(iters: usize, minigrid: Option<&std::path::Path>) -> anyhow::Result<()> {
    println!("environment: OpenDoors(red, blue, yellow) 9x9, random actions, one core");
    println!("{:<72} {:>10} {:>14}", "operation", "ns/op", "steps/s");
    let rows = env_bench(iters);
    for (name, ns) in &rows {
        println!("{name:<72} {ns:>10.1} {:>14.0}", 1e9 / ns);
    }
    let Some(python) = minigrid else {
        return Ok(());
    };
    // The machine's speed moves by up to 2x within a minute: each round times one window of
    // each side, next to each other, and the rounds' ratios are reported with their median.
    println!(
        "Farama Minigrid on the same task (scripts/minigrid_env_bench.py), {MINIGRID_ROUNDS} \
         rounds, each one window of {} firl steps a row and then 50000 Minigrid steps:",
        5 * iters
    );
    let spec = bench_task();
    let actions = random_actions();
    let (mut bare, mut full) = (Vec::new(), Vec::new());
    for round in 1..=MINIGRID_ROUNDS {
        let window = (1, 5 * iters);
        let b = episode_step_ns(&spec, &actions, window, MemoryInputs::None, true);
        let f = episode_step_ns(&spec, &actions, window, MemoryInputs::DoorsAndUnseen, true);
        let theirs = script_steps_per_s(
            "--minigrid",
            python,
            (
                "minigrid_env_bench.py",
                include_str!("../scripts/minigrid_env_bench.py"),
            ),
            &[
                "--steps".into(),
                "50000".into(),
                "--rounds".into(),
                "1".into(),
            ],
        )?;
        let (rb, rf) = (1e9 / b / theirs, 1e9 / f / theirs);
        println!(
            "  round {round}: firl {b:.1} ns tracking nothing ({rb:.0}x), {f:.1} ns with its \
             records ({rf:.0}x)"
        );
        bare.push(rb);
        full.push(rf);
    }
    let median = |mut r: Vec<f64>| {
        r.sort_by(f64::total_cmp);
        r[r.len() / 2]
    };
    println!("  the median round:");
    for (label, ratios) in [(BARE_STEP_OBS, bare), ("step + observation", full)] {
        println!("  {label}: {:.0}x Minigrid", median(ratios));
    }
    Ok(())
}

/// FIRL fit latency from one demonstration, skill queries included (`firl bench fit`).
pub fn fit_bench(all: Vec<crate::policy::Skill>, repeats: usize) -> anyhow::Result<()> {
    use crate::learn::firl::{FirlOptions, fit_model};
    let spec = bench_task();
    let demo = crate::demo::record_with_instructor(&spec, 1, crate::reproduce::DEMO_SEED)
        .demonstrations
        .remove(0);
    let steps = [demo.steps.as_slice()];
    for (label, pool) in [
        ("k=3 (red, blue, yellow)", vec![&all[0], &all[2], &all[4]]),
        ("k=6 (all colours)", all.iter().collect::<Vec<_>>()),
    ] {
        let mut ms = Vec::new();
        let mut last = None;
        for seed in 0..repeats.max(1) as u64 {
            let mut opts = FirlOptions::default();
            opts.fit.seed = seed;
            let t = Instant::now();
            let model = fit_model(&pool, &steps, &opts)?;
            ms.push(t.elapsed().as_secs_f64() * 1e3);
            last = Some(model.report);
        }
        ms.sort_by(f64::total_cmp);
        let r = last.expect("at least one fit");
        println!(
            "fit {label}: median {:.1} ms, min {:.1} ms over {} fits of a {}-step demo (skill queries included); last fit {} epochs, final loss {:.2e} ({})",
            ms[ms.len() / 2],
            ms[0],
            ms.len(),
            demo.steps.len(),
            r.epochs,
            r.final_loss,
            r.stop_reason
        );
    }
    Ok(())
}

/// Runs a committed Python script (`script`: its name in scripts/ and its text, compiled in,
/// written to a fresh temp file) with `python` and `args` and `--json`; prints the script's
/// first line and returns the `steps_per_s` of its JSON line. `flag` names the option in errors.
pub(crate) fn script_steps_per_s(
    flag: &str,
    python: &std::path::Path,
    script: (&str, &str),
    args: &[String],
) -> anyhow::Result<f64> {
    use anyhow::Context;
    use std::io::Write;
    let (name, text) = script;
    // In a private directory (0700): Python imports from the script's own directory first, so
    // in the shared temp dir anyone's numpy.py would be imported.
    let dir = tempfile::tempdir()?;
    let path = dir.path().join(name);
    std::fs::File::create(&path)?.write_all(text.as_bytes())?;
    let out = std::process::Command::new(python)
        .arg(&path)
        .args(args)
        .arg("--json")
        .output()
        .with_context(|| format!("{flag}: running {}", python.display()))?;
    anyhow::ensure!(
        out.status.success(),
        "{flag}: scripts/{name} failed ({}): {}",
        out.status,
        String::from_utf8_lossy(&out.stderr).trim()
    );
    let stdout = String::from_utf8_lossy(&out.stdout);
    let figures = stdout
        .lines()
        .rev()
        .find_map(|l| serde_json::from_str::<serde_json::Map<String, serde_json::Value>>(l).ok())
        .with_context(|| format!("{flag}: scripts/{name} printed no JSON object line"))?;
    println!("  {}", stdout.lines().next().unwrap_or_default());
    figures["steps_per_s"]
        .as_f64()
        .with_context(|| format!("{flag}: no steps_per_s in the JSON of scripts/{name}"))
}
