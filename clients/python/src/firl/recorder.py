"""Recorder: turns a gymnasium episode into a demonstration, whoever plays it: a person at
the keyboard (`prompt_policy`), a script (a list of actions), or any callable policy, or your
own loop calling `reset` and `step`."""

from __future__ import annotations

from collections.abc import Callable, Sequence

import numpy as np

from .gym import ObservationFn, _reset_encoder, default_encoder, grid_size_of
from .records import Recording, Step

# (env, obs, info) -> action
Policy = Callable[[object, object, dict], object]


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
        env,
        *,
        encode: ObservationFn | None = None,
        minimal: ObservationFn | None = None,
        features: ObservationFn | None = None,
        feature_names: Sequence[str] = (),
    ):
        self.env = env
        self.encode = encode or default_encoder
        self.minimal = minimal
        self.features = features
        self.feature_names = list(feature_names)
        self.recording: Recording | None = None
        self._obs = self._info = None

    def reset(self, seed: int | None = None, options: dict | None = None):
        """Starts a new recording; returns env.reset's (obs, info)."""
        self._obs, self._info = self.env.reset(seed=seed, options=options)
        _reset_encoder(self.encode)
        self.recording = Recording(
            seed=seed, info=dict(self._info), grid_size=grid_size_of(self.env)
        )
        self._encoded = self._observe(self._obs, self._info)
        return self._obs, self._info

    def _observe(self, obs, info):
        env = self.env
        return (
            self.encode(env, obs, info),
            self.minimal(env, obs, info) if self.minimal else (),
            self.features(env, obs, info) if self.features else (),
        )

    def step(self, action):
        """Plays `action`, records it with the observation it answered; returns env.step's
        (obs, reward, terminated, truncated, info)."""
        r = self.recording
        if r is None:
            raise RuntimeError("step: call reset() first")
        if r.terminated or r.truncated:
            raise RuntimeError("step: the episode has ended; call reset() for another")
        obs, reward, terminated, truncated, info = self.env.step(action)
        observation, minimal, features = self._encoded
        r.steps.append(Step(observation, _plain(action), float(reward), minimal, features))
        r.total_reward += float(reward)
        r.terminated, r.truncated, r.info = bool(terminated), bool(truncated), dict(info)
        self._obs, self._info = obs, info
        self._encoded = self._observe(obs, info)
        return obs, reward, terminated, truncated, info

    def record(self, policy, seed: int | None = None, max_steps: int | None = None) -> Recording:
        """One whole episode: `policy` is a callable (env, obs, info) -> action or a sequence
        of actions (a script; the recording stops when it runs out)."""
        obs, info = self.reset(seed)
        script = None if callable(policy) else iter(policy)
        while max_steps is None or len(self.recording) < max_steps:
            if script is not None:
                action = next(script, None)
                if action is None:
                    break
            else:
                action = policy(self.env, obs, info)
            obs, _, terminated, truncated, info = self.step(action)
            if terminated or truncated:
                break
        return self.recording

    def upload(self, client, task: str, recording: Recording | None = None, description: str = ""):
        """Uploads `recording` (default: the latest) as a demonstration of `task`, with the
        grid side it was played in."""
        recording = recording or self.recording
        if recording is None or not recording.steps:
            raise ValueError("recording: nothing recorded yet")
        if not description:
            description = f"recorded with firl.Recorder, reset seed {recording.seed}"
        return client.upload_demonstration(
            task,
            recording.steps,
            feature_names=self.feature_names,
            description=description,
            grid_size=recording.grid_size,
        )


def _plain(action):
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

    def policy(env, obs, info):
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
