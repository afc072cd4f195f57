//! The buttons world's sub-skills ("reach and press the <colour> button") trained with
//! Gaussian PPO and saved as firl skill packages, their greedy evaluation on held-out seeds,
//! and two baselines for `firl reproduce`: flat PPO on the whole task, and behaviour cloning
//! of the instructor's continuous actions.

use super::vec_env::{RobotEnvs, Shaping};
use crate::demo::{DemoFile, DemoStep};
use crate::env::Color;
use crate::learn::ppo::gaussian::{
    self, CurvePoint, GaussianPpoConfig, GaussianPpoOutcome, GreedyEval, greedy_actions,
};
use crate::policy::init::orthogonal_mlp;
use crate::policy::skill::{ActionSpec, ObservationSpec, SKILL_FORMAT, SKILL_VERSION};
use crate::policy::{Activation, Mlp, MlpConfig, SkillMeta, SkillPackage};
use crate::robot::task::TaskSpec;
use crate::robot::{ACTION_LEN, OBS_LEN};
use crate::world::Buttons;
use crate::world::eval::evaluate_vector;
use anyhow::{Context, Result};
use burn::optim::{AdamConfig, GradientsParams};
use burn::prelude::*;
use rand::SeedableRng;
use rand::seq::SliceRandom;
use rand_chacha::ChaCha8Rng;
use serde::{Deserialize, Serialize};
use std::path::Path;

/// First seed of the final held-out evaluations (skills, baselines); training seeds are
/// above 2^63 (`vec_env::TRAINING_SEED_BIT`), periodic evaluations use `PERIODIC_EVAL_SEED`.
pub const EVAL_SEED: u64 = 3_000_000_000;
pub const PERIODIC_EVAL_SEED: u64 = 2_500_000_000;
/// The file beside a skill package with its buttons-world training and evaluation record
/// (`SkillMeta::training`/`eval` name grid-world tasks).
pub const RECORD_FILE: &str = "robot.json";

/// The observation spec of every buttons-world skill.
pub fn observation_spec() -> ObservationSpec {
    ObservationSpec::float_box(OBS_LEN)
}

pub fn action_spec() -> ActionSpec {
    ActionSpec::continuous(vec![-1.0; ACTION_LEN], vec![1.0; ACTION_LEN])
}

/// Plays `episodes` episodes of `spec` (episode `i` from seed `seed + i`) with `policy`
/// mapping observation rows to action rows.
pub fn evaluate(
    policy: &mut dyn FnMut(&[f32], usize) -> Vec<f32>,
    spec: &TaskSpec,
    episodes: usize,
    seed: u64,
) -> GreedyEval {
    evaluate_vector(policy, |s| spec.generate(s), episodes, seed)
}

/// Greedy evaluation of a mean network (its output clipped).
pub fn evaluate_net(net: &Mlp, spec: &TaskSpec, episodes: usize, seed: u64) -> GreedyEval {
    let device = Device::flex();
    evaluate(
        &mut |obs, n| greedy_actions(net, &device, obs, n),
        spec,
        episodes,
        seed,
    )
}

/// How a buttons-world policy was trained, kept beside its package in `robot.json`.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct RobotRecord {
    pub algorithm: String,
    pub task: TaskSpec,
    pub shaping: Shaping,
    pub hyperparameters: GaussianPpoConfig,
    pub periodic_eval_episodes: usize,
    pub env_steps: u64,
    pub selected_at_env_steps: u64,
    pub wall_seconds: f64,
    pub log_std: Vec<f32>,
    /// The final greedy evaluation on held-out seeds.
    pub eval: Option<(TaskSpec, GreedyEval)>,
}

/// The default skill-training hyperparameters (see `scripts/train_robot_skills.sh`).
pub fn skill_config(seed: u64, total_steps: u64) -> GaussianPpoConfig {
    GaussianPpoConfig {
        total_steps,
        n_envs: 16,
        n_steps: 128,
        epochs: 5,
        minibatches: 8,
        learning_rate: 1e-3,
        init_log_std: -0.5,
        seed,
        eval_every: 100_000,
        ..GaussianPpoConfig::default()
    }
}

