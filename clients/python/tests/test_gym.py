"""The gymnasium agent over ActStream and the recorder, on two real environments:
gymnasium's CartPole with the numpy-made box skills, and the Minigrid OpenDoors task with the
server's built-in pool."""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import pytest

import firl
import firl.minigrid as fm
from box_skills import action, margin
from firl import acting


def flag(value: float):
    return lambda env, obs, info: [value]


def test_agent_plays_cartpole_with_the_box_skills(client, nets, box_task):
    env = gym.make("CartPole-v1")
    checked = 0
    with firl.Agent(client, "box-task", minimal=flag(1.0)) as agent:
        for seed in (1, 2, 3):
            obs, info = env.reset(seed=seed)
            agent.reset()
            done = False
            while not done:
                a = agent.act(env, obs, info)
                assert agent.last.skill == "box-mlp"
                if margin(nets["mlp"], obs) > 1e-4:  # the server computes in f32 too
                    assert a == action(nets["mlp"], obs)
                    checked += 1
                obs, _, terminated, truncated, info = env.step(a)
                done = terminated or truncated
    assert checked > 20


def test_episodes_switch_controller_only_at_their_start(client, box_task):
    env = gym.make("CartPole-v1")
    with firl.Agent(client, "box-task", minimal=flag(1.0)) as agent:
        obs, info = env.reset(seed=4)
        agent.reset()
        agent.act(env, obs, info)
        before = agent.last.controller_version
        refit = client.fit("box-task", progress=False)
        assert refit.controller_version == before + 1
        obs, *_ = env.step(0)
        agent.act(env, obs, info)
        assert agent.last.controller_version == before  # same episode, same controller
        result = agent.run_episode(env, seed=5)
        assert result.steps > 0 and agent.last.controller_version == refit.controller_version


def test_play_reports_each_episode(client, box_task):
    env = gym.make("CartPole-v1")
    with firl.Agent(client, "box-task", minimal=flag(0.0)) as agent:
        results = firl.play(env, agent, seeds=[10, 11], max_steps=15)
    # Flag 0 selects box-left, which always pushes left: the pole falls within 15 steps or not.
    assert [r.seed for r in results] == [10, 11]
    for r in results:
        assert set(r.skills) == {"box-left"} and len(r.skills) == r.steps <= 15
        assert r.total_reward == r.steps  # CartPole pays 1 per step


def test_recorder_turns_an_episode_into_a_demonstration(client, nets, box_task):
    env = gym.make("CartPole-v1")
    recorder = firl.Recorder(env, minimal=flag(1.0))
    policy = lambda env, obs, info: action(nets["mlp"], obs)  # noqa: E731
    recording = recorder.record(policy, seed=21)
    first_obs, _ = gym.make("CartPole-v1").reset(seed=21)
    np.testing.assert_array_equal(recording.steps[0].observation, first_obs)
    assert recording.steps[0].action == action(nets["mlp"], first_obs)
    assert all(s.minimal == [1.0] for s in recording.steps)
    assert recording.total_reward == len(recording) and (
        recording.terminated or recording.truncated
    )
    uploaded = recorder.upload(client, "box-task")
    assert uploaded.steps == len(recording)
    assert uploaded.id in {d.id for d in client.list_demonstrations("box-task")}
    client.delete_demonstration("box-task", uploaded.id)

    scripted = recorder.record([0, 1, 1], seed=22)  # a script stops when it runs out
    assert [s.action for s in scripted.steps] == [0, 1, 1]
    with pytest.raises(RuntimeError, match="call reset"):
        firl.Recorder(env).step(0)


def test_prompt_policy_reads_actions_by_name_prefix_or_index():
    env = fm.OpenDoorsEnv()
    env.reset(seed=0)
    answers = iter(["x", "for", "5", "le"])
    shown = []
    policy = firl.prompt_policy(
        ["left", "right", "forward", "pickup", "drop", "toggle", "done"],
        show=shown.append,
        ask=lambda _: next(answers),
    )
    assert policy(env, None, {}) == 2  # "x" refused, then "for"
    assert "not one of the actions" in shown[1] and "\n" in shown[0]  # the text grid
    assert policy(env, None, {}) == 5
    assert policy(env, None, {}) == 0


def test_agent_plays_minigrid_sending_only_the_image(client, minigrid_task, monkeypatch):
    sent = []
    step = acting.ActSession.step

    def spy(self, observation, minimal=(), features=(), **kwargs):
        n = len(np.asarray(observation).reshape(-1))
        sent.append((n, list(minimal), kwargs["episode_start"], kwargs["grid_size"]))
        return step(self, observation, minimal, features, **kwargs)

    monkeypatch.setattr(acting.ActSession, "step", spy)
    env = gym.make(fm.ENV_ID)
    with firl.Agent(client, minigrid_task["name"], minimal=fm.minimal) as agent:
        results = firl.play(env, agent, seeds=range(1_000_000, 1_000_030))
    assert {n for n, *_ in sent} == {147}
    # The grid side goes with each episode's first step only.
    assert [grid for _, _, start, grid in sent if start] == [9] * 30
    assert {grid for _, _, start, grid in sent if not start} == {0}
    assert all(len(m) == 3 for _, m, _, _ in sent)
    wins = sum(r.success for r in results)
    # The unseen-cell pool measured 96.4% on 500 episodes (README "Python client").
    assert wins >= 26, f"{wins}/30 successes"
    assert all(r.steps <= 28 for r in results)
