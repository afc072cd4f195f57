//! Stable-Baselines3 policies as they are: the deterministic actor read out of
//! `model.policy.state_dict()` (saved as safetensors with SB3's own tensor names).
//!
//! | algorithm | actor tensors | action |
//! |---|---|---|
//! | PPO, A2C (`ActorCriticPolicy`) | `mlp_extractor.policy_net.<i>`, then `action_net` | argmax (Discrete), the mean clipped to the bounds (Box) |
//! | SAC | `actor.latent_pi.<i>`, then `actor.mu` | `tanh`, rescaled to the bounds |
//! | TD3 | `actor.mu.<i>` (its final `Tanh` has no tensors) | rescaled to the bounds |
//! | DQN | `q_net.q_net.<i>` | argmax |
//!
//! Everything else (critics, value heads, target networks, `log_std`) is not part of the
//! deterministic action and is ignored. The prefix before these names may be anything
//! common (e.g. `policy.`), so a state dict saved from `model.policy` or from the whole
//! model both read. Observations reach the network raw: SB3 does not normalise flat Box
//! observations (`preprocess_obs` only casts them to float).

use super::mlp::{Activation, LayerWeights};
use super::skill::linear_layer;
use anyhow::{Context, Result, bail, ensure};
use safetensors::SafeTensors;

/// Which SB3 policy a state dict holds.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Sb3Policy {
    /// PPO or A2C `MlpPolicy` (`ActorCriticPolicy`).
    ActorCritic,
    Sac,
    Td3,
    Dqn,
}

impl Sb3Policy {
    /// SB3's default activation for the policy's hidden layers.
    pub fn default_activation(self) -> Activation {
        match self {
            Sb3Policy::ActorCritic => Activation::Tanh,
            Sb3Policy::Sac | Sb3Policy::Td3 | Sb3Policy::Dqn => Activation::Relu,
        }
    }

    pub fn name(self) -> &'static str {
        match self {
            Sb3Policy::ActorCritic => "PPO/A2C",
            Sb3Policy::Sac => "SAC",
            Sb3Policy::Td3 => "TD3",
            Sb3Policy::Dqn => "DQN",
        }
    }

    /// Whether the actor's output goes through `tanh` before being rescaled to the bounds.
    pub fn squashes(self) -> bool {
        matches!(self, Sb3Policy::Sac | Sb3Policy::Td3)
    }
}

/// The actor's layers (PyTorch layout) and which policy they came from.
pub fn weights_from_sb3(bytes: &[u8]) -> Result<(Vec<LayerWeights>, Sb3Policy)> {
    let st = SafeTensors::deserialize(bytes).context("weights are not valid safetensors")?;
    let names = st.names();
    let find = |stem: &str| -> Option<String> {
        names
            .iter()
            .find_map(|n| n.find(stem).map(|at| n[..at].to_string()))
            .filter(|prefix| names.iter().any(|n| **n == format!("{prefix}{stem}")))
    };
    // (policy, prefix of the numbered hidden layers, the output layer if separate)
    let (policy, hidden, head) = if let Some(p) = find("action_net.weight") {
        (
            Sb3Policy::ActorCritic,
            format!("{p}mlp_extractor.policy_net."),
            Some(format!("{p}action_net")),
        )
    } else if let Some(p) = find("actor.mu.weight") {
        (
            Sb3Policy::Sac,
            format!("{p}actor.latent_pi."),
            Some(format!("{p}actor.mu")),
        )
    } else if let Some(p) = find("actor.mu.0.weight") {
        (Sb3Policy::Td3, format!("{p}actor.mu."), None)
    } else if let Some(p) = find("q_net.q_net.0.weight") {
        // `q_net_target.q_net.*` does not contain this stem: the live network is read.
        (Sb3Policy::Dqn, format!("{p}q_net.q_net."), None)
    } else {
        bail!(
            "no Stable-Baselines3 actor found: expected action_net.weight (PPO/A2C), actor.mu.weight (SAC), actor.mu.0.weight (TD3) or q_net.q_net.0.weight (DQN)"
        );
    };
    let mut indices: Vec<usize> = names
        .iter()
        .filter_map(|n| n.strip_prefix(hidden.as_str())?.strip_suffix(".weight"))
        .map(|i| {
            i.parse::<usize>()
                .with_context(|| format!("tensor {hidden}{i}.weight: expected a layer index"))
        })
        .collect::<Result<_>>()?;
    indices.sort_unstable();
    let mut layers: Vec<LayerWeights> = indices
        .iter()
        .map(|i| {
            linear_layer(
                &st,
                &format!("{hidden}{i}.weight"),
                &format!("{hidden}{i}.bias"),
            )
        })
        .collect::<Result<_>>()?;
    if let Some(head) = head {
        layers.push(linear_layer(
            &st,
            &format!("{head}.weight"),
            &format!("{head}.bias"),
        )?);
    }
    ensure!(
        !layers.is_empty(),
        "the {} actor has no layers",
        policy.name()
    );
    for pair in layers.windows(2) {
        ensure!(
            pair[0].outputs == pair[1].inputs,
            "{} actor: a layer gives {} values but the next takes {}",
            policy.name(),
            pair[0].outputs,
            pair[1].inputs
        );
    }
    Ok((layers, policy))
}
