//! The "valves" world: a second continuous-action test world, built unlike the buttons world
//! (`crate::robot`) to check FIRL's *default* continuous match rule (the automatic ε of
//! `learn::firl::evidence`) on a world it was not tuned on.
//!
//! # The world
//! A point agent in an open 10 × 10 square (units; no walls inside, no collisions) with four
//! valves, red, green, blue and yellow (`VALVES`), at seeded positions (ChaCha8): valves at
//! least `BORDER` from the edges and `MIN_SPACING` apart, the agent at least
//! `START_CLEARANCE` from every valve ([`world::Layout::generate`]).
//!
//! # Observation (`OBS_LEN` = 14 floats, names in [`OBS_NAMES`])
//! For each valve in `VALVES` order `[dx/10, dy/10, turned]` (valve centre − agent, in tens
//! of units; the turned flag 0 or 1), then the agent's `x/10, y/10` at the end.
//!
//! # Action (`ACTION_LEN` = 3 floats, the box `ACTION_LOW`..`ACTION_HIGH`)
//! `[vx, vy, twist]` in `[-2, 2] × [-2, 2] × [-1, 1]` (clipped): the agent moves `v · DT`
//! (at most 0.2 units per axis and step, clamped to the square) after the twist; `twist > 0`
//! turns the valve whose centre is within `REACH` (0.6 units) of the observed position.
//!
//! # Task and rewards
//! `TurnValves(order)` ([`world::TaskSpec`]): turning the next valve in order pays +1,
//! turning the last one ends the episode as a success; turning any other unturned valve
//! pays −1 and fails it; turning a turned valve does nothing. `STEPS_PER_STAGE · (N + 1)`
//! steps at most (240 for 3 valves, 120 for a skill's single valve).
//!
//! # Instructor (not a skill: [`instructor`])
//! Bang-bang: each velocity axis at ±2 toward the next valve (0 within 0.1 units on that
//! axis), twist +1 within `REACH` of the next valve and −1 otherwise. Deterministic. It
//! solves 100% of the 3-valve layouts (`valves::instructor_solves_its_tasks` in the tests).
//!
//! # Skills `turn-<colour>` ([`skills`], committed under `skills/valves/<colour>/`)
//! 14 → 64 → 64 → 3 tanh MLPs cloned (MSE in range units, Adam, 24,000 states each) from a
//! smooth proportional teacher (velocity `clip(1.0 · Δ, ±2)`, twist `tanh(4 · (0.5 − |Δ|))`),
//! seeded by `skills::POOL_SEED`; `cargo test --test firl valves::regenerate_valve_skills --
//! --ignored` rewrites them ([`skills::write_pool`], about 30 s) and
//! `valves::committed_valve_skills_are_reproduced_bit_identically` (also `--ignored`) checks
//! a fresh run gives the committed files byte for byte. Greedy success on their
//! single-valve task, 1000 held-out episodes from `skills::EVAL_SEED` (in each
//! `valves.json`): 100.0% for all four (mean lengths 27.7, 28.0, 28.1, 29.1 steps).
//!
//! # FIRL with the defaults ([`firl`])
//! One instructor demonstration and `FirlOptions::default()`: the paper's reward-augmented
//! loss `L'` and no ε (the automatic graded rule); `s^m` is the turned flags in task order.
//! On TurnValves(red, green, blue), 200 held-out episodes from `skills::EVAL_SEED`
//! (instructor 100.0%), demonstrations from seeds `firl::DEMO_SEED + k`, k = 0..30
//! (`valves::survey_default_rule`, ignored; `valves::default_fits_reach_the_instructor` runs
//! k < 3): every gate passes and every fit reaches 100.0%, the automatic ε between 1.09 and
//! 1.42 (range units).
//!
//! With the return-to-go loss (γ 0.9, the buttons world's; `VALVES_LOSS=return-to-go`) the
//! same rule serves this world worse: 25/30 gates pass, 22/30 fits reach 90%, and the gate
//! passes three fits that fail (seeds 1008–1010, 0%). The bang-bang instructor moving at full
//! speed toward a near valve matches a skill heading for a *farther* valve in the same
//! direction (saturated too, distance ≈ 0.0–0.1) better than the right skill, which slows
//! down near its valve (0.3–0.5); only the decisive step (the instructor's +1 twist, where the
//! right skill is at 0.55–0.78 and the others beyond 1.1) tells them apart, and return-to-go
//! weighs the approach before it. `L'` weighs the decisive steps alone.

pub mod instructor;
pub mod world;

use crate::env::Color;

pub use world::{Episode, Layout, Outcome, TaskSpec};

/// The valves, in observation order.
pub const VALVES: [Color; 4] = [Color::Red, Color::Green, Color::Blue, Color::Yellow];
/// Side of the square (units).
pub const SIDE: f32 = 10.0;
/// Valves keep this far from the edges, and this far apart; the agent starts this far from
/// every valve.
pub const BORDER: f32 = 1.0;
pub const MIN_SPACING: f32 = 2.0;
pub const START_CLEARANCE: f32 = 1.5;
/// A twist turns a valve whose centre is this close (units).
pub const REACH: f32 = 0.6;
/// Time per step: the agent moves `v · DT`.
pub const DT: f32 = 0.1;
pub const STEPS_PER_STAGE: usize = 60;
pub const OBS_LEN: usize = 14;
pub const ACTION_LEN: usize = 3;
pub const ACTION_LOW: [f32; ACTION_LEN] = [-2.0, -2.0, -1.0];
pub const ACTION_HIGH: [f32; ACTION_LEN] = [2.0, 2.0, 1.0];

pub const OBS_NAMES: [&str; OBS_LEN] = [
    "red.dx",
    "red.dy",
    "red.turned",
    "green.dx",
    "green.dy",
    "green.turned",
    "blue.dx",
    "blue.dy",
    "blue.turned",
    "yellow.dx",
    "yellow.dy",
    "yellow.turned",
    "agent_x",
    "agent_y",
];

pub const ACTION_NAMES: [&str; ACTION_LEN] = ["vx", "vy", "twist"];