/// Trains a policy on `spec` with periodic greedy evaluations on `eval_episodes` episodes from
/// `PERIODIC_EVAL_SEED`; returns the outcome and its record (without the final evaluation).
pub fn train_on(
    spec: &TaskSpec,
    cfg: &GaussianPpoConfig,
    shaping: &Shaping,
    eval_episodes: usize,
    on_point: &mut dyn FnMut(&CurvePoint),
) -> (GaussianPpoOutcome, RobotRecord) {
    let mut envs = RobotEnvs::new(spec.clone(), cfg.n_envs, cfg.seed, shaping.clone());
    let mut eval = |net: &Mlp| evaluate_net(net, spec, eval_episodes, PERIODIC_EVAL_SEED);
    let out = gaussian::train(&mut envs, cfg, Some(&mut eval), on_point);
    let record = RobotRecord {
        algorithm: "ppo-gaussian".into(),
        task: spec.clone(),
        shaping: shaping.clone(),
        hyperparameters: cfg.clone(),
        periodic_eval_episodes: eval_episodes,
        env_steps: out.env_steps,
        selected_at_env_steps: out.selected_at,
        wall_seconds: out.wall_seconds,
        log_std: out.log_std.clone(),
        eval: None,
    };
    (out, record)
}

/// The skill package of a trained mean network for `color`.
pub fn skill_package(color: Color, network: MlpConfig, net: &Mlp) -> SkillPackage {
    SkillPackage {
        meta: SkillMeta {
            format: SKILL_FORMAT.into(),
            version: SKILL_VERSION,
            name: format!("press-{color}"),
            description: format!(
                "Buttons world: reach and press the {color} button among others \
                 (observation robot::OBS_NAMES, action [vx, vy, press]; the greedy action is \
                 the network's output clipped to [-1, 1]). Training and evaluation: robot.json."
            ),
            observation: observation_spec(),
            action: action_spec(),
            weights_sha256: String::new(),
            training: None,
            eval: None,
        },
        network,
        weights: net.export(),
    }
}

/// Writes the package and its `robot.json`.
pub fn save_skill(dir: &Path, package: &SkillPackage, record: &RobotRecord) -> Result<()> {
    package.save(dir)?;
    std::fs::write(
        dir.join(RECORD_FILE),
        serde_json::to_string_pretty(record)? + "\n",
    )?;
    Ok(())
}

/// A package and its record (if it has one).
pub fn load_skill(dir: &Path) -> Result<(SkillPackage, Option<RobotRecord>)> {
    Ok((SkillPackage::load(dir)?, load_record(dir)?))
}

/// The buttons-world record beside a package (`robot.json`), if it has one.
pub fn load_record(dir: &Path) -> Result<Option<RobotRecord>> {
    let path = dir.join(RECORD_FILE);
    match std::fs::read_to_string(&path) {
        Ok(text) => Ok(Some(
            serde_json::from_str(&text).with_context(|| format!("parsing {}", path.display()))?,
        )),
        Err(_) => Ok(None),
    }
}

/// A package's mean network on the CPU.
pub fn skill_net(package: &SkillPackage) -> Result<Mlp> {
    package
        .network
        .init_with(&package.weights, &Device::flex())
        .map_err(anyhow::Error::msg)
}

/// A baseline's result on held-out episodes.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct BaselineResult {
    pub name: String,
    pub task: TaskSpec,
    pub seed: u64,
    /// Env steps (flat PPO) or demonstration steps (behaviour cloning) learnt from.
    pub train_steps: u64,
    pub wall_seconds: f64,
    pub eval: GreedyEval,
}

