"""Skill specs and weights: what a SkillManifest says a skill reads and does, and the
safetensors bytes of its network from numpy arrays, a torch nn.Sequential or a
Stable-Baselines3 model (torch and SB3 are imported only by the helpers that need them)."""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np
import numpy.typing as npt

from .errors import InvalidArgument, InvalidArgumentType
from .v1_stubs import pb

# Observation kinds the service knows, with the length of their raw input.
MINIGRID_KINDS = {
    "minigrid-egocentric": 147,
    "minigrid-egocentric+door-memory": 171,
    "minigrid-egocentric+door-memory+unseen-cells": 175,
}


def box(
    shape: Sequence[int],
    scale: Sequence[float] = (),
    offset: Sequence[float] = (),
    clip: float = 0.0,
) -> pb.ObservationSpec:
    """A `box` observation: any finite float vector of `shape`, each value k normalised by
    the skill as (x_k - offset[k % len]) / scale[k % len] (empty: no normalisation), then
    clamped to [-clip, clip] (0: not clamped), in float32."""
    if not shape or any(int(d) <= 0 for d in shape):
        raise InvalidArgument(f"shape: every dimension must be positive, got {list(shape)}")
    return pb.ObservationSpec(
        kind="box",
        shape=[int(d) for d in shape],
        scale=list(scale),
        offset=list(offset),
        clip=float(clip),
    )


# The largest clamp bound the service takes; VecNormalize's clip_obs beyond it (or infinite)
# clamps nothing a float32 network could tell apart, so it is sent as no bound.
MAX_CLIP = 1e9


def find_vec_normalize(env: Any) -> Any | None:
    """The VecNormalize in a chain of SB3 VecEnv wrappers (`env`, `env.venv`, ...), found by
    its attributes (obs_rms, clip_obs, norm_obs, epsilon; SB3 need not be importable), or
    None."""
    seen = 0
    while env is not None and seen < 64:
        if all(hasattr(env, a) for a in ("obs_rms", "clip_obs", "norm_obs", "epsilon")):
            return env
        env = getattr(env, "venv", None)
        seen += 1
    return None


def vec_normalize_spec(vec_normalize: Any) -> pb.ObservationSpec:
    """The `box` spec of a Stable-Baselines3 `VecNormalize`'s observation statistics, so the
    service feeds a skill what `vec_normalize.normalize_obs(raw)` feeds the model: offset
    float32(obs_rms.mean), scale float32(sqrt(obs_rms.var + epsilon)), clip clip_obs (0 when
    infinite or beyond 1e9), each flattened in C order; with `norm_obs` False a raw box.

    Reads only numpy attributes (duck-typed: obs_rms.mean, obs_rms.var, epsilon, clip_obs,
    norm_obs, observation_space.shape). SB3 computes in float64 and rounds once to float32;
    the service computes in float32 from the rounded statistics, so a normalised value may
    differ in its last bits (tests/fixtures/sb3/ppo_cartpole_vecnorm.json measures it).
    Dict observation spaces (`norm_obs_keys`, obs_rms a dict) are refused: a skill reads
    one flat vector. `norm_reward` does not matter for acting (it scales training rewards
    only) and is ignored. Freeze the statistics (`training = False`) before uploading."""
    rms = getattr(vec_normalize, "obs_rms", None)
    if rms is None:
        raise InvalidArgumentType(
            f"vec_normalize: {type(vec_normalize).__name__} has no obs_rms; need a "
            "stable_baselines3 VecNormalize (or an object with its attributes)"
        )
    if isinstance(rms, Mapping):
        raise InvalidArgument(
            f"vec_normalize: statistics per key {sorted(rms)} (a Dict observation space, "
            f"norm_obs_keys={getattr(vec_normalize, 'norm_obs_keys', None)!r}); a skill reads "
            "one flat Box observation"
        )
    mean = np.asarray(rms.mean, dtype=np.float64)
    var = np.asarray(rms.var, dtype=np.float64)
    space = getattr(vec_normalize, "observation_space", None)
    shape = tuple(getattr(space, "shape", None) or mean.shape)
    if mean.shape != shape or var.shape != shape:
        raise InvalidArgument(
            f"vec_normalize: obs_rms mean {mean.shape} and var {var.shape} do not match the "
            f"observation shape {shape}"
        )
    if not bool(vec_normalize.norm_obs):
        return box(shape)
    epsilon = float(vec_normalize.epsilon)
    clip = float(vec_normalize.clip_obs)
    if not (np.all(np.isfinite(mean)) and np.all(np.isfinite(var)) and np.all(var >= 0)):
        raise InvalidArgument("vec_normalize: obs_rms mean and var must be finite, var >= 0")
    if not (np.isfinite(epsilon) and epsilon >= 0):
        raise InvalidArgument(f"vec_normalize.epsilon: {epsilon} must be finite and >= 0")
    if np.isnan(clip) or clip <= 0:
        raise InvalidArgument(f"vec_normalize.clip_obs: {clip} must be positive")
    scale = np.sqrt(var + epsilon).astype(np.float32).reshape(-1)
    offset = mean.astype(np.float32).reshape(-1)
    return box(
        shape,
        scale=[float(v) for v in scale],
        offset=[float(v) for v in offset],
        clip=float(np.float32(clip)) if clip <= MAX_CLIP else 0.0,
    )


