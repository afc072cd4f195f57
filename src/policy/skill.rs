//! Skill packages: a frozen policy network stored as a folder of
//! `skill.json` (metadata), `network.json` (the `MlpConfig`) and `weights.safetensors`
//! (full-precision f32 in PyTorch's `[out, in]` layout, checksummed with SHA-256).

pub use super::action::{ActionSpec, SkillAction};
use super::frozen::FrozenMlp;
use super::mlp::{LayerWeights, Mlp, MlpConfig, argmax};
pub use super::observation::{InputLayout, Observation, ObservationKind, ObservationSpec};
use crate::env::{Action, Episode};
use anyhow::{Context, Result, bail, ensure};
use burn::prelude::Device;
use safetensors::{Dtype, SafeTensors, tensor::TensorView};
use serde::{Deserialize, Serialize};
use sha2::{Digest, Sha256};
use std::collections::HashMap;
use std::path::Path;

pub const SKILL_FORMAT: &str = "firl-skill";
pub const SKILL_VERSION: u32 = 1;
const META_FILE: &str = "skill.json";
const NETWORK_FILE: &str = "network.json";
const WEIGHTS_FILE: &str = "weights.safetensors";

#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct TrainingInfo {
    pub algorithm: String,
    pub task: crate::env::TaskSpec,
    /// Training stages: `(first env step, task)`.
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub curriculum: Vec<(u64, crate::env::TaskSpec)>,
    pub env_steps: u64,
    /// Env steps at which the stored weights were taken (best periodic evaluation).
    #[serde(default)]
    pub selected_at_env_steps: u64,
    pub seed: u64,
    pub wall_seconds: f64,
    pub hyperparameters: serde_json::Value,
    /// Training continued from another skill package instead of fresh weights.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub init: Option<InitFrom>,
}

/// The package a training run continued from, and the training behind it.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct InitFrom {
    pub name: String,
    pub weights_sha256: String,
    /// Env steps and wall time of all training behind the starting weights (its own run and
    /// whatever that one continued from).
    pub env_steps: u64,
    pub wall_seconds: f64,
}

impl TrainingInfo {
    /// Env steps and wall time of this run plus all runs it continued from.
    pub fn total_env_steps(&self) -> (u64, f64) {
        let (steps, secs) = self
            .init
            .as_ref()
            .map_or((0, 0.0), |i| (i.env_steps, i.wall_seconds));
        (steps + self.env_steps, secs + self.wall_seconds)
    }
}

#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct EvalInfo {
    pub task: crate::env::TaskSpec,
    pub episodes: usize,
    pub seed: u64,
    pub success_rate: f64,
    pub mean_return: f64,
    pub mean_length: f64,
}

#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct SkillMeta {
    pub format: String,
    pub version: u32,
    pub name: String,
    #[serde(default)]
    pub description: String,
    pub observation: ObservationSpec,
    pub action: ActionSpec,
    /// SHA-256 of `weights.safetensors`, hex.
    pub weights_sha256: String,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub training: Option<TrainingInfo>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub eval: Option<EvalInfo>,
}

/// A skill package in memory: metadata, network config and weights (PyTorch layout).
#[derive(Clone, Debug, PartialEq)]
pub struct SkillPackage {
    pub meta: SkillMeta,
    pub network: MlpConfig,
    pub weights: Vec<LayerWeights>,
}

pub fn sha256_hex(bytes: &[u8]) -> String {
    hex::encode(Sha256::digest(bytes))
}