/// Flat PPO: a Gaussian policy trained directly on `spec` (with the same training-only
/// shaping as the skills, toward the next button in order) for `steps` env steps, evaluated
/// greedily on `eval_episodes` held-out episodes from `EVAL_SEED`.
pub fn flat_ppo(spec: &TaskSpec, steps: u64, seed: u64, eval_episodes: usize) -> BaselineResult {
    let cfg = GaussianPpoConfig {
        eval_every: steps / 10,
        ..skill_config(seed, steps)
    };
    let (out, _) = train_on(spec, &cfg, &Shaping::default(), 200, &mut |_| {});
    BaselineResult {
        name: "flat-ppo".into(),
        task: spec.clone(),
        seed,
        train_steps: out.env_steps,
        wall_seconds: out.wall_seconds,
        eval: evaluate_net(&out.actor, spec, eval_episodes, EVAL_SEED),
    }
}

/// Settings of [`behaviour_cloning`].
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct BcConfig {
    pub hidden: Vec<usize>,
    pub epochs: usize,
    pub batch: usize,
    pub learning_rate: f64,
    pub seed: u64,
}

impl Default for BcConfig {
    fn default() -> Self {
        BcConfig {
            hidden: vec![64, 64],
            epochs: 200,
            batch: 64,
            learning_rate: 1e-3,
            seed: 0,
        }
    }
}

/// Behaviour cloning: an MLP regressing the demonstrations' actions (clipped to [−1, 1]) from
/// the full observation (mean squared error, Adam); returns the network.
pub fn fit_bc(demos: &DemoFile<Buttons>, cfg: &BcConfig) -> (Mlp, MlpConfig) {
    let device = Device::flex().autodiff();
    let mut rng = ChaCha8Rng::seed_from_u64(cfg.seed);
    let config = MlpConfig::new([vec![OBS_LEN], cfg.hidden.clone(), vec![ACTION_LEN]].concat())
        .with_activation(Activation::Tanh);
    let mut net = config
        .init_with(&orthogonal_mlp(&config.sizes, 1.0, &mut rng), &device)
        .expect("consistent shapes");
    let steps: Vec<_> = demos.demonstrations.iter().flat_map(|d| &d.steps).collect();
    let mut optim = AdamConfig::new().init();
    let mut order: Vec<usize> = (0..steps.len()).collect();
    for _ in 0..cfg.epochs {
        order.shuffle(&mut rng);
        for mb in order.chunks(cfg.batch.max(1)) {
            let m = mb.len();
            let x: Vec<f32> = mb
                .iter()
                .flat_map(|&i| float_obs(steps[i]))
                .copied()
                .collect();
            let y: Vec<f32> = mb
                .iter()
                .flat_map(|&i| float_action(steps[i]).iter().map(|a| a.clamp(-1.0, 1.0)))
                .collect();
            let x = Tensor::<2>::from_data(TensorData::new(x, [m, OBS_LEN]), &device);
            let y = Tensor::<2>::from_data(TensorData::new(y, [m, ACTION_LEN]), &device);
            let loss = (net.forward(x) - y).square().mean();
            let grads = GradientsParams::from_grads(loss.backward(), &net);
            net = optim.step(cfg.learning_rate, net, grads);
        }
    }
    let net = config
        .init_with(&net.valid().export(), &Device::flex())
        .expect("exported shapes");
    (net, config)
}

/// [`fit_bc`] on `demos`, evaluated greedily on `eval_episodes` held-out episodes of the
/// demonstrations' task from `EVAL_SEED`.
pub fn behaviour_cloning(
    demos: &DemoFile<Buttons>,
    cfg: &BcConfig,
    eval_episodes: usize,
) -> BaselineResult {
    let started = std::time::Instant::now();
    let (net, _) = fit_bc(demos, cfg);
    let wall_seconds = started.elapsed().as_secs_f64();
    BaselineResult {
        name: "bc".into(),
        task: demos.task.clone(),
        seed: cfg.seed,
        train_steps: demos
            .demonstrations
            .iter()
            .map(|d| d.steps.len() as u64)
            .sum(),
        wall_seconds,
        eval: evaluate_net(&net, &demos.task, eval_episodes, EVAL_SEED),
    }
}