def minigrid(kind: str = "minigrid-egocentric", scale: Sequence[float] = ()) -> pb.ObservationSpec:
    """A MiniGrid observation kind (the 147 image values, then the door memory and the
    unseen-cell counts for the memory kinds). `scale` empty: MiniGrid's maxima (10, 5, 2), as
    firl's own skills read it; e.g. [1] for a policy trained on the raw image."""
    if kind not in MINIGRID_KINDS:
        raise InvalidArgument(f"kind: {kind!r} is not one of {sorted(MINIGRID_KINDS)}")
    return pb.ObservationSpec(kind=kind, shape=[MINIGRID_KINDS[kind]], scale=list(scale))


def discrete(n: int) -> pb.ActionSpec:
    """`n` discrete actions (the network's outputs; the action is the index of the largest)."""
    if n <= 0:
        raise InvalidArgument(f"n: a discrete action space needs at least one action, got {n}")
    return pb.ActionSpec(discrete=pb.DiscreteActions(n=int(n)))


def continuous(
    low: Sequence[float] | npt.NDArray[Any],
    high: Sequence[float] | npt.NDArray[Any],
    tanh_squash: bool = False,
) -> pb.ActionSpec:
    """A box of actions. The network's output u is clipped to [low, high], or with
    `tanh_squash` mapped to low + (tanh(u) + 1) / 2 * (high - low) (SAC and TD3 actors)."""
    lows, highs = [float(v) for v in low], [float(v) for v in high]
    if len(lows) != len(highs) or not lows:
        raise InvalidArgument(
            f"low/high: need one bound of each per dimension, got {lows} and {highs}"
        )
    for k, (lo, hi) in enumerate(zip(lows, highs, strict=True)):
        if not lo < hi:
            raise InvalidArgument(f"low[{k}]: {lo} is not below high[{k}] {hi}")
    return pb.ActionSpec(
        continuous=pb.ContinuousActions(low=lows, high=highs, tanh_squash=tanh_squash)
    )


@dataclass(frozen=True)
class Weights:
    """A skill network's bytes and how they are laid out."""

    data: bytes
    format: pb.WeightsFormat
    network: pb.NetworkConfig

    def __repr__(self) -> str:
        return (
            f"Weights({len(self.data)} bytes, format={pb.WeightsFormat.Name(self.format)}, "
            f"activation={self.network.activation!r})"
        )


