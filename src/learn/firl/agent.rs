//! A fitted FIRL model (controller + how it reads the world) and the agent that runs it over
//! a pool of frozen skills.
//!
//! One file (~580 lines): the model's stored form, its checks on load and the agent that runs
//! it, which all read the same fields.

use super::controller::{Controller, ControllerConfig, FrozenController, Selection};
use super::evidence::{PoolEvidence, StageSpan};
use super::fit::{FitConfig, FitData, FitError, FitReport, fit_controller};
use super::loss::StepWeighting;
use super::matching::MatchTable;
use super::quality::{self, FitQuality, ReportInputs};
use super::select::{FeatureSelection, decisive_steps, select_features};
use crate::demo::DemoStep;
use crate::env::memory::{MEMORY_LEN, MemoryInputs, UNSEEN_LEN};
use crate::env::task::FEATURE_NAMES;
use crate::env::vec_env::scale_obs;
use crate::env::{Action, Episode, OBS_LEN};
use crate::learn::eval::Agent;
use crate::policy::{Observation, Skill, SkillAction, argmax};
use anyhow::{Context, Result, bail};
use burn::prelude::*;
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use serde::{Deserialize, Serialize};

/// What the controller reads, as the user asks for it.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize, Default)]
#[serde(rename_all = "snake_case", tag = "kind")]
pub enum InputChoice {
    /// The task's minimal observation `s^m` (open flags of the target doors): observation
    /// minimization on.
    #[default]
    Minimal,
    /// The full 147-value egocentric observation (scaled): observation minimization off.
    Full,
    /// Named features chosen by the user.
    Named { names: Vec<String> },
    /// Features chosen by [`select_features`] from the demonstrations.
    Automatic { max_features: usize },
}

/// What a fitted controller reads (resolved: automatic becomes the chosen features).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case", tag = "kind")]
pub enum ControllerInput {
    Minimal {
        len: usize,
    },
    /// The full observation: a MiniGrid image scaled by its maxima, or a float vector as sent.
    Full {
        #[serde(default = "image_len")]
        len: usize,
    },
    /// Feature indices into [`FEATURE_NAMES`] and the divisor applied to each.
    Features {
        indices: Vec<usize>,
        names: Vec<String>,
        scale: Vec<f32>,
    },
}

impl ControllerInput {
    pub fn len(&self) -> usize {
        match self {
            ControllerInput::Minimal { len } => *len,
            ControllerInput::Full { len } => *len,
            ControllerInput::Features { indices, .. } => indices.len(),
        }
    }

    pub fn is_empty(&self) -> bool {
        self.len() == 0
    }

    /// The input row from a step's observation, minimal observation and features.
    pub fn row(&self, obs: &Observation, minimal: &[f32], features: &[f32], out: &mut Vec<f32>) {
        match self {
            ControllerInput::Minimal { .. } => out.extend_from_slice(minimal),
            ControllerInput::Full { .. } => match obs {
                Observation::Grid { image, .. } => {
                    let start = out.len();
                    out.resize(start + OBS_LEN, 0.0);
                    scale_obs(image, &mut out[start..]);
                }
                Observation::Vector(values) => out.extend_from_slice(values),
            },
            ControllerInput::Features { indices, scale, .. } => {
                out.extend(indices.iter().zip(scale).map(|(&i, s)| features[i] / s))
            }
        }
    }
}

/// Controller inputs stored before `Full` carried its length read the MiniGrid image.
fn image_len() -> usize {
    OBS_LEN
}

#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default)]
pub struct FirlOptions {
    pub input: InputChoice,
    pub weighting: StepWeighting,
    /// The match rule follows the pool's action spec; ε for continuous actions is
    /// `fit.action_epsilon`.
    pub fit: FitConfig,
}

impl Default for FirlOptions {
    fn default() -> Self {
        FirlOptions {
            input: InputChoice::Minimal,
            weighting: StepWeighting::Reward,
            fit: FitConfig::default(),
        }
    }
}

/// A fitted controller and everything needed to run it.
pub struct FirlModel {
    pub controller: Controller,
    pub config: ControllerConfig,
    pub input: ControllerInput,
    pub selection: Option<FeatureSelection>,
    pub report: FitReport,
    /// Fraction of demonstration steps where some skill matches (an upper bound on imitation).
    pub coverage: f64,
    /// The fit report (default for a stored controller rebuilt by [`FirlModel::from_parts`]).
    pub quality: FitQuality,
    /// What acting queries: the controller frozen when it was fitted or loaded.
    frozen: FrozenController,
}

