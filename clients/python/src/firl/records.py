"""Plain values the client hands back and takes: demonstration steps and acting decisions."""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any, TypeAlias

import numpy as np
import numpy.typing as npt

from .errors import InvalidArgument, InvalidArgumentType
from .v1_stubs import pb

# Values for a repeated float field: a sequence of numbers, a numpy array, anything
# np.asarray flattens (in C order).
Values: TypeAlias = npt.ArrayLike


def floats(values: Values, what: str) -> list[float]:
    """`values` flattened in C order as Python floats, refusing non-finite values (naming
    `what`), as the wire's repeated float fields take them."""
    try:
        array = np.asarray(values, dtype=np.float32).reshape(-1)
    except (TypeError, ValueError) as e:
        raise InvalidArgument(f"{what}: not a flat sequence of numbers ({e})") from None
    if not np.all(np.isfinite(array)):
        k = int(np.flatnonzero(~np.isfinite(array))[0])
        raise InvalidArgument(f"{what}[{k}]: {array[k]} is not a finite number")
    values_list: list[float] = array.tolist()
    return values_list


@dataclass
class Step:
    """One demonstration step: what was observed before acting, the action taken and the
    reward it earned. `action` is an index for discrete skills or a sequence of floats for
    continuous ones; `observation` is what the pool's skills read (raw); `minimal` the
    minimal observation s^m; `features` named features (names in the upload's header)."""

    observation: Values
    action: int | Sequence[float]
    reward: float = 0.0
    minimal: Values = ()
    features: Values = ()

    @classmethod
    def of(cls, step: StepLike, k: int = 0) -> Step:
        """A Step from a Step, a dict with those keys, or a tuple (observation, action,
        reward[, minimal[, features]])."""
        if isinstance(step, Step):
            return step
        try:
            if isinstance(step, Mapping):
                return cls(**step)
            if isinstance(step, (tuple, list)) and 2 <= len(step) <= 5:
                return cls(*step)
        except TypeError as e:  # a key that is not a Step field
            raise InvalidArgumentType(f"steps[{k}]: {e}") from None
        raise InvalidArgumentType(
            f"steps[{k}]: expected a Step, a dict or a tuple (observation, action, reward"
            f"[, minimal[, features]]), got {type(step).__name__}"
        )

    def message(self, k: int = 0) -> pb.DemoStep:
        """The step as the wire's DemoStep (`k`: its index, for error messages)."""
        prefix = f"steps[{k}]"
        continuous: list[float]
        if isinstance(self.action, (int, np.integer)):
            if self.action < 0:
                raise InvalidArgument(f"{prefix}.action: {self.action} is negative")
            action, continuous = int(self.action), []
        else:
            action, continuous = 0, floats(self.action, f"{prefix}.continuous_action")
        return pb.DemoStep(
            observation=floats(self.observation, f"{prefix}.observation"),
            minimal=floats(self.minimal, f"{prefix}.minimal"),
            features=floats(self.features, f"{prefix}.features"),
            action=action,
            continuous_action=continuous,
            reward=float(self.reward),
        )


# A demonstration step as `Client.upload_demonstration` takes it (see Step.of).
StepLike: TypeAlias = Step | Mapping[str, Any] | Sequence[Any]


@dataclass(frozen=True)
class Decision:
    """The service's answer to one observation: the action (an index, or the values in
    `continuous_action` for continuous skills), the skill that chose it and the controller's
    weights over the pool. `session_state` (unary Act only, for pools whose skills read the
    door memory or unseen cells): the episode's record after this step, opaque, to send with
    the next step (firl.UnarySession does)."""

    action: int
    continuous_action: tuple[float, ...]
    skill: str
    skill_version: int
    weights: tuple[float, ...]
    controller_version: int
    session_state: bytes = field(default=b"", repr=False)

    @classmethod
    def from_message(cls, r: pb.ActResponse) -> Decision:
        """The Decision of an Act, ActBatch or ActStream reply."""
        return cls(
            action=r.action,
            continuous_action=tuple(r.continuous_action),
            skill=r.skill.name,
            skill_version=r.skill.version,
            weights=tuple(r.weights),
            controller_version=r.controller_version,
            session_state=bytes(r.session_state),
        )

    @property
    def env_action(self) -> int | npt.NDArray[np.float32]:
        """What to pass to a gymnasium env's step(): the index, or a float32 array."""
        if self.continuous_action:
            return np.asarray(self.continuous_action, dtype=np.float32)
        return self.action


def count(value: object, what: str) -> int:
    """A non-negative whole number for a uint32 field, refusing anything else (naming `what`)."""
    if isinstance(value, bool) or not isinstance(value, (int, np.integer)):
        raise InvalidArgumentType(f"{what}: expected a whole number, got {value!r}")
    if not 0 <= value < 1 << 32:
        raise InvalidArgument(f"{what}: {value} is outside 0..{(1 << 32) - 1}")
    return int(value)


def observation_message(
    observation: Values, minimal: Values = (), features: Values = ()
) -> pb.Observation:
    """The wire's Observation: the raw values the skills read, s^m and named features."""
    return pb.Observation(
        observation=floats(observation, "observation"),
        minimal=floats(minimal, "minimal"),
        features=floats(features, "features"),
    )


@dataclass
class Recording:
    """One recorded episode: its steps (ready to upload) and how it ended."""

    steps: list[Step] = field(default_factory=list)
    seed: int | None = None
    total_reward: float = 0.0
    terminated: bool = False
    truncated: bool = False
    info: dict[str, Any] = field(default_factory=dict)
    # The MiniGrid grid side the episode was played in (0: not a MiniGrid env), sent with the
    # upload so the server can compute the record of steps that carry only the image.
    grid_size: int = 0

    def __len__(self) -> int:
        return len(self.steps)

    def __repr__(self) -> str:
        return (
            f"Recording(steps={len(self.steps)}, seed={self.seed}, "
            f"total_reward={self.total_reward:g}, terminated={self.terminated}, "
            f"truncated={self.truncated}, grid_size={self.grid_size})"
        )
