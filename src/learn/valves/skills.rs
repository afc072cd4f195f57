//! The valves world's skills `turn-<colour>`: small tanh MLPs cloned (mean squared error,
//! Adam) from a smooth scripted controller, the *teacher*, which is not the instructor:
//! velocity `clip(TEACHER_GAIN · Δ, ±2)` per axis toward its valve (Δ in units: it slows
//! down over the last `2 / TEACHER_GAIN` units) and twist `tanh(TWIST_SHARPNESS ·
//! (TWIST_RADIUS − |Δ|))`, positive only within `TWIST_RADIUS` (< `REACH`) of its valve.
//! Training states come from seeded teacher rollouts with Gaussian velocity noise on random
//! layouts, random turned flags and random starts; the labels are the teacher's clean
//! actions. Everything is seeded ([`train_pool`]), so the committed packages are regenerated
//! bit-identically by `cargo test --test firl valves::regenerate_valve_skills -- --ignored`
//! (which writes `skills/valves/`, about 30 s; the check that a fresh run gives the
//! committed bytes is `valves::committed_valve_skills_are_reproduced_bit_identically`).
//! Greedy success of each on its single-valve task: 100.0% of 1000 held-out episodes.

use crate::env::Color;
use crate::policy::init::orthogonal_mlp;
use crate::policy::skill::{ActionSpec, ObservationSpec, SKILL_FORMAT, SKILL_VERSION};
use crate::policy::{Activation, MlpConfig, Skill, SkillAction, SkillMeta, SkillPackage};
use crate::valves::world::{Layout, TaskSpec, observation, valve_index};
use crate::valves::{ACTION_HIGH, ACTION_LEN, ACTION_LOW, DT, OBS_LEN, SIDE, VALVES};
use crate::world::eval::{GreedyEval, evaluate_vector};
use anyhow::{Context, Result};
use burn::optim::{AdamConfig, GradientsParams};
use burn::prelude::*;
use rand::seq::SliceRandom;
use rand::{Rng, RngCore, SeedableRng};
use rand_chacha::ChaCha8Rng;
use rand_distr::{Distribution, Normal};
use serde::{Deserialize, Serialize};
use std::path::Path;

/// The teacher's proportional gain (per time unit: a step covers `DT` of it).
pub const TEACHER_GAIN: f32 = 1.0;
/// The teacher twists (positively) only this close to its valve (units).
pub const TWIST_RADIUS: f32 = 0.5;
pub const TWIST_SHARPNESS: f32 = 4.0;
/// First seed of held-out evaluations (skills and FIRL); training layouts are drawn above
/// 2^62.
pub const EVAL_SEED: u64 = 3_000_000_000;
const TRAINING_SEED_BIT: u64 = 1 << 62;
/// The seed the committed packages were trained from.
pub const POOL_SEED: u64 = 7;
/// The file beside a package with its training settings and greedy evaluation.
pub const RECORD_FILE: &str = "valves.json";

pub fn observation_spec() -> ObservationSpec {
    ObservationSpec::float_box(OBS_LEN)
}

pub fn action_spec() -> ActionSpec {
    ActionSpec::continuous(ACTION_LOW.to_vec(), ACTION_HIGH.to_vec())
}

/// The teacher's action for valve `v` with the agent at `agent`.
pub fn teacher(layout: &Layout, v: usize, agent: [f32; 2]) -> [f32; ACTION_LEN] {
    let p = layout.valves[v];
    let d = [p[0] - agent[0], p[1] - agent[1]];
    let dist = (d[0] * d[0] + d[1] * d[1]).sqrt();
    [
        (TEACHER_GAIN * d[0]).clamp(ACTION_LOW[0], ACTION_HIGH[0]),
        (TEACHER_GAIN * d[1]).clamp(ACTION_LOW[1], ACTION_HIGH[1]),
        (TWIST_SHARPNESS * (TWIST_RADIUS - dist)).tanh(),
    ]
}

/// Behaviour-cloning settings (also recorded beside each package).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct BcConfig {
    pub hidden: Vec<usize>,
    /// Teacher rollouts and their length (steps) for the training states.
    pub rollouts: usize,
    pub rollout_steps: usize,
    /// σ of the Gaussian noise on the rollouts' velocity (units per time), for coverage.
    pub exploration: f32,
    pub epochs: usize,
    pub batch: usize,
    pub learning_rate: f64,
    pub seed: u64,
}

impl Default for BcConfig {
    fn default() -> Self {
        BcConfig {
            hidden: vec![64, 64],
            rollouts: 400,
            rollout_steps: 60,
            exploration: 1.0,
            epochs: 60,
            batch: 256,
            learning_rate: 3e-3,
            seed: POOL_SEED,
        }
    }
}

/// Greedy results on held-out episodes.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Eval {
    pub episodes: usize,
    pub seed: u64,
    pub success_rate: f64,
    pub mean_length: f64,
    pub timeouts: usize,
    pub wrong_valves: usize,
}

