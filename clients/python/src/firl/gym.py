"""Agent: plays any gymnasium environment with a task's fitted controller through one
ActStream (or unary Act calls), and `play` runs seeded episodes with it.

Each step sends the environment's observation as the pool's skills read it (for the MiniGrid
kinds obs["image"] flattened in C order, 147 values and nothing else: the server's session
computes the door memory and unseen-cell counts of skills that read them, given the grid
side at each episode's start; for `box` skills the observation flattened in C order), the
minimal observation s^m from a function you give, and optionally named features.
"""

from __future__ import annotations

from collections.abc import Callable, Iterable, Sequence
from dataclasses import dataclass, field
from types import TracebackType
from typing import TYPE_CHECKING, Any, SupportsFloat, TypeAlias, cast

import gymnasium
import numpy as np
import numpy.typing as npt

from .acting import ActSession, UnarySession, new_episode_id
from .errors import FailedPrecondition, InvalidArgument, InvalidArgumentType
from .records import Decision, Values

if TYPE_CHECKING:
    from .client import Client

# Any gymnasium environment (wrapped or not).
Env: TypeAlias = gymnasium.Env[Any, Any]
# (env, obs, info) -> values; env is the environment as given (use env.unwrapped for its
# state), info the dict its reset or step returned.
ObservationFn: TypeAlias = Callable[[Any, Any, dict[str, Any]], Values]
# takeover(env, obs, info, decision) -> the action to execute instead, or None.
TakeoverFn: TypeAlias = Callable[[Any, Any, dict[str, Any], Decision], Any]


def flat_observation(
    env: Any, obs: Any, info: dict[str, Any] | None = None
) -> npt.NDArray[np.float32]:
    """A Box observation flattened in C order."""
    if isinstance(obs, dict):
        raise InvalidArgumentType(
            f"observation: the environment gives a Dict observation (keys {sorted(obs)}); "
            "pass encode= to say which values the skills read"
        )
    return np.asarray(obs, dtype=np.float32).reshape(-1)


def minigrid_image(env: Any, obs: Any, info: dict[str, Any] | None = None) -> npt.NDArray[Any]:
    """MiniGrid's obs["image"] flattened in C order (147 values)."""
    img = np.asarray(obs["image"] if isinstance(obs, dict) else obs)
    if img.size != 147:
        raise InvalidArgument(
            f"observation: a MiniGrid image has 147 values, got shape {img.shape}"
        )
    return img.reshape(-1)


def encoder_for(kind: str) -> ObservationFn:
    """How an environment's observation goes on the wire for skills of `kind`."""
    if kind.startswith("minigrid-egocentric"):
        return minigrid_image
    if kind in ("", "box"):
        return flat_observation
    raise InvalidArgument(f"kind: no default encoding for observation kind {kind!r}; pass encode=")


def default_encoder(env: Any, obs: Any, info: dict[str, Any] | None = None) -> npt.NDArray[Any]:
    """Without a pool to ask: MiniGrid's image for dict observations with one, else flat."""
    if isinstance(obs, dict) and "image" in obs:
        return minigrid_image(env, obs, info)
    return flat_observation(env, obs, info)


def grid_size_of(env: Any) -> int:
    """The grid side a server session needs for the unseen-cell counts: for environments with
    an integer `width` (Minigrid's, walls included) that width, or the larger side of a
    non-square grid (the server's record assumes a square room); else 0 (the server's 9)."""
    base = getattr(env, "unwrapped", env)
    width = getattr(base, "width", None)
    if isinstance(width, bool) or not isinstance(width, (int, np.integer)):
        return 0
    height = getattr(base, "height", width)
    if isinstance(height, bool) or not isinstance(height, (int, np.integer)):
        height = width
    return int(max(width, height))


def _reset_encoder(encode: object) -> None:
    reset = getattr(encode, "reset", None)
    if callable(reset):
        reset()