/// The match table of one pool on some demonstrations: each skill is queried once, in one
/// batch, on every demonstration step. Discrete actions match when equal, continuous ones
/// by their distance in units of each dimension's range (the pool's skills share bounds)
/// through the task's indicator and ε, or the automatic rule ([`super::evidence`]).
/// The automatic rule weighs steps as the default loss does (the paper's `L'`).
pub fn match_table(pool: &[&Skill], demos: &[&[DemoStep]], fit: &FitConfig) -> Result<MatchTable> {
    let opts = FirlOptions {
        fit: fit.clone(),
        ..FirlOptions::default()
    };
    let (evidence, actions) = pool_evidence(pool, demos, &opts)?;
    Ok(evidence.match_table(&actions))
}

/// What the pool says about every demonstration step ([`PoolEvidence`]), and the
/// demonstrated actions, concatenated over demonstrations. Checks that every step can be
/// shown to every skill and that the pool's skills act alike.
pub fn pool_evidence(
    pool: &[&Skill],
    demos: &[&[DemoStep]],
    opts: &FirlOptions,
) -> Result<(PoolEvidence, Vec<SkillAction>)> {
    let Some(first) = pool.first() else {
        bail!("pool: at least one skill is needed");
    };
    let actions = &first.package.meta.action;
    let steps: Vec<(String, &DemoStep)> = demos
        .iter()
        .enumerate()
        .flat_map(|(d, demo)| {
            demo.iter()
                .enumerate()
                .map(move |(t, step)| (format!("demonstrations[{d}].steps[{t}]"), step))
        })
        .collect();
    for (field, step) in &steps {
        actions
            .check(field, &step.action)
            .map_err(anyhow::Error::msg)?;
    }
    for skill in pool {
        if !skill.package.meta.action.compatible(actions) {
            bail!(
                "pool: skill {} acts with {:?}, skill {} with {:?}",
                skill.name(),
                skill.package.meta.action,
                first.name(),
                actions
            );
        }
        let spec = &skill.package.meta.observation;
        if let Some((field, step)) = steps
            .iter()
            .find(|(_, s)| !s.observation.layout().fits(spec))
        {
            bail!("{}", missing_input(field, step, skill));
        }
    }
    let observations: Vec<&Observation> = steps.iter().map(|(_, s)| &s.observation).collect();
    let demo_actions: Vec<SkillAction> = steps.iter().map(|(_, s)| s.action.clone()).collect();
    let lengths: Vec<usize> = demos.iter().map(|d| d.len()).collect();
    let rewards: Vec<f32> = demos
        .iter()
        .flat_map(|d| d.iter().map(|s| s.reward))
        .collect();
    let decisive = quality::decisive(&rewards, &lengths);
    let stages: Vec<StageSpan> = quality::stages(&rewards, &lengths)
        .into_iter()
        .map(|(_, first, last)| StageSpan {
            first,
            last,
            ends_decisive: decisive[last],
        })
        .collect();
    let mut step_weights = Vec::with_capacity(rewards.len());
    for demo in demos {
        let r: Vec<f32> = demo.iter().map(|s| s.reward).collect();
        step_weights.extend(opts.weighting.weights(&r).map_err(anyhow::Error::msg)?);
    }
    let evidence = PoolEvidence::build(
        pool,
        &observations,
        &demo_actions,
        &stages,
        &step_weights,
        opts.fit.action_epsilon,
        opts.fit.action_match,
    );
    Ok((evidence, demo_actions))
}

/// Why a demonstration step cannot be shown to `skill`.
fn missing_input(field: &str, step: &DemoStep, skill: &Skill) -> String {
    let spec = &skill.package.meta.observation;
    match (&step.observation, spec.memory()) {
        (
            Observation::Grid {
                door_memory: None, ..
            },
            MemoryInputs::Doors | MemoryInputs::DoorsAndUnseen,
        ) => format!(
            "{field}.door_memory: missing, expected {MEMORY_LEN} values: skill {} reads the door memory",
            skill.name()
        ),
        (Observation::Grid { .. }, MemoryInputs::DoorsAndUnseen) => format!(
            "{field}.unseen_cells: missing, expected {UNSEEN_LEN} values: skill {} reads the door memory and the unseen-cell counts",
            skill.name()
        ),
        _ => format!(
            "{field}.observation: {} values, but skill {} reads {}",
            step.observation.to_values().len(),
            skill.name(),
            spec.layout().describe()
        ),
    }
}