def numpy_weights(
    tensors: Mapping[str, npt.ArrayLike],
    weights_format: pb.WeightsFormat = pb.WEIGHTS_FORMAT_TORCH_SEQUENTIAL_SAFETENSORS,
    activation: str = "",
) -> Weights:
    """safetensors bytes from numpy arrays (stored as float32), e.g. {"0.weight": [out, in],
    "0.bias": [out], "2.weight": ..., "2.bias": ...} for the torch-sequential format or
    {"layers.0.weight": ...} for firl's own."""
    from safetensors.numpy import save

    arrays = {k: np.ascontiguousarray(v, dtype=np.float32) for k, v in tensors.items()}
    return Weights(save(arrays), weights_format, pb.NetworkConfig(activation=activation))


_TORCH_ACTIVATIONS = {"Tanh": "tanh", "ReLU": "relu"}


def torch_sequential_weights(module: Any) -> Weights:
    """The state_dict of an nn.Sequential of Linear layers with one activation (Tanh or ReLU)
    between them, as WEIGHTS_FORMAT_TORCH_SEQUENTIAL_SAFETENSORS."""
    import torch
    from safetensors.torch import save

    if not isinstance(module, torch.nn.Sequential):
        raise InvalidArgumentType(
            f"module: need a torch.nn.Sequential, got {type(module).__name__}"
        )
    activations: set[str] = set()
    for k, layer in enumerate(module):
        name = type(layer).__name__
        if name in _TORCH_ACTIVATIONS:
            activations.add(_TORCH_ACTIVATIONS[name])
        elif not isinstance(layer, torch.nn.Linear):
            raise InvalidArgument(f"module[{k}]: {name} is neither Linear, Tanh nor ReLU")
    if len(activations) > 1:
        raise InvalidArgument(
            f"module: mixes activations {sorted(activations)}; the service applies one"
        )
    tensors = {
        k: v.detach().to(torch.float32).cpu().contiguous() for k, v in module.state_dict().items()
    }
    activation = activations.pop() if activations else "tanh"
    return Weights(
        save(tensors),
        pb.WEIGHTS_FORMAT_TORCH_SEQUENTIAL_SAFETENSORS,
        pb.NetworkConfig(activation=activation),
    )


def sb3_policy_weights(model: Any) -> Weights:
    """A Stable-Baselines3 model's `policy.state_dict()` with SB3's own tensor names, as
    WEIGHTS_FORMAT_SB3_POLICY_SAFETENSORS (the service reads the actor; SB3's activation)."""
    import torch
    from safetensors.torch import save

    tensors = {
        k: v.detach().to(torch.float32).cpu().contiguous().clone()
        for k, v in model.policy.state_dict().items()
    }
    return Weights(save(tensors), pb.WEIGHTS_FORMAT_SB3_POLICY_SAFETENSORS, pb.NetworkConfig())


def sb3_specs(
    model: Any, vec_normalize: Any | None = None
) -> tuple[pb.ObservationSpec, pb.ActionSpec]:
    """(ObservationSpec, ActionSpec) of an SB3 model with a flat Box observation space: a raw
    `box` of its shape (with `vec_normalize`, its statistics as `vec_normalize_spec` maps
    them), and its Discrete or Box actions (SAC and TD3 squash with tanh)."""
    from gymnasium import spaces

    obs_space, act_space = model.observation_space, model.action_space
    if not isinstance(obs_space, spaces.Box):
        raise InvalidArgument(
            f"observation: SB3 model reads {type(obs_space).__name__}; only Box spaces map to "
            "a skill (pass observation= for another kind)"
        )
    if vec_normalize is None:
        observation = box(obs_space.shape)
    else:
        observation = vec_normalize_spec(vec_normalize)
        if list(observation.shape) != list(obs_space.shape):
            raise InvalidArgument(
                f"vec_normalize: statistics of shape {list(observation.shape)}, the model "
                f"reads {list(obs_space.shape)}"
            )
    if isinstance(act_space, spaces.Discrete):
        action = discrete(int(act_space.n))
    elif isinstance(act_space, spaces.Box):
        squash = type(model).__name__ in ("SAC", "TD3")
        action = continuous(act_space.low.reshape(-1), act_space.high.reshape(-1), squash)
    else:
        raise InvalidArgument(
            f"action: SB3 action space {type(act_space).__name__} is not supported"
        )
    return observation, action
