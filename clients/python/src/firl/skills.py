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
    shape: Sequence[int], scale: Sequence[float] = (), offset: Sequence[float] = ()
) -> pb.ObservationSpec:
    """A `box` observation: any finite float vector of `shape`, each value k normalised by
    the skill as (x_k - offset[k % len]) / scale[k % len] (empty: no normalisation)."""
    if not shape or any(int(d) <= 0 for d in shape):
        raise InvalidArgument(f"shape: every dimension must be positive, got {list(shape)}")
    return pb.ObservationSpec(
        kind="box", shape=[int(d) for d in shape], scale=list(scale), offset=list(offset)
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


def sb3_specs(model: Any) -> tuple[pb.ObservationSpec, pb.ActionSpec]:
    """(ObservationSpec, ActionSpec) of an SB3 model with a flat Box observation space: a raw
    `box` of its shape, and its Discrete or Box actions (SAC and TD3 squash with tanh)."""
    from gymnasium import spaces

    obs_space, act_space = model.observation_space, model.action_space
    if not isinstance(obs_space, spaces.Box):
        raise InvalidArgument(
            f"observation: SB3 model reads {type(obs_space).__name__}; only Box spaces map to "
            "a skill (pass observation= for another kind)"
        )
    observation = box(obs_space.shape)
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