fn float_obs(step: &DemoStep) -> &[f32] {
    step.values().expect("buttons-world steps observe floats")
}

fn float_action(step: &DemoStep) -> &[f32] {
    step.action
        .continuous()
        .expect("buttons-world steps act continuously")
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::demo::record;
    use crate::robot::instructor::Instructor;

    #[test]
    fn evaluation_counts_successes_of_a_policy() {
        // The instructor as a policy (one per episode, keyed by its start) solves them all;
        // standing still solves none.
        let spec = TaskSpec::press_one(Color::Blue);
        let still = evaluate(&mut |_, n| vec![0.0; n * ACTION_LEN], &spec, 10, 7);
        assert_eq!((still.success_rate, still.mean_length), (0.0, 100.0));
        let mut solved = 0;
        for k in 0..10 {
            let ep = spec.generate(7 + k);
            let mut i = Instructor::new(&ep, 7 + k);
            let mut ep = ep;
            while !ep.is_done() {
                let a = i.act(&ep);
                ep.step(&a);
            }
            solved += ep.is_success() as usize;
        }
        assert_eq!(solved, 10);
    }

    #[test]
    fn packages_round_trip_with_their_record() {
        let config = MlpConfig::new(vec![OBS_LEN, 8, ACTION_LEN]);
        let net = config
            .init_with(
                &orthogonal_mlp(&config.sizes, 1.0, &mut ChaCha8Rng::seed_from_u64(0)),
                &Device::flex(),
            )
            .unwrap();
        let package = skill_package(Color::Red, config, &net);
        let spec = TaskSpec::press_one(Color::Red);
        let record = RobotRecord {
            algorithm: "ppo-gaussian".into(),
            task: spec.clone(),
            shaping: Shaping::default(),
            hyperparameters: skill_config(1, 10),
            periodic_eval_episodes: 0,
            env_steps: 10,
            selected_at_env_steps: 10,
            wall_seconds: 0.0,
            log_std: vec![0.0; 3],
            eval: None,
        };
        let dir = tempfile::tempdir().unwrap();
        save_skill(dir.path(), &package, &record).unwrap();
        let (loaded, rec) = load_skill(dir.path()).unwrap();
        assert_eq!(loaded.weights, package.weights);
        assert_eq!(loaded.meta.observation, observation_spec());
        assert_eq!(rec, Some(record));
        let a = evaluate_net(&skill_net(&loaded).unwrap(), &spec, 4, 0);
        assert_eq!(a, evaluate_net(&net, &spec, 4, 0));
    }

    #[test]
    fn behaviour_cloning_fits_the_demonstrations() {
        let spec = TaskSpec::press_one(Color::Green);
        let demos = record::<Buttons>(&spec, 5, 100).unwrap();
        let cfg = BcConfig {
            epochs: 30,
            ..BcConfig::default()
        };
        let (net, _) = fit_bc(&demos, &cfg);
        // The fitted network is closer to the demonstrated actions than the zero action is.
        let steps: Vec<_> = demos.demonstrations.iter().flat_map(|d| &d.steps).collect();
        let obs: Vec<f32> = steps.iter().flat_map(|s| float_obs(s)).copied().collect();
        let out = greedy_actions(&net, &Device::flex(), &obs, steps.len());
        let (mut fit, mut zero) = (0.0, 0.0);
        for (s, a) in steps.iter().zip(out.chunks(ACTION_LEN)) {
            for (demo, fitted) in float_action(s).iter().zip(a) {
                fit += (demo.clamp(-1.0, 1.0) - fitted).powi(2);
                zero += demo.clamp(-1.0, 1.0).powi(2);
            }
        }
        assert!(fit < 0.5 * zero, "{fit} vs {zero}");
    }
}