/// Fits a controller for `pool` from `demos`.
pub fn fit_model(pool: &[&Skill], demos: &[&[DemoStep]], opts: &FirlOptions) -> Result<FirlModel> {
    fit_model_with(pool, demos, opts, &mut |_| true)
}

/// [`fit_model`] with a progress callback (return `false` to cancel). The model carries its
/// fit report ([`FitQuality`]) with leave-one-demonstration-out agreement when there are two
/// or more demonstrations; the gate's verdict is left to the caller
/// ([`FitQuality::judge`]), which knows whether the fit is forced. Demonstrations are
/// numbered 1, 2, ... in the report ([`fit_model_for`] takes their ids).
pub fn fit_model_with(
    pool: &[&Skill],
    demos: &[&[DemoStep]],
    opts: &FirlOptions,
    on_epoch: &mut dyn FnMut(&super::fit::EpochProgress) -> bool,
) -> Result<FirlModel> {
    let ids: Vec<u64> = (1..=demos.len() as u64).collect();
    fit_model_for(pool, demos, &ids, opts, on_epoch)
}

/// Held-out refits a fit runs at most: up to this many demonstrations each is left out alone
/// (leave-one-out); beyond it, demonstration `d` is left out with the others of fold
/// `d mod 5`, so a fit costs at most 6 fits over its steps however many demonstrations the
/// task holds (leave-one-out over n made it n + 1: 100 demonstrations took 51× the time of 10).
pub const MAX_HELD_OUT_FOLDS: usize = 5;

/// [`fit_model_with`] naming the demonstrations by `demo_ids` in the report.
pub fn fit_model_for(
    pool: &[&Skill],
    demos: &[&[DemoStep]],
    demo_ids: &[u64],
    opts: &FirlOptions,
    on_epoch: &mut dyn FnMut(&super::fit::EpochProgress) -> bool,
) -> Result<FirlModel> {
    if demos.is_empty() {
        bail!("demonstrations: at least one is needed");
    }
    let (evidence, demo_actions) = pool_evidence(pool, demos, opts)?;
    let matches = evidence.match_table(&demo_actions);
    let mut model = fit_on_table(matches.clone(), demos, opts, on_epoch)?;
    let lengths: Vec<usize> = demos.iter().map(|d| d.len()).collect();
    let rewards: Vec<f32> = demos
        .iter()
        .flat_map(|d| d.iter().map(|s| s.reward))
        .collect();
    let names: Vec<String> = pool.iter().map(|s| s.name().to_string()).collect();
    let chosen = model.greedy_choices(demos);
    let mut quality = quality::report(&ReportInputs {
        evidence: &evidence,
        table: &matches,
        demo_ids,
        demo_lengths: &lengths,
        rewards: &rewards,
        demo_actions: &demo_actions,
        skill_names: &names,
        chosen: &chosen,
    });
    if demos.len() >= 2 {
        let offsets: Vec<usize> = lengths
            .iter()
            .scan(0, |at, &n| {
                let first = *at;
                *at += n;
                Some(first)
            })
            .collect();
        let folds = demos.len().min(MAX_HELD_OUT_FOLDS);
        let mut agreement = vec![None; demos.len()];
        for fold in 0..folds {
            let held = |d: usize| d % folds == fold;
            let rest: Vec<&[DemoStep]> = (0..demos.len())
                .filter(|&d| !held(d))
                .map(|d| demos[d])
                .collect();
            let rows: Vec<usize> = (0..demos.len())
                .filter(|&d| !held(d))
                .flat_map(|d| offsets[d]..offsets[d] + lengths[d])
                .collect();
            let rest_table = matches.select_steps(&rows);
            // The others alone may have nothing to fit on (no reward for L'): the held-out
            // demonstrations then have no figure, and the fit goes on.
            let without = match fit_on_table(rest_table, &rest, opts, on_epoch) {
                Ok(m) => m,
                Err(e) if e.downcast_ref::<FitError>() == Some(&FitError::Cancelled) => {
                    return Err(e);
                }
                Err(_) => continue,
            };
            for d in (0..demos.len()).filter(|&d| held(d)) {
                let picks = without.greedy_choices(&demos[d..=d]);
                let hits = picks
                    .iter()
                    .enumerate()
                    .filter(|&(t, &i)| matches.is_match(offsets[d] + t, i))
                    .count();
                agreement[d] = Some(hits);
            }
        }
        let (mut agree, mut total) = (0usize, 0usize);
        for (d, hits) in agreement.iter().enumerate() {
            if let Some(hits) = *hits {
                quality.demos[d].leave_one_out_agreement =
                    Some(hits as f64 / lengths[d].max(1) as f64);
                (agree, total) = (agree + hits, total + lengths[d]);
            }
        }
        quality.leave_one_out_agreement = (total > 0).then(|| agree as f64 / total as f64);
        quality.overall.leave_one_out_agreement = quality.leave_one_out_agreement;
    }
    model.quality = quality;
    Ok(model)
}

