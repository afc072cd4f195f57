"""The Minigrid OpenDoors task against firl's own: the same observations, rewards, endings,
door memory and unseen-cell counts step by step (`firl env replay` on the episode's layout),
the same episode distribution (`firl env stats`), and the task's rules."""

from __future__ import annotations

import json
import re

import gymnasium as gym
import numpy as np
import pytest
from minigrid.core.actions import Actions

import firl.minigrid as fm
from conftest import run_firl

ORDERS = {3: ("red", "blue", "yellow"), 4: ("red", "blue", "yellow", "green")}


def play_python(env, seed, actions, encoder):
    """States after reset and after each action until the episode ends: (obs, raw memory and
    counts, reward, done)."""
    obs, info = env.reset(seed=seed)
    encoder.reset()
    values = encoder(env, obs, info)
    states = [(values[:147], values[147:171], values[171:], 0.0, False)]
    for a in actions:
        obs, reward, terminated, truncated, info = env.step(a)
        values = encoder(env, obs, info)
        done = terminated or truncated
        states.append((values[:147], values[147:171], values[171:], reward, done))
        if done:
            break
    return states


def replay_firl(tmp_path, layout, actions):
    path = tmp_path / "layout.json"
    path.write_text(json.dumps(layout))
    names = ",".join(Actions(a).name for a in actions)
    lines = run_firl("env", "replay", "--layout", str(path), "--actions", names).splitlines()
    return [json.loads(line) for line in lines]


@pytest.mark.parametrize("doors", [3, 4])
def test_episodes_step_exactly_as_firls(tmp_path, doors):
    rng = np.random.default_rng(doors)
    encoder = fm.MinigridObservation(memory=True)
    compared = rewards = 0
    for seed in range(12):
        env = fm.OpenDoorsEnv(order=ORDERS[doors])
        env.reset(seed=seed)
        layout = env.layout()
        plan = fm.plan(env) or []
        # The planner's episode, then random play (wrong doors, timeouts, walls, pickups).
        random_actions = rng.choice(
            7, size=env.max_steps, p=[0.2, 0.2, 0.3, 0.05, 0.05, 0.15, 0.05]
        )
        for actions in (plan, [int(a) for a in random_actions]):
            ours = play_python(env, seed, actions, encoder)
            theirs = replay_firl(tmp_path, layout, actions[: len(ours) - 1])
            assert len(theirs) == len(ours)
            for t, (mine, firls) in enumerate(zip(ours, theirs, strict=True)):
                image, memory, unseen, reward, done = mine
                where = f"seed {seed}, step {t}"
                assert [int(v) for v in image] == firls["obs"], where
                assert [int(v) for v in memory] == firls["door_memory"], where
                assert [int(v) for v in unseen] == firls["unseen_cells"], where
                assert (reward, done) == (firls["reward"], firls["done"]), where
                rewards += reward != 0
            compared += len(ours)
    assert compared > 400 and rewards > 30


def test_episode_distribution_matches_firls():
    out = run_firl(
        "env", "stats", "--order", "red,blue,yellow", "--episodes", "10000", "--seed", "0"
    )
    firl_share = float(re.search(r"optimum success: ([\d.]+)%", out).group(1)) / 100
    firl_mean = float(re.search(r"optimal length: mean ([\d.]+)", out).group(1))
    env = gym.make(fm.ENV_ID)
    lengths, within = [], 0
    episodes = 2000
    headings = np.zeros(4)
    cells = np.zeros((9, 9))
    for seed in range(episodes):
        env.reset(seed=seed)
        e = env.unwrapped
        headings[e.agent_dir] += 1
        cells[e.agent_pos] += 1
        for pos in e.targets:
            cells[pos] += 1
        plan = fm.plan(env)
        if plan is not None:
            lengths.append(len(plan))
            within += len(plan) <= 28
    # Optimal lengths have a standard deviation of about 4 steps: 4 standard errors of the
    # difference of the two means are about 0.4 steps.
    assert abs(np.mean(lengths) - firl_mean) < 0.4, (np.mean(lengths), firl_mean)
    assert abs(within / episodes - firl_share) < 0.02, (within / episodes, firl_share)
    # Uniform headings, and every interior cell drawn for a door or the agent (4 of 49 cells
    # per episode: about 163 each, binomial standard deviation about 12).
    assert np.all(np.abs(headings - episodes / 4) < 100), headings
    inner = cells[1:8, 1:8]
    assert cells.sum() == inner.sum() and np.all(np.abs(inner - 4 * episodes / 49) < 60), inner


