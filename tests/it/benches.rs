//! Every `firl bench` the docs show, in a short form: each runs to its end and prints its
//! figures (the figures themselves are read by people, compared within one run; no timing is
//! asserted here). `firl bench service` stopped at "observation: 147 values; the pool's skills
//! read more" once the seeded pool became the unseen-cell one, and nothing ran it.

use super::cli::firl;

#[test]
fn bench_env_runs() {
    let out = firl(&["bench", "env", "--iters", "20000"]);
    assert!(out.contains("steps/s"), "{out}");
}

#[test]
fn bench_fit_runs() {
    let out = firl(&["bench", "fit", "--repeats", "1"]);
    assert!(out.contains("median") && out.contains("epochs"), "{out}");
}

#[test]
fn bench_service_runs_against_the_seeded_pool() {
    let out = firl(&["bench", "service", "--requests", "20", "--seconds", "0.05"]);
    for line in [
        "Ping (gRPC floor, unary)",
        "Act (unary)",
        "ActStream (per step)",
        "ratios to the floor",
        "Act throughput,  8 concurrent clients",
        "fit latency",
    ] {
        assert!(out.contains(line), "{line:?} missing from:\n{out}");
    }
}

#[test]
fn bench_ppo_runs() {
    let out = firl(&["bench", "ppo", "--steps", "2048"]);
    assert!(out.contains("steps/s"), "{out}");
}