/// The fit proper, from a precomputed match table (refits reuse columns of kept skills).
pub fn fit_on_table(
    matches: MatchTable,
    demos: &[&[DemoStep]],
    opts: &FirlOptions,
    on_epoch: &mut dyn FnMut(&super::fit::EpochProgress) -> bool,
) -> Result<FirlModel> {
    let steps = demos.iter().flat_map(|d| d.iter());
    let rewards: Vec<f32> = steps.clone().map(|s| s.reward).collect();
    let lengths: Vec<usize> = demos.iter().map(|d| d.len()).collect();
    let minimal_len = demos[0].first().map_or(0, |s| s.minimal_obs.len());
    if matches!(
        opts.input,
        InputChoice::Named { .. } | InputChoice::Automatic { .. }
    ) {
        for (d, demo) in demos.iter().enumerate() {
            if let Some(t) = demo
                .iter()
                .position(|s| s.features.len() != FEATURE_NAMES.len())
            {
                bail!(
                    "demonstrations[{d}].steps[{t}].features: {} values, but the controller reads the named features {FEATURE_NAMES:?}",
                    demo[t].features.len()
                );
            }
        }
    }
    let (input, selection) = match &opts.input {
        InputChoice::Minimal => (ControllerInput::Minimal { len: minimal_len }, None),
        InputChoice::Full => {
            let len = demos[0].first().map_or(OBS_LEN, |s| match &s.observation {
                Observation::Grid { .. } => OBS_LEN,
                Observation::Vector(v) => v.len(),
            });
            (ControllerInput::Full { len }, None)
        }
        InputChoice::Named { names } => {
            let indices = names
                .iter()
                .map(|n| {
                    FEATURE_NAMES.iter().position(|f| f == n).with_context(|| {
                        format!("input.names: unknown feature {n:?}; known: {FEATURE_NAMES:?}")
                    })
                })
                .collect::<Result<Vec<_>>>()?;
            (features_input(indices, demos), None)
        }
        InputChoice::Automatic { max_features } => {
            let features: Vec<Vec<f32>> = steps.clone().map(|s| s.features.clone()).collect();
            let names: Vec<String> = FEATURE_NAMES.iter().map(|s| s.to_string()).collect();
            let decisive = decisive_steps(&rewards, &lengths);
            let sel = select_features(&features, &names, &matches, &decisive, *max_features);
            if sel.indices.is_empty() {
                bail!(
                    "input: automatic selection found no informative feature in the demonstrations"
                );
            }
            (features_input(sel.indices.clone(), demos), Some(sel))
        }
    };
    let mut inputs = Vec::with_capacity(matches.steps * input.len());
    for (d, demo) in demos.iter().enumerate() {
        for (t, s) in demo.iter().enumerate() {
            let before = inputs.len();
            input.row(&s.observation, &s.minimal_obs, &s.features, &mut inputs);
            if inputs.len() - before != input.len() {
                bail!("demonstrations[{d}].steps[{t}]: controller input has the wrong length");
            }
        }
    }
    let mut step_weights = Vec::with_capacity(rewards.len());
    for demo in demos {
        let r: Vec<f32> = demo.iter().map(|s| s.reward).collect();
        step_weights.extend(opts.weighting.weights(&r).map_err(anyhow::Error::msg)?);
    }
    let coverage = matches.coverage();
    let data = FitData {
        inputs,
        input_len: input.len(),
        matches,
        step_weights,
        rewards,
    };
    let (controller, config, report) = fit_controller(&data, &opts.fit, on_epoch)?;
    Ok(FirlModel {
        frozen: FrozenController::new(&config, &controller),
        controller,
        config,
        input,
        selection,
        report,
        coverage,
        quality: FitQuality::default(),
    })
}