@dataclass
class EpisodeResult:
    """How one episode played by `Agent.run_episode` (or `play`) went: its reset seed, steps,
    return, how it ended, the last `info`, and the skill that chose each step's action."""

    seed: int | None
    steps: int = 0
    total_reward: float = 0.0
    terminated: bool = False
    truncated: bool = False
    info: dict[str, Any] = field(default_factory=dict)
    # The skill that chose each step's action.
    skills: list[str] = field(default_factory=list, repr=False)

    @property
    def success(self) -> bool:
        """info["success"] when the environment reports it, else terminated with a positive
        return."""
        if "success" in self.info:
            return bool(self.info["success"])
        return self.terminated and self.total_reward > 0


class Agent:
    """A task's controller as a gymnasium agent.

    `minimal(env, obs, info)` gives s^m (default: none), `features(env, obs, info)` the
    named features (default: none), `encode(env, obs, info)` the observation values (default:
    chosen by the kind of the task's first pool skill, asked from the server once). One
    ActStream serves every episode until `close()` (with `unary`, one Act call per step,
    chaining `session_state`); call `reset()` after each env.reset so the next step is sent
    as an episode start, with the grid side (`grid_size`, default `grid_size_of(env)`). When
    the environment is stepped with another action than `act()` returned (a person took
    over), say so with `override(action)` before the next `act()`.

    Each episode gets a fresh id (`episode_id`), sent with its first step: during a canary
    rollout it picks the episode's controller version. With `report` (the default),
    `run_episode` (and so `play`) reports how each episode ended, counted for the version
    that acted; an agent driven by hand calls `end_episode(result)` itself.
    """

    def __init__(
        self,
        client: Client,
        task: str,
        *,
        minimal: ObservationFn | None = None,
        features: ObservationFn | None = None,
        encode: ObservationFn | None = None,
        grid_size: int | None = None,
        unary: bool = False,
        report: bool = True,
    ) -> None:
        self.client = client
        self.task = task
        self._minimal = minimal
        self._features = features
        self._encode = encode
        self._grid_size = grid_size
        self._unary = unary
        self.report = report
        self._session: ActSession | UnarySession | None = None
        self._episode_start = True
        self._executed: int | None = None
        self._acted = False
        self._reward: float | None = None
        self.episode_id = new_episode_id()
        self.last: Decision | None = None

    def __repr__(self) -> str:
        over = "Act" if self._unary else "ActStream"
        return f"<Agent task={self.task!r} over {over}, episode_id={self.episode_id!r}>"

    def _encoder(self) -> ObservationFn:
        if self._encode is None:
            pool = self.client.get_task(self.task).spec.pool
            if not pool:
                raise InvalidArgument(f"task {self.task!r} has an empty pool")
            skill = self.client.get_skill(pool[0].name, pool[0].version)
            self._encode = encoder_for(skill.observation.kind)
        return self._encode

    def reset(self) -> None:
        """The next act() starts an episode (with a fresh `episode_id`)."""
        self._episode_start = True
        self._executed = None
        self._acted = False
        self._reward = None
        self.episode_id = new_episode_id()
        if self._encode is not None:
            _reset_encoder(self._encode)

    def override(self, action: int) -> None:
        """The environment was stepped with `action` (a discrete index) instead of what the
        last act() returned: the next act() tells the server, whose session rebuilds the
        agent's pose from the actions executed."""
        if self.last is None or self._episode_start:
            raise FailedPrecondition("override: no act() in this episode to override")
        if isinstance(action, bool) or not isinstance(action, (int, np.integer)):
            raise InvalidArgumentType(
                f"action: override takes a discrete action index, got {action!r}"
            )
        self._executed = None if int(action) == self.last.action else int(action)

    def rewarded(self, reward: float) -> None:
        """What the last step earned, sent with the next act() (the server keeps it with a
        correction demonstration after a takeover); `run_episode` calls it."""
        self._reward = float(reward)

    def act(
        self, env: Any, obs: Any, info: dict[str, Any] | None = None
    ) -> int | npt.NDArray[np.float32]:
        """The action for `obs`, ready for env.step (an index or a float32 array);
        `self.last` holds the whole decision (skill, weights, controller version)."""
        info = info or {}
        encode = self._encoder()
        session = self._session
        if session is None:
            if self._unary:
                session = self.client.unary_session(self.task)
            else:
                session = self.client.session(self.task)
            self._session = session
        grid_size = self._grid_size if self._grid_size is not None else grid_size_of(env)
        decision = session.step(
            encode(env, obs, info),
            self._minimal(env, obs, info) if self._minimal else (),
            self._features(env, obs, info) if self._features else (),
            episode_start=self._episode_start,
            grid_size=grid_size if self._episode_start else 0,
            executed_action=self._executed,
            episode_id=self.episode_id if self._episode_start else "",
            reward=self._reward,
        )
        self._episode_start = False
        self._acted = True
        self._reward = None
        self._executed = None
        self.last = decision
        return decision.env_action

    def run_episode(
        self,
        env: Env,
        seed: int | None = None,
        max_steps: int | None = None,
        takeover: TakeoverFn | None = None,
    ) -> EpisodeResult:
        """One episode from env.reset(seed=seed) to its end (or `max_steps`). `takeover(env,
        obs, info, decision)` may return another action to execute instead (None: the
        agent's); the server is told (see `override`)."""
        obs, info = env.reset(seed=seed)
        self.reset()
        result = EpisodeResult(seed=seed, info=dict(info))
        while max_steps is None or result.steps < max_steps:
            action: Any = self.act(env, obs, info)
            decision = self.last
            assert decision is not None  # act() sets it
            result.skills.append(decision.skill)
            if takeover is not None:
                taken = takeover(env, obs, info, decision)
                if taken is not None:
                    self.override(taken)
                    action = taken
            obs, reward, terminated, truncated, info = env.step(action)
            self.rewarded(float(reward))
            result.steps += 1
            result.total_reward += float(reward)
            result.terminated, result.truncated = bool(terminated), bool(truncated)
            result.info = dict(info)
            if terminated or truncated:
                break
        if self.report:
            self.end_episode(result)
        return result

    def end_episode(self, result: EpisodeResult) -> bool:
        """Reports how the episode ended (`result.success`, its return and steps), counted
        for the controller version that acted; False when it had been counted already. An
        episode with no step is not reported. The next act() starts a new episode."""
        if not self._acted or self._session is None or result.steps == 0:
            return False
        recorded = self._session.end_episode(
            success=result.success,
            total_return=result.total_reward,
            steps=result.steps,
            episode_id=self.episode_id,
            executed_action=self._executed,
            reward=self._reward,
        )
        self.reset()
        return recorded

    def close(self) -> None:
        """Closes the agent's session (its ActStream); the next act() opens another."""
        if self._session is not None:
            self._session.close()
            self._session = None

    def __enter__(self) -> Agent:
        return self

    def __exit__(
        self,
        exc_type: type[BaseException] | None,
        exc: BaseException | None,
        traceback: TracebackType | None,
    ) -> None:
        self.close()


