//! A fitted FIRL model (controller + how it reads the world) and the agent that runs it over
//! a pool of frozen skills.

use super::controller::{Controller, ControllerConfig, Selection};
use super::fit::{FitConfig, FitData, FitReport, fit_controller};
use super::loss::StepWeighting;
use super::matching::{ActionMatch, MatchTable, SkillAction};
use super::select::{FeatureSelection, decisive_steps, select_features};
use crate::demo::DemoStep;
use crate::env::memory::{MEMORY_LEN, MemoryInputs, UNSEEN_LEN};
use crate::env::task::FEATURE_NAMES;
use crate::env::vec_env::scale_obs;
use crate::env::{Action, Episode, OBS_LEN};
use crate::learn::eval::Agent;
use crate::policy::Skill;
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
    Full,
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
            ControllerInput::Full => OBS_LEN,
            ControllerInput::Features { indices, .. } => indices.len(),
        }
    }

    pub fn is_empty(&self) -> bool {
        self.len() == 0
    }

    /// The input row from a step's observation, minimal observation and features.
    pub fn row(&self, obs: &[u8], minimal: &[f32], features: &[f32], out: &mut Vec<f32>) {
        match self {
            ControllerInput::Minimal { .. } => out.extend_from_slice(minimal),
            ControllerInput::Full => {
                let start = out.len();
                out.resize(start + OBS_LEN, 0.0);
                scale_obs(obs, &mut out[start..]);
            }
            ControllerInput::Features { indices, scale, .. } => {
                out.extend(indices.iter().zip(scale).map(|(&i, s)| features[i] / s))
            }
        }
    }
}

#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default)]
pub struct FirlOptions {
    pub input: InputChoice,
    pub weighting: StepWeighting,
    pub action_match: ActionMatch,
    pub fit: FitConfig,
}

impl Default for FirlOptions {
    fn default() -> Self {
        FirlOptions {
            input: InputChoice::Minimal,
            weighting: StepWeighting::Reward,
            action_match: ActionMatch::Discrete,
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
    device: Device,
}

/// The match table of one pool on some demonstrations: each skill is queried once, in one
/// batch, on every demonstration step.
pub fn match_table(
    pool: &[&Skill],
    demos: &[&[DemoStep]],
    rule: ActionMatch,
) -> Result<MatchTable> {
    let mut obs = Vec::new();
    let mut demo_actions = Vec::new();
    for (d, demo) in demos.iter().enumerate() {
        for (t, step) in demo.iter().enumerate() {
            let raw: [u8; OBS_LEN] = step.obs.as_slice().try_into().with_context(|| {
                format!(
                    "demonstrations[{d}].steps[{t}].obs has {} values, expected {OBS_LEN}",
                    step.obs.len()
                )
            })?;
            obs.push(raw);
            demo_actions.push(SkillAction::Discrete(usize::from(step.action)));
        }
    }
    // The raw values each kind of skill reads after the image, on every step.
    let memory_of = |kind: MemoryInputs, skill: &Skill| -> Result<Vec<i32>> {
        let mut memory = Vec::with_capacity(obs.len() * kind.len());
        for (d, demo) in demos.iter().enumerate() {
            for (t, step) in demo.iter().enumerate() {
                let values = step.memory_for(kind).with_context(|| match kind {
                    MemoryInputs::DoorsAndUnseen => format!(
                        "demonstrations[{d}].steps[{t}]: door_memory has {} values and unseen_cells {}, expected {MEMORY_LEN} and {UNSEEN_LEN}: skill {} reads both",
                        step.door_memory.len(),
                        step.unseen_cells.len(),
                        skill.name()
                    ),
                    _ => format!(
                        "demonstrations[{d}].steps[{t}].door_memory has {} values, expected {MEMORY_LEN}: skill {} reads the door memory",
                        step.door_memory.len(),
                        skill.name()
                    ),
                })?;
                memory.extend(values);
            }
        }
        Ok(memory)
    };
    // Built once per kind of skill in the pool, not once per skill.
    let mut memories: Vec<(MemoryInputs, Vec<i32>)> = Vec::new();
    let mut columns: Vec<Vec<SkillAction>> = Vec::with_capacity(pool.len());
    for skill in pool {
        let kind = skill.package.meta.observation.memory();
        if !memories.iter().any(|(k, _)| *k == kind) {
            memories.push((kind, memory_of(kind, skill)?));
        }
        let (_, memory) = memories
            .iter()
            .find(|(k, _)| *k == kind)
            .expect("just built");
        columns.push(
            skill
                .act_raw(&obs, memory)
                .into_iter()
                .map(|a| SkillAction::Discrete(a as usize))
                .collect(),
        );
    }
    Ok(MatchTable::build(rule, &columns, &demo_actions))
}

/// Fits a controller for `pool` from `demos`.
pub fn fit_model(pool: &[&Skill], demos: &[&[DemoStep]], opts: &FirlOptions) -> Result<FirlModel> {
    fit_model_with(pool, demos, opts, &mut |_| true)
}

/// [`fit_model`] with a progress callback (return `false` to cancel).
pub fn fit_model_with(
    pool: &[&Skill],
    demos: &[&[DemoStep]],
    opts: &FirlOptions,
    on_epoch: &mut dyn FnMut(&super::fit::EpochProgress) -> bool,
) -> Result<FirlModel> {
    if demos.is_empty() {
        bail!("demonstrations: at least one is needed");
    }
    let matches = match_table(pool, demos, opts.action_match)?;
    fit_on_table(matches, demos, opts, on_epoch)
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
    let (input, selection) = match &opts.input {
        InputChoice::Minimal => (ControllerInput::Minimal { len: minimal_len }, None),
        InputChoice::Full => (ControllerInput::Full, None),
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
            input.row(&s.obs, &s.minimal_obs, &s.features, &mut inputs);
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
    let (controller, config, report) =
        fit_controller(&data, &opts.fit, on_epoch).map_err(anyhow::Error::msg)?;
    Ok(FirlModel {
        controller,
        config,
        input,
        selection,
        report,
        coverage,
        device: Device::flex(),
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
        let device = Device::flex();
        let controller = config.init_with(layers, &device)?;
        Ok(FirlModel {
            controller,
            config,
            input,
            selection: None,
            report: FitReport::default(),
            coverage: 0.0,
            device,
        })
    }

    /// Skill weights `w` for a batch of input rows.
    pub fn weights(&self, rows: &[f32], batch: usize) -> Vec<f32> {
        self.controller.weights(rows, batch, &self.device)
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
        let obs: Vec<[u8; OBS_LEN]> = episodes.iter().map(|e| e.observe()).collect();
        let mut rows = Vec::with_capacity(episodes.len() * self.model.input.len());
        for (e, o) in episodes.iter().zip(&obs) {
            let features = match self.model.input {
                ControllerInput::Features { .. } => e.features(),
                _ => Vec::new(),
            };
            self.model
                .input
                .row(o, &e.minimal_obs(), &features, &mut rows);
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