fn features_input(indices: Vec<usize>, demos: &[&[DemoStep]]) -> ControllerInput {
    let scale = indices
        .iter()
        .map(|&i| {
            let max = demos
                .iter()
                .flat_map(|d| d.iter())
                .map(|s| s.features[i].abs())
                .fold(0.0f32, f32::max);
            if max > 0.0 { max } else { 1.0 }
        })
        .collect();
    ControllerInput::Features {
        names: indices
            .iter()
            .map(|&i| FEATURE_NAMES[i].to_string())
            .collect(),
        indices,
        scale,
    }
}

impl FirlModel {
    /// Rebuilds a stored controller (no fit report: it was fitted elsewhere).
    pub fn from_parts(
        config: ControllerConfig,
        layers: &[crate::policy::LayerWeights],
        input: ControllerInput,
    ) -> Result<FirlModel, String> {
        let controller = config.init_with(layers, &Device::flex())?;
        Ok(FirlModel {
            frozen: FrozenController::new(&config, &controller),
            controller,
            config,
            input,
            selection: None,
            report: FitReport::default(),
            coverage: 0.0,
            quality: FitQuality::default(),
        })
    }

    /// The greedy skill the controller picks on every step of `demos` (concatenated).
    pub fn greedy_choices(&self, demos: &[&[DemoStep]]) -> Vec<usize> {
        let mut rows = Vec::new();
        let mut steps = 0;
        for s in demos.iter().flat_map(|d| d.iter()) {
            self.input
                .row(&s.observation, &s.minimal_obs, &s.features, &mut rows);
            steps += 1;
        }
        let w = self.weights(&rows, steps);
        w.chunks_exact(self.skills().max(1)).map(argmax).collect()
    }

    /// Skill weights `w` for a batch of input rows.
    pub fn weights(&self, rows: &[f32], batch: usize) -> Vec<f32> {
        self.frozen.weights(rows, batch)
    }

    pub fn skills(&self) -> usize {
        self.config.skills
    }
}

/// FIRL acting in the world: controller picks a skill, the skill picks the action.
pub struct FirlAgent<'a> {
    pub pool: Vec<&'a Skill>,
    pub model: &'a FirlModel,
    pub selection: Selection,
    rng: ChaCha8Rng,
    /// How often each skill was chosen (diagnostics).
    pub chosen: Vec<u64>,
}

impl<'a> FirlAgent<'a> {
    pub fn new(
        pool: Vec<&'a Skill>,
        model: &'a FirlModel,
        selection: Selection,
        seed: u64,
    ) -> Self {
        assert_eq!(
            pool.len(),
            model.skills(),
            "pool and controller sizes agree"
        );
        let chosen = vec![0; pool.len()];
        FirlAgent {
            pool,
            model,
            selection,
            rng: ChaCha8Rng::seed_from_u64(seed),
            chosen,
        }
    }
}

impl Agent for FirlAgent<'_> {
    fn act(&mut self, episodes: &[&Episode]) -> Vec<Action> {
        let mut rows = Vec::with_capacity(episodes.len() * self.model.input.len());
        for e in episodes {
            let features = match self.model.input {
                ControllerInput::Features { .. } => e.features(),
                _ => Vec::new(),
            };
            let obs = match self.model.input {
                ControllerInput::Full { .. } => Observation::image(e.observe()),
                // The row ignores the observation; skip rendering it.
                _ => Observation::Vector(Vec::new()),
            };
            self.model
                .input
                .row(&obs, &e.minimal_obs(), &features, &mut rows);
        }
        let w = self.model.weights(&rows, episodes.len());
        let k = self.pool.len();
        let choice: Vec<usize> = (0..episodes.len())
            .map(|b| self.selection.choose(&w[b * k..(b + 1) * k], &mut self.rng))
            .collect();
        let mut actions = vec![Action::Done; episodes.len()];
        for (skill_index, skill) in self.pool.iter().enumerate() {
            let members: Vec<usize> = (0..episodes.len())
                .filter(|&b| choice[b] == skill_index)
                .collect();
            if members.is_empty() {
                continue;
            }
            self.chosen[skill_index] += members.len() as u64;
            let batch: Vec<&Episode> = members.iter().map(|&b| episodes[b]).collect();
            for (&b, a) in members.iter().zip(skill.act_episodes(&batch)) {
                actions[b] = a;
            }
        }
        actions
    }
}