/// How a skill was made, kept beside its package in `valves.json`.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct SkillRecord {
    pub algorithm: String,
    pub teacher_gain: f32,
    pub twist_radius: f32,
    pub twist_sharpness: f32,
    pub config: BcConfig,
    pub samples: usize,
    /// Mean squared error in range units over the last epoch.
    pub final_loss: f64,
    /// Greedy success on its single-valve task.
    pub eval: Eval,
}

/// Plays `episodes` episodes of `spec` (episode `i` from seed `seed + i`) with `policy`
/// mapping observation rows to action rows.
pub fn evaluate(
    policy: &mut dyn FnMut(&[f32], usize) -> Vec<f32>,
    spec: &TaskSpec,
    episodes: usize,
    seed: u64,
) -> Eval {
    Eval::from(&evaluate_vector(
        policy,
        |s| spec.generate(s),
        episodes,
        seed,
    ))
}

impl From<&GreedyEval> for Eval {
    fn from(e: &GreedyEval) -> Eval {
        Eval {
            episodes: e.episodes,
            seed: e.seed,
            success_rate: e.success_rate,
            mean_length: e.mean_length,
            timeouts: e.timeouts,
            wrong_valves: e.wrong_ends,
        }
    }
}

/// The continuous actions of `skill` on `batch` observation rows, row-major.
pub fn skill_actions(skill: &Skill, rows: &[f32], batch: usize) -> Vec<f32> {
    skill
        .act_encoded(rows, batch)
        .into_iter()
        .flat_map(|a| match a {
            SkillAction::Continuous(a) => a,
            SkillAction::Discrete(_) => unreachable!("valves-world skills act continuously"),
        })
        .collect()
}

/// Greedy success of `skill` on `episodes` held-out episodes of `spec` from `seed`.
pub fn evaluate_skill(skill: &Skill, spec: &TaskSpec, episodes: usize, seed: u64) -> Eval {
    evaluate(
        &mut |rows, n| skill_actions(skill, rows, n),
        spec,
        episodes,
        seed,
    )
}

/// The training set of `color`'s skill: observation rows and the teacher's actions.
fn training_set(color: Color, cfg: &BcConfig, rng: &mut ChaCha8Rng) -> (Vec<f32>, Vec<f32>) {
    let v = valve_index(color);
    let noise = Normal::new(0.0, cfg.exploration.max(0.0)).expect("finite σ");
    let (mut x, mut y) = (Vec::new(), Vec::new());
    let mut row = vec![0f32; OBS_LEN];
    for r in 0..cfg.rollouts {
        let layout = Layout::generate(TRAINING_SEED_BIT | (rng.next_u64() >> 2));
        let turned: [bool; 4] = std::array::from_fn(|_| rng.random_bool(0.5));
        let mut agent = if r % 2 == 0 {
            layout.agent
        } else {
            [rng.random_range(0.0..SIDE), rng.random_range(0.0..SIDE)]
        };
        for _ in 0..cfg.rollout_steps {
            observation(&layout, agent, turned, &mut row);
            let a = teacher(&layout, v, agent);
            x.extend_from_slice(&row);
            y.extend_from_slice(&a);
            for k in 0..2 {
                let vel = (a[k] + noise.sample(rng)).clamp(ACTION_LOW[k], ACTION_HIGH[k]);
                agent[k] = (agent[k] + vel * DT).clamp(0.0, SIDE);
            }
        }
    }
    (x, y)
}

/// Trains `color`'s skill (behaviour cloning of the teacher, seeded by `cfg.seed` and the
/// colour); returns the package and its record (greedy evaluation on `eval_episodes`
/// episodes of `TurnValves([color])` from `EVAL_SEED`).
pub fn train_skill(
    color: Color,
    cfg: &BcConfig,
    eval_episodes: usize,
) -> (SkillPackage, SkillRecord) {
    let mut rng = ChaCha8Rng::seed_from_u64(cfg.seed ^ (0x7a1e_5000 + color.index() as u64));
    let (x, y) = training_set(color, cfg, &mut rng);
    let samples = y.len() / ACTION_LEN;
    let device = Device::flex().autodiff();
    let config = MlpConfig::new([vec![OBS_LEN], cfg.hidden.clone(), vec![ACTION_LEN]].concat())
        .with_activation(Activation::Tanh);
    let mut net = config
        .init_with(&orthogonal_mlp(&config.sizes, 0.1, &mut rng), &device)
        .expect("consistent shapes");
    let range: Vec<f32> = ACTION_LOW
        .iter()
        .zip(&ACTION_HIGH)
        .map(|(l, h)| 1.0 / (h - l))
        .collect();
    let mut optim = AdamConfig::new().init();
    let mut order: Vec<usize> = (0..samples).collect();
    let mut final_loss = 0.0;
    for _ in 0..cfg.epochs {
        order.shuffle(&mut rng);
        let (mut sum, mut count) = (0.0f64, 0usize);
        for mb in order.chunks(cfg.batch.max(1)) {
            let m = mb.len();
            let xs: Vec<f32> = mb
                .iter()
                .flat_map(|&i| &x[i * OBS_LEN..(i + 1) * OBS_LEN])
                .copied()
                .collect();
            let ys: Vec<f32> = mb
                .iter()
                .flat_map(|&i| &y[i * ACTION_LEN..(i + 1) * ACTION_LEN])
                .copied()
                .collect();
            let xs = Tensor::<2>::from_data(TensorData::new(xs, [m, OBS_LEN]), &device);
            let ys = Tensor::<2>::from_data(TensorData::new(ys, [m, ACTION_LEN]), &device);
            let scale =
                Tensor::<1>::from_data(TensorData::new(range.clone(), [ACTION_LEN]), &device)
                    .unsqueeze::<2>();
            let loss = ((net.forward(xs) - ys) * scale).square().mean();
            sum += f64::from(loss.clone().into_scalar::<f32>()) * m as f64;
            count += m;
            let grads = GradientsParams::from_grads(loss.backward(), &net);
            net = optim.step(cfg.learning_rate, net, grads);
        }
        final_loss = sum / count.max(1) as f64;
    }
    let package = skill_package(color, config, net.valid().export());
    let skill = Skill::new(package.clone()).expect("a trained network fits its config");
    let eval = evaluate_skill(&skill, &TaskSpec::turn_one(color), eval_episodes, EVAL_SEED);
    let record = SkillRecord {
        algorithm: "behaviour-cloning-mse-of-scripted-teacher".into(),
        teacher_gain: TEACHER_GAIN,
        twist_radius: TWIST_RADIUS,
        twist_sharpness: TWIST_SHARPNESS,
        config: cfg.clone(),
        samples,
        final_loss,
        eval,
    };
    (package, record)
}

