"""Recorder: turns a gymnasium episode into a demonstration, whoever plays it: a person at
the keyboard (`prompt_policy`), a script (a list of actions), or any callable policy, or your
own loop calling `reset` and `step`."""

from __future__ import annotations

from collections.abc import Callable, Iterable, Sequence
from typing import TYPE_CHECKING, Any, TypeAlias

import numpy as np

from .errors import FailedPrecondition, InvalidArgument
from .gym import Env, ObservationFn, _reset_encoder, default_encoder, grid_size_of
from .records import Recording, Step, Values
from .timeouts import DEFAULT_TIMEOUT, Timeout
from .v1_stubs import pb

if TYPE_CHECKING:
    from .client import Client

# (env, obs, info) -> action
Policy: TypeAlias = Callable[[Any, Any, dict[str, Any]], Any]


class Recorder:
    """Records the episodes played on `env`.

    Each step keeps what was observed before acting (`encode(env, obs, info)`: by default
    MiniGrid's 147 image values for dict observations with an image, which is all the server
    needs: it computes the door memory and unseen-cell counts at upload, in the grid side
    recorded from the env; else the flattened observation), the minimal observation
    (`minimal(env, obs, info)`) and features (`features(env, obs, info)`, named by
    `feature_names`), the action and the reward it earned. An encoder with a `reset()` method
    (e.g. firl.minigrid.MinigridObservation(memory=True), which records the client-side
    record instead) is reset at every episode start.
    """

    def __init__(
        self,
        env: Env,
        *,
        encode: ObservationFn | None = None,
        minimal: ObservationFn | None = None,
        features: ObservationFn | None = None,
        feature_names: Sequence[str] = (),
    ) -> None:
        self.env = env
        self.encode: ObservationFn = encode or default_encoder
        self.minimal = minimal
        self.features = features
        self.feature_names = list(feature_names)
        self.recording: Recording | None = None
        self._obs: Any = None
        self._info: dict[str, Any] = {}
        self._encoded: tuple[Values, Values, Values] = ((), (), ())

    def __repr__(self) -> str:
        steps = "no recording" if self.recording is None else f"{len(self.recording)} steps"
        return f"<Recorder env={self.env!r}, {steps}>"

    def reset(
        self, seed: int | None = None, options: dict[str, Any] | None = None
    ) -> tuple[Any, dict[str, Any]]:
        """Starts a new recording; returns env.reset's (obs, info)."""
        self._obs, self._info = self.env.reset(seed=seed, options=options)
        _reset_encoder(self.encode)
        self.recording = Recording(
            seed=seed, info=dict(self._info), grid_size=grid_size_of(self.env)
        )
        self._encoded = self._observe(self._obs, self._info)
        return self._obs, self._info

    def _observe(self, obs: Any, info: dict[str, Any]) -> tuple[Values, Values, Values]:
        env = self.env
        return (
            self.encode(env, obs, info),
            self.minimal(env, obs, info) if self.minimal else (),
            self.features(env, obs, info) if self.features else (),
        )

    def step(self, action: Any) -> tuple[Any, float, bool, bool, dict[str, Any]]:
        """Plays `action`, records it with the observation it answered; returns env.step's
        (obs, reward, terminated, truncated, info)."""
        r = self.recording
        if r is None:
            raise FailedPrecondition("step: call reset() first")
        if r.terminated or r.truncated:
            raise FailedPrecondition("step: the episode has ended; call reset() for another")
        obs, reward, terminated, truncated, info = self.env.step(action)
        observation, minimal, features = self._encoded
        r.steps.append(Step(observation, _plain(action), float(reward), minimal, features))
        r.total_reward += float(reward)
        r.terminated, r.truncated, r.info = bool(terminated), bool(truncated), dict(info)
        self._obs, self._info = obs, info
        self._encoded = self._observe(obs, info)
        return obs, float(reward), bool(terminated), bool(truncated), info

    def record(
        self,
        policy: Policy | Iterable[Any],
        seed: int | None = None,
        max_steps: int | None = None,
    ) -> Recording:
        """One whole episode: `policy` is a callable (env, obs, info) -> action or a sequence
        of actions (a script; the recording stops when it runs out)."""
        obs, info = self.reset(seed)
        recording = self.recording
        assert recording is not None  # reset() made it
        script = None if callable(policy) else iter(policy)
        while max_steps is None or len(recording) < max_steps:
            if script is not None:
                action = next(script, None)
                if action is None:
                    break
            else:
                assert callable(policy)
                action = policy(self.env, obs, info)
            obs, _, terminated, truncated, info = self.step(action)
            if terminated or truncated:
                break
        return recording

    def upload(
        self,
        client: Client,
        task: str,
        recording: Recording | None = None,
        description: str = "",
        *,
        timeout: Timeout = DEFAULT_TIMEOUT,
    ) -> pb.Demonstration:
        """Uploads `recording` (default: the latest) as a demonstration of `task`, with the
        grid side it was played in (`timeout`: the upload's, default the client's)."""
        if recording is None:
            recording = self.recording
        if recording is None or not recording.steps:
            raise InvalidArgument("recording: nothing recorded yet")
        if not description:
            description = f"recorded with firl.Recorder, reset seed {recording.seed}"
        return client.upload_demonstration(
            task,
            recording.steps,
            feature_names=self.feature_names,
            description=description,
            grid_size=recording.grid_size,
            timeout=timeout,
        )


def _plain(action: Any) -> int | list[float]:
    """A discrete action as int; a continuous one as a list of floats."""
    if np.ndim(action) == 0:
        return int(action)
    return [float(v) for v in np.asarray(action).reshape(-1)]


def prompt_policy(
    action_names: Sequence[str],
    show: Callable[[object], None] = print,
    ask: Callable[[str], str] = input,
) -> Policy:
    """A person's policy in the terminal: shows the world (MiniGrid's text grid, else the
    observation) and asks for an action by name, unique prefix or index."""
    names = list(action_names)

    def policy(env: Any, obs: Any, info: dict[str, Any]) -> int:
        grid = getattr(env.unwrapped, "pprint_grid", None)
        show(grid() if callable(grid) else obs)
        while True:
            answer = ask(f"action ({', '.join(f'{k}:{n}' for k, n in enumerate(names))})? ").strip()
            if answer.isdigit() and int(answer) < len(names):
                return int(answer)
            matches = [k for k, n in enumerate(names) if n.startswith(answer)] if answer else []
            if len(matches) == 1:
                return matches[0]
            show(f"{answer!r} is not one of the actions")

    return policy