/// Serialises weights as safetensors named `layers.{k}.weight` / `layers.{k}.bias`.
pub fn weights_to_safetensors(weights: &[LayerWeights]) -> Vec<u8> {
    let bytes: Vec<(String, Vec<usize>, Vec<u8>)> = weights
        .iter()
        .enumerate()
        .flat_map(|(k, l)| {
            let enc = |v: &[f32]| v.iter().flat_map(|x| x.to_le_bytes()).collect::<Vec<u8>>();
            [
                (
                    format!("layers.{k}.weight"),
                    vec![l.outputs, l.inputs],
                    enc(&l.weight),
                ),
                (format!("layers.{k}.bias"), vec![l.outputs], enc(&l.bias)),
            ]
        })
        .collect();
    let views: Vec<(String, TensorView<'_>)> = bytes
        .iter()
        .map(|(name, shape, data)| {
            (
                name.clone(),
                TensorView::new(Dtype::F32, shape.clone(), data).expect("consistent tensor view"),
            )
        })
        .collect();
    let info = HashMap::from([("layout".to_string(), "pytorch-linear-out-in".to_string())]);
    safetensors::serialize(views, Some(info)).expect("serialising in-memory tensors")
}

fn f32s(view: &TensorView<'_>, name: &str) -> Result<Vec<f32>> {
    ensure!(
        view.dtype() == Dtype::F32,
        "tensor {name}: dtype {:?}, expected F32",
        view.dtype()
    );
    let values: Vec<f32> = view
        .data()
        .chunks_exact(4)
        .map(|b| f32::from_le_bytes([b[0], b[1], b[2], b[3]]))
        .collect();
    if let Some(i) = super::first_out_of_range(&values, super::MAX_ABS_VALUE) {
        anyhow::bail!(
            "tensor {name}[{i}]: {} is not finite or beyond ±1e9",
            values[i]
        );
    }
    Ok(values)
}

/// One `Linear` layer from its weight (`[out, in]`) and bias (`[out]`) tensors.
pub(crate) fn linear_layer(st: &SafeTensors<'_>, wname: &str, bname: &str) -> Result<LayerWeights> {
    let w = st
        .tensor(wname)
        .with_context(|| format!("missing tensor {wname}"))?;
    let b = st
        .tensor(bname)
        .with_context(|| format!("missing tensor {bname}"))?;
    ensure!(
        w.shape().len() == 2,
        "tensor {wname} must be 2-D, is {:?}",
        w.shape()
    );
    let (outputs, inputs) = (w.shape()[0], w.shape()[1]);
    ensure!(
        b.shape() == [outputs],
        "tensor {bname} shape {:?}, expected [{outputs}]",
        b.shape()
    );
    Ok(LayerWeights {
        inputs,
        outputs,
        weight: f32s(&w, wname)?,
        bias: f32s(&b, bname)?,
    })
}

/// Reads weights written by [`weights_to_safetensors`].
pub fn weights_from_safetensors(bytes: &[u8]) -> Result<Vec<LayerWeights>> {
    let st = SafeTensors::deserialize(bytes).context("weights are not valid safetensors")?;
    let mut layers = Vec::new();
    while st
        .tensor(&format!("layers.{}.weight", layers.len()))
        .is_ok()
    {
        let k = layers.len();
        layers.push(linear_layer(
            &st,
            &format!("layers.{k}.weight"),
            &format!("layers.{k}.bias"),
        )?);
    }
    ensure!(!layers.is_empty(), "no tensor named layers.0.weight");
    ensure!(
        st.len() == 2 * layers.len(),
        "unexpected extra tensors in weights"
    );
    Ok(layers)
}

impl SkillPackage {
    /// Whether it can play the grid world: it reads a MiniGrid image (with or without the
    /// records) and picks one of MiniGrid's actions.
    pub fn acts_in_grid_world(&self) -> bool {
        self.meta.observation.kind != super::observation::ObservationKind::Box
            && matches!(self.meta.action, super::action::ActionSpec::Discrete { n } if n <= Action::COUNT)
    }

    /// Checks that metadata, config and weights agree.
    pub fn validate(&self) -> Result<()> {
        ensure!(
            self.meta.format == SKILL_FORMAT,
            "format is {:?}, expected {SKILL_FORMAT:?}",
            self.meta.format
        );
        ensure!(
            self.meta.version <= SKILL_VERSION,
            "skill version {} is newer than supported",
            self.meta.version
        );
        self.network
            .validate()
            .map_err(anyhow::Error::msg)
            .context("network")?;
        let sizes = &self.network.sizes;
        let obs = &self.meta.observation;
        obs.validate()
            .map_err(|e| anyhow::anyhow!("observation.{e}"))?;
        ensure!(
            sizes[0] == obs.len(),
            "network input {} does not match observation size {}",
            sizes[0],
            obs.len()
        );
        self.meta
            .action
            .validate()
            .map_err(|e| anyhow::anyhow!("action.{e}"))?;
        ensure!(
            sizes[sizes.len() - 1] == self.meta.action.output_len(),
            "network output {} does not match action size {}",
            sizes[sizes.len() - 1],
            self.meta.action.output_len()
        );
        self.network
            .check_weights(&self.weights)
            .map_err(anyhow::Error::msg)
            .context("weights")?;
        Ok(())
    }

    pub fn save(&self, dir: &Path) -> Result<()> {
        std::fs::create_dir_all(dir).with_context(|| format!("creating {}", dir.display()))?;
        let weights = weights_to_safetensors(&self.weights);
        let mut meta = self.meta.clone();
        meta.weights_sha256 = sha256_hex(&weights);
        std::fs::write(dir.join(WEIGHTS_FILE), &weights)?;
        std::fs::write(
            dir.join(NETWORK_FILE),
            serde_json::to_string_pretty(&self.network)? + "\n",
        )?;
        std::fs::write(
            dir.join(META_FILE),
            serde_json::to_string_pretty(&meta)? + "\n",
        )?;
        Ok(())
    }

    pub fn load(dir: &Path) -> Result<SkillPackage> {
        let read = |f: &str| {
            std::fs::read(dir.join(f)).with_context(|| format!("reading {}", dir.join(f).display()))
        };
        SkillPackage::from_files(
            &read(META_FILE)?,
            &read(NETWORK_FILE)?,
            &read(WEIGHTS_FILE)?,
        )
        .map_err(|e| anyhow::anyhow!("skill package {}: {e:#}", dir.display()))
    }

    /// A package from the contents of its three files (checksum verified).
    pub fn from_files(meta: &[u8], network: &[u8], bytes: &[u8]) -> Result<SkillPackage> {
        let meta: SkillMeta = serde_json::from_slice(meta).context("parsing skill.json")?;
        let network: MlpConfig = serde_json::from_slice(network).context("parsing network.json")?;
        let actual = sha256_hex(bytes);
        if actual != meta.weights_sha256 {
            bail!(
                "checksum mismatch: skill.json says {}, weights are {actual}",
                meta.weights_sha256
            );
        }
        let package = SkillPackage {
            meta,
            network,
            weights: weights_from_safetensors(bytes)?,
        };
        package.validate()?;
        Ok(package)
    }
}

/// A loaded skill ready for inference on the CPU (its network frozen: [`FrozenMlp`]).
pub struct Skill {
    pub package: SkillPackage,
    net: FrozenMlp,
}

impl Skill {
    pub fn new(package: SkillPackage) -> Result<Skill> {
        let net = FrozenMlp::new(&package.network, &package.weights).map_err(anyhow::Error::msg)?;
        Ok(Skill { package, net })
    }

    /// A skill from a freshly trained burn network.
    pub fn from_net(package_meta: SkillMeta, network: MlpConfig, net: Mlp) -> Skill {
        let weights = net.export();
        let frozen = FrozenMlp::new(&network, &weights).expect("a trained network fits its config");
        Skill {
            package: SkillPackage {
                meta: package_meta,
                network,
                weights,
            },
            net: frozen,
        }
    }

    pub fn name(&self) -> &str {
        &self.package.meta.name
    }

    /// Raw outputs for a batch of already scaled observations (row-major).
    pub fn forward(&self, scaled: &[f32], batch: usize) -> Vec<f32> {
        self.net.forward(scaled, batch)
    }

    /// Whether the skill reads the door memory as well as the image.
    pub fn reads_door_memory(&self) -> bool {
        self.package.meta.observation.reads_door_memory()
    }

    /// Greedy actions for live episodes, from whatever the skill's observation spec reads.
    pub fn act_episodes(&self, episodes: &[&Episode]) -> Vec<Action> {
        let scaled = scaled_rows(&self.package.meta.observation, episodes);
        greedy(&self.forward(&scaled, episodes.len()), episodes.len())
    }

    /// The skill's actions for a batch of decoded observations (each encoded by the skill's
    /// spec: its declared normalisation), in one forward pass. The observations must have
    /// been decoded by a layout that fits the spec ([`InputLayout::fits`]).
    pub fn act(&self, observations: &[&Observation]) -> Vec<SkillAction> {
        self.actions_from_outputs(&self.outputs(observations))
    }

    /// The network's raw outputs (logits, or the mean before clipping or squashing) for a
    /// batch of decoded observations, row-major, `action.output_len()` values a row.
    pub fn outputs(&self, observations: &[&Observation]) -> Vec<f32> {
        if observations.is_empty() {
            return Vec::new();
        }
        let spec = &self.package.meta.observation;
        let len = spec.len();
        let mut rows = vec![0f32; observations.len() * len];
        for (obs, row) in observations.iter().zip(rows.chunks_exact_mut(len)) {
            spec.encode(obs, row);
        }
        self.forward(&rows, observations.len())
    }

    /// The actions of rows of raw outputs ([`Skill::outputs`]).
    pub fn actions_from_outputs(&self, outputs: &[f32]) -> Vec<SkillAction> {
        let action = &self.package.meta.action;
        outputs
            .chunks_exact(action.output_len())
            .map(|row| action.action(row))
            .collect()
    }

    /// The skill's actions for `batch` already encoded input rows.
    pub fn act_encoded(&self, rows: &[f32], batch: usize) -> Vec<SkillAction> {
        if batch == 0 {
            return Vec::new();
        }
        self.actions_from_outputs(&self.forward(rows, batch))
    }
}

/// Greedy actions of a discrete policy net reading `spec` for live episodes.
pub fn greedy_on_episodes(
    net: &Mlp,
    device: &Device,
    spec: &ObservationSpec,
    episodes: &[&Episode],
) -> Vec<Action> {
    greedy_from_scaled(net, device, &scaled_rows(spec, episodes), episodes.len())
}

/// The scaled input rows of live episodes as `spec` reads them.
fn scaled_rows(spec: &ObservationSpec, episodes: &[&Episode]) -> Vec<f32> {
    let len = spec.len();
    let mut scaled = vec![0.0; episodes.len() * len];
    for (ep, row) in episodes.iter().zip(scaled.chunks_exact_mut(len)) {
        spec.write_scaled(ep, row);
    }
    scaled
}

/// Greedy actions of a discrete policy net for `batch` scaled input rows (ties to the lowest
/// index).
pub fn greedy_from_scaled(net: &Mlp, device: &Device, scaled: &[f32], batch: usize) -> Vec<Action> {
    if batch == 0 {
        return Vec::new();
    }
    greedy(&net.forward_rows(scaled, batch, device), batch)
}

/// Greedy actions from `batch` rows of logits (ties to the lowest index).
fn greedy(outputs: &[f32], batch: usize) -> Vec<Action> {
    if batch == 0 {
        return Vec::new();
    }
    outputs
        .chunks(outputs.len() / batch)
        .map(|logits| Action::from_index(argmax(logits)).unwrap_or(Action::Done))
        .collect()
}

/// Reads the safetensors of a PyTorch `nn.Sequential` of `Linear` + activation modules:
/// tensors `<prefix><i>.weight` (`[out, in]`, PyTorch's layout, kept as is) and
/// `<prefix><i>.bias`, ordered by the module index `i` (activations have no tensors, so
/// indices skip). One common prefix such as `policy_net.` or none is accepted; f32 only.
pub fn weights_from_torch_sequential(bytes: &[u8]) -> Result<Vec<LayerWeights>> {
    let st = SafeTensors::deserialize(bytes).context("weights are not valid safetensors")?;
    let mut found: Vec<(String, usize)> = Vec::new();
    for name in st.names() {
        let Some(stem) = name.strip_suffix(".weight") else {
            continue;
        };
        let (prefix, index) = match stem.rfind('.') {
            Some(dot) => (&stem[..=dot], &stem[dot + 1..]),
            None => ("", stem),
        };
        let index: usize = index
            .parse()
            .with_context(|| format!("tensor {name}: expected <prefix><index>.weight"))?;
        found.push((prefix.to_string(), index));
    }
    ensure!(
        !found.is_empty(),
        "no tensor named <index>.weight in the weights"
    );
    let prefix = found[0].0.clone();
    ensure!(
        found.iter().all(|(p, _)| *p == prefix),
        "tensors have different prefixes ({:?}); expected one nn.Sequential",
        found
            .iter()
            .map(|(p, _)| p.as_str())
            .collect::<std::collections::BTreeSet<_>>()
    );
    found.sort_by_key(|(_, i)| *i);
    let mut layers = Vec::with_capacity(found.len());
    for (_, i) in &found {
        let wname = format!("{prefix}{i}.weight");
        let layer = linear_layer(&st, &wname, &format!("{prefix}{i}.bias"))?;
        if let Some(prev) = layers.last().map(|l: &LayerWeights| l.outputs) {
            ensure!(
                prev == layer.inputs,
                "tensor {wname} takes {} inputs but the previous layer gives {prev}",
                layer.inputs
            );
        }
        layers.push(layer);
    }
    ensure!(
        st.len() == 2 * layers.len(),
        "unexpected extra tensors in weights"
    );
    Ok(layers)
}