def play(
    env: Env,
    agent: Agent,
    seeds: Iterable[int],
    *,
    max_steps: int | None = None,
    progress: bool = False,
) -> list[EpisodeResult]:
    """Plays one episode per seed with `agent` (one ActStream for all), each reported to the
    server unless the agent was made with `report=False`; with `progress` a tqdm bar showing
    the success rate so far."""
    seeds = list(seeds)
    results: list[EpisodeResult] = []
    bar = None
    if progress:
        from tqdm.auto import tqdm

        bar = tqdm(total=len(seeds), desc=f"episodes {agent.task}", unit="ep")
    try:
        for seed in seeds:
            results.append(agent.run_episode(env, seed, max_steps))
            if bar is not None:
                bar.update(1)
                wins = sum(r.success for r in results)
                bar.set_postfix(success=f"{wins / len(results):.1%}")
    finally:
        if bar is not None:
            bar.close()
    return results


class AgentWrapper(gymnasium.Wrapper[Any, Any, Any, Any]):
    """An environment that plays itself with a task's controller: `step()` without an
    action executes the firl agent's action for the current observation.

    `reset()` resets the environment and starts the agent's episode (a fresh episode id and
    session record). `step()` (or `step(None)`) asks the agent for the action, executes it and
    returns the environment's step, with the decision in `info["firl"]` (skill, weights,
    controller version). `step(action)` executes your action instead: the agent still sees
    the observation (the server's session must see every step to keep the door memory and
    unseen cells of pools that read them) and, for a discrete action other than its own, is
    told of the takeover (`Agent.override`; in a successful episode the server may keep it
    as a correction demonstration). When an episode ends the agent reports it (unless made
    with `report=False`) and `episodes` gets its `EpisodeResult`; call `reset()` to go on,
    as with any gymnasium environment. `close()` closes the environment, not the agent."""

    def __init__(self, env: Env, agent: Agent) -> None:
        super().__init__(env)
        self.agent = agent
        self.episodes: list[EpisodeResult] = []
        self._obs: Any = None
        self._info: dict[str, Any] = {}
        self._result: EpisodeResult | None = None

    def reset(
        self, *, seed: int | None = None, options: dict[str, Any] | None = None
    ) -> tuple[Any, dict[str, Any]]:
        obs, info = self.env.reset(seed=seed, options=options)
        self.agent.reset()
        self._obs, self._info = obs, dict(info)
        self._result = EpisodeResult(seed=seed, info=dict(info))
        return obs, info

    def step(self, action: Any = None) -> tuple[Any, SupportsFloat, bool, bool, dict[str, Any]]:
        result = self._result
        if result is None:
            raise FailedPrecondition("step: call reset() first (and after each episode's end)")
        chosen = self.agent.act(self.env, self._obs, self._info)
        decision = self.agent.last
        assert decision is not None  # act() sets it
        if action is None:
            action = chosen
        elif isinstance(action, (int, np.integer)) and not isinstance(action, bool):
            self.agent.override(int(action))
        obs, reward, terminated, truncated, info = self.env.step(action)
        self.agent.rewarded(float(reward))
        result.skills.append(decision.skill)
        result.steps += 1
        result.total_reward += float(reward)
        result.terminated, result.truncated = bool(terminated), bool(truncated)
        result.info = dict(info)
        self._obs, self._info = obs, dict(info)
        if terminated or truncated:
            if self.agent.report:
                self.agent.end_episode(result)
            self.episodes.append(result)
            self._result = None
        info = dict(info)
        info["firl"] = decision
        return obs, reward, terminated, truncated, info


