"""The agent over gymnasium.vector environments (one ActBatch per step) and as wrappers, on
real SyncVectorEnvs: MiniGrid OpenDoors with gymnasium's default next-step autoreset, and
CartPole with same-step autoreset. Every sub-environment's episodes must be the ones the
same environment plays alone, one episode after another from the same seed."""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.vector import AutoresetMode, SyncVectorEnv

import firl
import firl.minigrid as fm
from firl import Client
from firl.gym import AgentWrapper, VectorAgent, VectorAgentWrapper

SEED = 1_000_100
ENVS = 3


def flag(value: float):
    return lambda env, obs, info: [value]


def counting_act_batch(monkeypatch) -> list[int]:
    """Spies on Client.act_batch: the number of observations of each call."""
    calls: list[int] = []
    act_batch = Client.act_batch

    def spy(self, task, observations, *args, **kwargs):
        calls.append(len(observations))
        return act_batch(self, task, observations, *args, **kwargs)

    monkeypatch.setattr(Client, "act_batch", spy)
    return calls


def alone(client, task, make, seeds_and_counts, **agent_args):
    """Each environment on its own with an Agent over ActStream: reset(seed) for its first
    episode, reset() after each end (as autoreset does), `count` episodes."""
    out = []
    for seed, count in seeds_and_counts:
        env = make()
        with firl.Agent(client, task, report=False, **agent_args) as agent:
            out.append([agent.run_episode(env, seed if k == 0 else None) for k in range(count)])
    return out


def summary(r: firl.EpisodeResult):
    return (r.seed, r.steps, r.total_reward, r.terminated, r.truncated, r.success, r.skills)


def by_env(episodes, n):
    out: list[list[firl.EpisodeResult]] = [[] for _ in range(n)]
    for i, r in episodes:
        out[i].append(r)
    return out


def test_a_minigrid_vector_env_plays_as_its_envs_alone(client, minigrid_task, monkeypatch):
    task = minigrid_task["name"]
    make = lambda: gym.make(fm.ENV_ID)  # noqa: E731
    venv = SyncVectorEnv([make] * ENVS)
    assert venv.metadata["autoreset_mode"] == AutoresetMode.NEXT_STEP
    # The pool reads the door memory and unseen cells; ActBatch keeps no session, so each
    # sub-environment's encoder computes them (stateful: one each).
    agent = VectorAgent(
        client,
        task,
        minimal=fm.minimal,
        encode=[fm.MinigridObservation(memory=True) for _ in range(ENVS)],
    )
    calls = counting_act_batch(monkeypatch)
    wrapped = VectorAgentWrapper(venv, agent)
    wrapped.reset(seed=SEED)
    asking_steps = 0
    skipped: set[int] = set()
    while min(len(e) for e in by_env(wrapped.episodes, ENVS)) < 2:
        asking_steps += len(skipped) < ENVS  # a step resetting every env asks nothing
        _, _, terminated, truncated, _ = wrapped.step()
        # An env reset by this step (its previous one ended) was not asked.
        assert {i for i, d in enumerate(wrapped.decisions) if d is None} == skipped
        skipped = {i for i in range(ENVS) if terminated[i] or truncated[i]}
    wrapped.close()
    assert len(calls) == asking_steps, "one ActBatch per step"
    assert sum(calls) < asking_steps * ENVS, "envs resetting were not asked"
    played = by_env(wrapped.episodes, ENVS)
    monkeypatch.undo()
    solo = alone(
        client,
        task,
        make,
        [(SEED + i, len(played[i])) for i in range(ENVS)],
        minimal=fm.minimal,
        encode=fm.MinigridObservation(memory=True),
    )
    assert [[summary(r) for r in env] for env in played] == [
        [summary(r) for r in env] for env in solo
    ]
    assert [r.seed for r in played[0]] == [SEED] + [None] * (len(played[0]) - 1)
    wins = sum(r.success for env in played for r in env)
    assert wins >= len(wrapped.episodes) // 2, f"{wins} of {len(wrapped.episodes)}"