def test_episodes_are_seeded_and_laid_out_as_the_task_says():
    env = fm.OpenDoorsEnv(order=ORDERS[4])
    layouts = []
    for seed in range(50):
        obs, info = env.reset(seed=seed)
        assert info == {"success": False, "progress": 0}
        lay = env.layout()
        layouts.append(json.dumps(lay))
        cells = [tuple(d["pos"]) for d in lay["doors"]] + [tuple(lay["agent"]["pos"])]
        assert len(set(cells)) == 5 and all(1 <= c <= 7 for xy in cells for c in xy)
        colour_at = {tuple(d["pos"]): d["color"] for d in lay["doors"]}
        assert [colour_at[p] for p in env.targets] == list(ORDERS[4])
        assert all(d["state"] == "closed" for d in lay["doors"])
        assert env.max_steps == 35 and env.minimal_obs() == [0.0] * 4
    assert len(set(layouts)) == 50
    again = fm.OpenDoorsEnv(order=ORDERS[4])
    again.reset(seed=7)
    assert json.dumps(again.layout()) == layouts[7]
    assert fm.OpenDoorsEnv().max_steps == 28


def face(env, pos):
    """Puts the agent beside the door at `pos`, facing it (a test shortcut; the step rules
    are unchanged)."""
    x, y = pos
    for ax, ay, d in ((x - 1, y, 0), (x + 1, y, 2), (x, y - 1, 1), (x, y + 1, 3)):
        if env.grid.get(ax, ay) is None and 0 < ax < env.width - 1 and 0 < ay < env.height - 1:
            env.agent_pos, env.agent_dir = (ax, ay), d
            return
    raise AssertionError(f"no free cell beside {pos}")


def test_rewards_follow_the_order():
    env = fm.OpenDoorsEnv()
    env.reset(seed=3)
    red, blue, yellow = env.targets
    face(env, red)
    assert env.step(Actions.toggle)[1:4] == (1.0, False, False)
    assert env.minimal_obs() == [1.0, 0.0, 0.0]
    assert env.step(Actions.toggle)[1] == 0.0  # closing
    assert env.step(Actions.toggle)[1:3] == (0.0, False)  # re-opening a rewarded door
    face(env, yellow)
    _, reward, terminated, _, info = env.step(Actions.toggle)  # out of order
    assert (reward, terminated, info["success"]) == (-1.0, True, False)

    env.reset(seed=3)
    for pos in (red, blue):
        face(env, pos)
        env.step(Actions.toggle)
    face(env, yellow)
    _, reward, terminated, truncated, info = env.step(Actions.toggle)
    assert (reward, terminated, truncated, info) == (
        1.0,
        True,
        False,
        {"success": True, "progress": 3},
    )


def test_distractors_punish_and_the_limit_truncates():
    env = fm.OpenDoorsEnv(order=("red",), distractors=2)
    env.reset(seed=1)
    others = [d for d in env.layout()["doors"] if tuple(d["pos"]) not in env.targets]
    assert len(others) == 2 and env.max_steps == 14
    face(env, tuple(others[0]["pos"]))
    assert env.step(Actions.toggle)[1:3] == (-1.0, True)
    env.reset(seed=1)
    ends = [env.step(Actions.left)[3] for _ in range(env.max_steps)]
    assert ends == [False] * 13 + [True]


def test_bad_task_options_name_the_field():
    with pytest.raises(ValueError, match=r"order\[1\]: 'pink'"):
        fm.OpenDoorsEnv(order=("red", "pink"))
    with pytest.raises(ValueError, match=r"order\[1\]: red is listed twice"):
        fm.OpenDoorsEnv(order=("red", "red"))
    with pytest.raises(ValueError, match="distractors"):
        fm.OpenDoorsEnv(order=ORDERS[4], distractors=3)