def _env_info(infos: dict[str, Any], i: int) -> dict[str, Any]:
    """Sub-environment `i`'s info from a vector env's batched infos (values with a `_key`
    mask, nested dicts batched the same way)."""
    out: dict[str, Any] = {}
    for key, value in infos.items():
        if key.startswith("_"):
            continue
        mask = infos.get(f"_{key}")
        if mask is not None and not bool(mask[i]):
            continue
        out[key] = _env_info(value, i) if isinstance(value, dict) else value[i]
    return out


def _placeholder(space: gymnasium.Space[Any]) -> Any:
    """A valid action a sub-environment ignores (it is resetting)."""
    from gymnasium import spaces

    if isinstance(space, spaces.Discrete):
        return int(space.start)
    if isinstance(space, spaces.Box):
        return np.clip(np.zeros(space.shape, np.float32), space.low, space.high)
    raise InvalidArgument(f"action space {space} is neither Discrete nor Box")


class VectorAgent:
    """A task's controller for a `gymnasium.vector` environment: `act()` sends every
    sub-environment's observation in ONE ActBatch call and returns the batched actions.

    `minimal`, `features` and `encode` are `Agent`'s, called per sub-environment with
    (env_i, obs_i, info_i), env_i being `vec_env.envs[i]` for vector envs that hold their
    environments (SyncVectorEnv) and None otherwise. `encode` is one function for all, or a
    sequence with one per sub-environment (needed for stateful encoders, e.g.
    `[firl.minigrid.MinigridObservation(memory=True) for _ in range(n)]`; their `reset()` is
    called at each of that environment's episode starts). ActBatch keeps no session: pools
    whose skills read the door memory or unseen cells need them sent (the 175 values of such
    an encoder), and every step acts with `controller_version` (0: the live one at that
    call; no canary choice per episode). Episodes are not reported; use `Agent` (one
    ActStream per environment) for outcomes, canaries and corrections.
    """

    def __init__(
        self,
        client: Client,
        task: str,
        *,
        minimal: ObservationFn | None = None,
        features: ObservationFn | None = None,
        encode: ObservationFn | Sequence[ObservationFn] | None = None,
        controller_version: int = 0,
    ) -> None:
        self.client = client
        self.task = task
        self.controller_version = controller_version
        self._minimal = minimal
        self._features = features
        self._encode = encode
        # The decisions of the last act(), None for the sub-environments it did not ask for.
        self.last: list[Decision | None] = []

    def __repr__(self) -> str:
        return f"<VectorAgent task={self.task!r} over ActBatch>"

    def _encoders(self, n: int) -> list[ObservationFn]:
        if self._encode is None:
            pool = self.client.get_task(self.task).spec.pool
            if not pool:
                raise InvalidArgument(f"task {self.task!r} has an empty pool")
            skill = self.client.get_skill(pool[0].name, pool[0].version)
            self._encode = encoder_for(skill.observation.kind)
        if callable(self._encode):
            return [self._encode] * n
        encoders = list(self._encode)
        if len(encoders) != n:
            raise InvalidArgument(f"encode: {len(encoders)} encoders for {n} environments")
        return encoders

    def act(
        self,
        vec_env: Any,
        obs: Any,
        infos: dict[str, Any] | None = None,
        *,
        starting: Sequence[bool] | npt.NDArray[np.bool_] | None = None,
        skip: Sequence[bool] | npt.NDArray[np.bool_] | None = None,
    ) -> Any:
        """The batched actions for `obs` (as `vec_env.step` takes them), from one ActBatch
        call. `starting[i]`: obs i is the first of an episode (its encoder is reset first);
        `skip[i]`: sub-environment i ignores its action (it resets at this step: gymnasium's
        next-step autoreset), so it is not asked for and gets a placeholder."""
        n = int(vec_env.num_envs)
        envs = getattr(vec_env.unwrapped, "envs", None)
        infos = infos or {}
        starting = np.zeros(n, bool) if starting is None else np.asarray(starting, bool)
        skip = np.zeros(n, bool) if skip is None else np.asarray(skip, bool)
        encoders = self._encoders(n)
        from gymnasium.vector.utils import iterate

        per_env = list(iterate(vec_env.observation_space, obs))
        asked: list[int] = []
        observations: list[Values] = []
        minimals: list[Values] = []
        features: list[Values] = []
        for i in range(n):
            if skip[i]:
                continue
            env_i = envs[i] if envs is not None else None
            info_i = _env_info(infos, i)
            if starting[i]:
                _reset_encoder(encoders[i])
            observations.append(encoders[i](env_i, per_env[i], info_i))
            minimals.append(self._minimal(env_i, per_env[i], info_i) if self._minimal else ())
            features.append(self._features(env_i, per_env[i], info_i) if self._features else ())
            asked.append(i)
        decisions = (
            self.client.act_batch(
                self.task,
                observations,
                minimals,
                features=features,
                controller_version=self.controller_version,
            )
            if asked
            else []
        )
        self.last = [None] * n
        for i, d in zip(asked, decisions, strict=True):
            self.last[i] = d
        single = vec_env.single_action_space
        actions = [d.env_action if d is not None else _placeholder(single) for d in self.last]
        if all(isinstance(a, int) for a in actions):
            return np.asarray(actions, dtype=np.int64)
        return np.stack([np.asarray(a, dtype=np.float32) for a in actions])