/// The package of `color`'s network.
pub fn skill_package(
    color: Color,
    network: MlpConfig,
    weights: Vec<crate::policy::LayerWeights>,
) -> SkillPackage {
    SkillPackage {
        meta: SkillMeta {
            format: SKILL_FORMAT.into(),
            version: SKILL_VERSION,
            name: format!("turn-{color}"),
            description: format!(
                "Valves world: reach and turn the {color} valve among others (observation: \
                 per valve red, green, blue, yellow [dx/10, dy/10, turned], then agent x/10, \
                 y/10; action [vx, vy, twist] in [-2, 2] x [-2, 2] x [-1, 1], the network's \
                 output clipped). Training and evaluation: valves.json."
            ),
            observation: observation_spec(),
            action: action_spec(),
            weights_sha256: String::new(),
            training: None,
            eval: None,
        },
        network,
        weights,
    }
}

/// Trains the four skills (in `VALVES` order) with `cfg`.
pub fn train_pool(cfg: &BcConfig, eval_episodes: usize) -> Vec<(SkillPackage, SkillRecord)> {
    VALVES
        .iter()
        .map(|&c| train_skill(c, cfg, eval_episodes))
        .collect()
}

/// Writes a package and its record into `dir`.
pub fn save_skill(dir: &Path, package: &SkillPackage, record: &SkillRecord) -> Result<()> {
    package.save(dir)?;
    std::fs::write(
        dir.join(RECORD_FILE),
        serde_json::to_string_pretty(record)? + "\n",
    )?;
    Ok(())
}

/// The committed pool's folder (`skills/valves` in the crate).
pub fn pool_dir() -> std::path::PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("skills/valves")
}

/// Regenerates the committed pool into `dir` (`dir/<colour>/`): [`train_pool`] with the
/// default settings, evaluated on 1000 episodes.
pub fn write_pool(dir: &Path) -> Result<Vec<SkillRecord>> {
    let mut records = Vec::new();
    for (package, record) in train_pool(&BcConfig::default(), 1000) {
        let name = package.meta.name.trim_start_matches("turn-").to_string();
        save_skill(&dir.join(name), &package, &record)?;
        records.push(record);
    }
    Ok(records)
}

/// The skills of `colors` from `dir/<colour>/`.
pub fn load_skills(dir: &Path, colors: &[Color]) -> Result<Vec<Skill>> {
    colors
        .iter()
        .map(|c| Skill::new(SkillPackage::load(&dir.join(c.name()))?))
        .collect::<Result<_>>()
        .with_context(|| format!("loading valves-world skills from {}", dir.display()))
}

/// The four skills in `VALVES` order.
pub fn load_pool(dir: &Path) -> Result<Vec<Skill>> {
    load_skills(dir, &VALVES)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_teacher_solves_its_task() {
        // The teacher itself, as a policy: each row's valve offset is read off the row.
        for color in VALVES {
            let v = valve_index(color);
            let eval = evaluate(
                &mut |rows, _| {
                    rows.chunks_exact(OBS_LEN)
                        .flat_map(|r| {
                            let layout = Layout {
                                agent: [0.0; 2],
                                valves: [[r[3 * v] * SIDE, r[3 * v + 1] * SIDE]; 4],
                            };
                            teacher(&layout, v, [0.0; 2])
                        })
                        .collect()
                },
                &TaskSpec::turn_one(color),
                200,
                EVAL_SEED,
            );
            assert_eq!(eval.success_rate, 1.0, "{color}: {eval:?}");
        }
    }
}