def test_a_same_step_autoreset_vector_env_plays_as_its_envs_alone(client, box_task, monkeypatch):
    make = lambda: gym.make("CartPole-v1", max_episode_steps=25)  # noqa: E731
    venv = SyncVectorEnv([make] * ENVS, autoreset_mode=AutoresetMode.SAME_STEP)
    calls = counting_act_batch(monkeypatch)
    wrapped = VectorAgentWrapper(venv, VectorAgent(client, "box-task", minimal=flag(1.0)))
    seeds = [7, 70, 700]
    wrapped.reset(seed=seeds)
    steps = 0
    while min(len(e) for e in by_env(wrapped.episodes, ENVS)) < 2:
        wrapped.step()
        steps += 1
        assert all(d is not None and d.skill == "box-mlp" for d in wrapped.decisions)
    assert calls == [ENVS] * steps
    played = by_env(wrapped.episodes, ENVS)
    solo = alone(
        client,
        "box-task",
        make,
        [(s, len(p)) for s, p in zip(seeds, played, strict=True)],
        minimal=flag(1.0),
    )
    assert [[summary(r) for r in env] for env in played] == [
        [summary(r) for r in env] for env in solo
    ]
    assert any(r.truncated for env in played for r in env)
    assert any(r.terminated for env in played for r in env)


def test_the_vector_wrapper_takes_your_actions_and_refuses_disabled_autoreset(client, box_task):
    venv = SyncVectorEnv([lambda: gym.make("CartPole-v1")] * 2)
    wrapped = VectorAgentWrapper(venv, VectorAgent(client, "box-task", minimal=flag(0.0)))
    with pytest.raises(firl.FailedPrecondition, match="reset"):
        wrapped.step()
    wrapped.reset(seed=3)
    wrapped.step(np.array([1, 1]))
    assert wrapped.decisions == [None, None]
    wrapped.step()
    assert [d.skill for d in wrapped.decisions] == ["box-left", "box-left"]
    disabled = SyncVectorEnv(
        [lambda: gym.make("CartPole-v1")], autoreset_mode=AutoresetMode.DISABLED
    )
    with pytest.raises(firl.InvalidArgument, match="DISABLED"):
        VectorAgentWrapper(disabled, VectorAgent(client, "box-task"))


def test_the_wrapper_plays_an_episode_as_run_episode_and_tells_of_takeovers(
    client, minigrid_task, monkeypatch
):
    task = minigrid_task["name"]
    with firl.Agent(client, task, minimal=fm.minimal, report=False) as agent:
        expected = agent.run_episode(gym.make(fm.ENV_ID), seed=SEED)
    with firl.Agent(client, task, minimal=fm.minimal, report=False) as agent:
        env = AgentWrapper(gym.make(fm.ENV_ID), agent)
        with pytest.raises(firl.FailedPrecondition, match="reset"):
            env.step()
        env.reset(seed=SEED)
        done = False
        while not done:
            _, _, terminated, truncated, info = env.step()
            assert info["firl"].skill
            done = terminated or truncated
        assert [summary(r) for r in env.episodes] == [summary(expected)]

        # Your action is executed; the agent still saw the step and is told of the takeover.
        sent = []
        step = firl.ActSession.step

        def spy(self, *args, **kwargs):
            sent.append(kwargs.get("executed_action"))
            return step(self, *args, **kwargs)

        monkeypatch.setattr(firl.ActSession, "step", spy)
        env.reset(seed=SEED)
        env.step()
        chosen = []
        for _ in range(3):  # turn left three times, whatever the agent would do
            before = env.unwrapped.agent_dir
            *_, info = env.step(0)
            chosen.append(info["firl"].action)
            assert env.unwrapped.agent_dir == (before - 1) % 4
        env.step()
        # Each step after a takeover told the server the action executed (None: its own).
        assert sent[-4:-1] == [None, *[0 if c != 0 else None for c in chosen[:2]]]
        assert sent[-1] == (0 if chosen[2] != 0 else None)
        assert any(c != 0 for c in chosen)