class VectorAgentWrapper(gymnasium.vector.VectorWrapper):
    """A `gymnasium.vector` environment that plays itself with a `VectorAgent`: `step()`
    without actions executes the agent's, one ActBatch for all sub-environments.

    Autoreset as gymnasium 1.x does it (`vec_env.metadata["autoreset_mode"]`): with
    NEXT_STEP (the default) a sub-environment whose episode ended is reset by the next
    `step()`, which ignores its action: the agent is not asked for it, and the observation
    that step returns starts its next episode; with SAME_STEP the observation returned with
    the episode's end already starts the next one (the last step's info is
    `info["final_info"]`). DISABLED is refused: reset sub-environments yourself and drive a
    VectorAgent by hand. `step(actions)` executes your actions instead.

    Each finished episode is appended to `episodes` as (sub-environment index,
    EpisodeResult), in the order they end (ties by index); an EpisodeResult's `seed` is the
    one its environment was reset with by `reset(seed=...)` (an int s seeds environment i
    with s + i, as gymnasium does; a list one each), None for episodes that started by
    autoreset. `decisions` holds the last step's decisions (None where not asked)."""

    def __init__(self, vec_env: Any, agent: VectorAgent) -> None:
        super().__init__(vec_env)
        from gymnasium.vector import AutoresetMode

        mode = vec_env.metadata.get("autoreset_mode", AutoresetMode.NEXT_STEP)
        mode = mode if isinstance(mode, AutoresetMode) else AutoresetMode(mode)
        if mode == AutoresetMode.DISABLED:
            raise InvalidArgument(
                "vec_env: autoreset_mode DISABLED; use NEXT_STEP or SAME_STEP (or drive a "
                "VectorAgent yourself)"
            )
        self._same_step = mode == AutoresetMode.SAME_STEP
        self.agent = agent
        self.episodes: list[tuple[int, EpisodeResult]] = []
        self.decisions: list[Decision | None] = []
        self._obs: Any = None
        self._infos: dict[str, Any] = {}
        self._results: list[EpisodeResult] = []
        self._starting = np.zeros(0, bool)
        self._pending = np.zeros(0, bool)

    def reset(
        self,
        *,
        seed: int | list[int | None] | None = None,
        options: dict[str, Any] | None = None,
    ) -> tuple[Any, dict[str, Any]]:
        n = self.num_envs
        # Vector envs take a list of seeds too (typed int | None in gymnasium's stubs).
        obs, infos = self.env.reset(seed=cast(Any, seed), options=options)
        if seed is None or isinstance(seed, (int, np.integer)):
            seeds: list[int | None] = [None if seed is None else int(seed) + i for i in range(n)]
        else:
            seeds = list(seed)
        self._obs, self._infos = obs, infos
        self._results = [EpisodeResult(seed=seeds[i], info=_env_info(infos, i)) for i in range(n)]
        self._starting = np.ones(n, bool)
        self._pending = np.zeros(n, bool)
        return obs, infos

    def step(self, actions: Any = None) -> tuple[Any, Any, Any, Any, dict[str, Any]]:
        if not self._results:
            raise FailedPrecondition("step: call reset() first")
        if actions is None:
            actions = self.agent.act(
                self.env, self._obs, self._infos, starting=self._starting, skip=self._pending
            )
            self.decisions = list(self.agent.last)
        else:
            self.decisions = [None] * self.num_envs
        obs, rewards, terminated, truncated, infos = self.env.step(actions)
        starting = np.zeros(self.num_envs, bool)
        for i in range(self.num_envs):
            if self._pending[i]:  # this step reset it (next-step autoreset)
                self._results[i] = EpisodeResult(seed=None, info=_env_info(infos, i))
                starting[i] = True
                continue
            result = self._results[i]
            decision = self.decisions[i]
            if decision is not None:
                result.skills.append(decision.skill)
            result.steps += 1
            result.total_reward += float(rewards[i])
            result.terminated, result.truncated = bool(terminated[i]), bool(truncated[i])
            done = result.terminated or result.truncated
            if done and self._same_step:
                result.info = _env_info(infos.get("final_info", {}), i)
            else:
                result.info = _env_info(infos, i)
            if done:
                self.episodes.append((i, result))
                if self._same_step:
                    self._results[i] = EpisodeResult(seed=None, info=_env_info(infos, i))
                    starting[i] = True
        ended = np.logical_or(terminated, truncated)
        self._pending = np.zeros(self.num_envs, bool) if self._same_step else ended
        self._starting = starting
        self._obs, self._infos = obs, infos
        return obs, rewards, terminated, truncated, infos
