"""Outcomes and rollout from Python: Agent/play report every episode (ActStream and unary),
retries are not counted twice, bad reports name the field, and a canary rollout routes by
episode id and is promoted or rolled back by hand."""

from __future__ import annotations

import grpc
import gymnasium as gym
import numpy as np
import pytest

import firl
from box_skills import observations


def flag(value: float):
    return lambda env, obs, info: [value]


def stats_of(client, task: str, version: int):
    for v in client.task_stats(task):
        if v.version == version:
            return v
    raise AssertionError(f"no version {version} in the stats of {task}")


def fitted_box_task(client, nets, name: str, rollout=None) -> None:
    """A task over the box skills (see conftest's box_task) fitted once, with `rollout`."""
    client.create_task(
        name, ["box-left", "box-mlp"], observation="minimal", fit={"seed": 3}, rollout=rollout
    )
    obs = observations(np.random.default_rng(11), nets["mlp"], want=1, n=16)
    steps = [(o, 0, float(k == 7), [0.0]) for k, o in enumerate(obs[:8])]
    steps += [(o, 1, float(k == 7), [1.0]) for k, o in enumerate(obs[8:])]
    client.upload_demonstration(name, steps)
    client.fit(name, progress=False)


@pytest.mark.parametrize("unary", [False, True])
def test_agent_and_play_report_every_episode_for_the_version_that_acted(client, box_task, unary):
    version = client.get_task("box-task").controller_version
    before = stats_of(client, "box-task", version).stats
    env = gym.make("CartPole-v1")
    with firl.Agent(client, "box-task", minimal=flag(1.0), unary=unary) as agent:
        results = firl.play(env, agent, seeds=range(20, 26), max_steps=40)
    after = stats_of(client, "box-task", version)
    assert after.role == "live"
    s = after.stats
    assert s.episodes - before.episodes == len(results)
    assert s.successes - before.successes == sum(r.success for r in results)
    steps = sum(r.steps for r in results)
    assert s.mean_steps * s.episodes - before.mean_steps * before.episodes == pytest.approx(steps)
    assert 0 <= s.success_low <= s.success_rate <= s.success_high <= 1


def test_a_retried_report_is_not_counted_again_and_bad_ones_name_the_field(client, box_task):
    version = client.get_task("box-task").controller_version
    first = client.report_episode(
        "box-task", version, "py-retry-1", success=True, total_return=1.5, steps=7
    )
    again = client.report_episode(
        "box-task", version, "py-retry-1", success=True, total_return=1.5, steps=7
    )
    assert first.recorded and not again.recorded
    assert again.stats.episodes == first.stats.episodes
    for kwargs, field in [
        ({"total_return": float("nan")}, "episode.total_return"),
        ({"steps": 0}, "episode.steps"),
        ({"episode_id": "no/slashes"}, "episode.episode_id"),
        ({"controller_version": 999}, "controller_version"),
    ]:
        args = {
            "controller_version": version,
            "episode_id": "py-bad",
            "success": True,
            "total_return": 1.0,
            "steps": 3,
        }
        args.update(kwargs)
        with pytest.raises(firl.FirlError) as e:
            client.report_episode("box-task", **args)
        assert field in e.value.message, e.value.message
    # On a stream: an end with no episode in progress is refused before it is sent.
    with client.session("box-task") as session:
        with pytest.raises(RuntimeError):
            session.end_episode(success=True, total_return=1.0, steps=1)
        session.step(np.zeros(4, dtype=np.float32), [1.0], episode_id="py-stream-1")
        assert session.end_episode(success=False, total_return=0.0, steps=1)
        session.step(np.zeros(4, dtype=np.float32), [1.0], episode_id="py-stream-1")
        assert not session.end_episode(success=False, total_return=0.0, steps=1)


def test_a_canary_routes_by_episode_id_and_the_operator_promotes_and_rolls_back(client, nets):
    fitted_box_task(
        client,
        nets,
        "box-canary",
        rollout={"mode": "canary", "canary_share": 1.0, "min_episodes": 5},
    )
    assert client.get_task("box-canary").controller_version == 1
    job = client.fit("box-canary", progress=False)
    task = client.get_task("box-canary")
    assert (
        (task.controller_version, task.candidate_version) == (1, job.controller_version) == (1, 2)
    )
    assert task.spec.rollout.mode == firl.pb.ROLLOUT_MODE_CANARY
    assert task.decisions[-1].kind == "candidate"
    # With a share of 1 every new episode acts with the candidate; a named version still wins.
    x = np.zeros(4, dtype=np.float32)
    assert client.act("box-canary", x, [1.0], episode_id="py-e1").controller_version == 2
    assert client.act("box-canary", x, [1.0]).controller_version == 1
    assert (
        client.act(
            "box-canary", x, [1.0], controller_version=1, episode_id="py-e1"
        ).controller_version
        == 1
    )
    with client.unary_session("box-canary") as session:
        assert session.step(x, [1.0]).controller_version == 2
        assert session.step(x, [1.0]).controller_version == 2
        assert session.end_episode(success=True, total_return=1.0, steps=2)
    assert stats_of(client, "box-canary", 2).stats.episodes == 1
    # The operator's calls.
    task = client.promote("box-canary")
    assert (task.controller_version, task.candidate_version) == (2, 0)
    assert task.decisions[-1].by == "operator"
    task = client.rollback("box-canary", to_version=1)
    assert task.controller_version == 1 and list(task.rejected_versions) == [2]
    roles = {v.version: v.role for v in client.task_stats("box-canary")}
    assert roles == {1: "live", 2: "rejected"}
    task = client.set_rollout("box-canary", "shadow")
    assert task.spec.rollout.mode == firl.pb.ROLLOUT_MODE_SHADOW
    with pytest.raises(ValueError, match="rollout.mode"):
        client.set_rollout("box-canary", "sometimes")
    with pytest.raises(firl.FirlError) as e:
        client.set_rollout("box-canary", {"mode": "canary", "canary_share": 1.5})
    assert (
        e.value.code == grpc.StatusCode.INVALID_ARGUMENT
        and "rollout.canary_share" in e.value.message
    )


def test_a_takeover_in_a_successful_episode_becomes_a_correction_demonstration(client, nets):
    """CartPole through the box skills: a task reading flag 0 acts as box-left; a person who
    takes over every step with box-mlp's action (and succeeds by the environment's own
    measure, here: the episode ran its 10 steps) leaves a correction demonstration with the
    executed actions and rewards."""
    client.create_task(
        "box-corrections",
        ["box-left", "box-mlp"],
        observation="minimal",
        fit={"seed": 3},
        learn_from_corrections=True,
    )
    obs = observations(np.random.default_rng(11), nets["mlp"], want=1, n=16)
    steps = [(o, 0, float(k == 7), [0.0]) for k, o in enumerate(obs[:8])]
    steps += [(o, 1, float(k == 7), [1.0]) for k, o in enumerate(obs[8:])]
    client.upload_demonstration("box-corrections", steps)
    client.fit("box-corrections", progress=False)

    env = gym.make("CartPole-v1")
    with firl.Agent(client, "box-corrections", minimal=flag(0.0), report=False) as agent:
        result = agent.run_episode(
            env, seed=3, max_steps=10, takeover=lambda env, obs, info, decision: 1
        )
        # CartPole pays 1 a step and 10 steps did not end it: success by `info`.
        result.info["success"] = True
        assert agent.end_episode(result)
        demo_id, refused = agent._session.last_correction
    assert refused == "" and demo_id > 0
    kept = [d for d in client.list_demonstrations("box-corrections") if d.correction]
    assert [d.id for d in kept] == [demo_id]
    assert kept[0].steps == result.steps and kept[0].total_reward == result.total_reward
    client.delete_demonstration("box-corrections", demo_id)
    assert not [d for d in client.list_demonstrations("box-corrections") if d.correction]


def test_set_fit_replaces_the_fit_settings_and_names_a_bad_field(client, box_task):
    """SetFit: a task's fit settings change after creation (they could not), by the names
    `task create --loss` takes, and an out-of-range value is refused naming its field."""
    client.create_task("box-setfit", ["box-left", "box-mlp"], observation="minimal")
    task = client.set_fit("box-setfit", {"loss": "plain", "max_epochs": 300})
    assert task.spec.fit.loss == firl.pb.LOSS_PLAIN
    assert task.spec.fit.max_epochs == 300
    with pytest.raises(firl.InvalidArgument, match="fit.learning_rate"):
        client.set_fit("box-setfit", {"learning_rate": 2.0})
    assert client.get_task("box-setfit").spec.fit.max_epochs == 300


def test_act_skill_serves_one_skill_without_a_task(client, box_task, nets):
    """ActSkill: a skill of the library answers as a policy, with the same actions as a
    forward pass of its network; a batch in one call; a bad observation names its field."""
    from box_skills import action

    rng = np.random.default_rng(5)
    xs = [rng.uniform(-1, 1, 4).astype(np.float32) for _ in range(6)]
    got = client.act_skill_batch("box-mlp", xs)
    assert got == [action(nets["mlp"], x) for x in xs]
    assert client.act_skill("box-mlp", xs[0]) == got[0]
    with pytest.raises(firl.InvalidArgument, match=r"observations\[0\]\.observation"):
        client.act_skill("box-mlp", [0.0, 1.0])
