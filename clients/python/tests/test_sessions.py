"""The server's sessions: a Minigrid client sends only the 147 image values and the server
computes the door memory and unseen-cell counts the built-in (unseen-cell) pool reads, in an
ActStream session, in unary Act chaining `session_state`, and at a demonstration's upload.

The reference is the client-side record: `MinigridObservation(memory=True)` computes the same
values from the env's true pose (test_minigrid.py checks them against firl's own), sent in
full (175 values) on a second session in lockstep with the one under test.
"""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import pytest

import firl
import firl.minigrid as fm
from conftest import fitted_door_task

HELD_OUT = 1_000_000


class Reference:
    """Decisions from the client-side record, sent in full on an ActStream of its own."""

    def __init__(self, client, task: str):
        self.session = client.session(task)
        self.encoder = fm.MinigridObservation(memory=True)
        self.returned: int | None = None

    def decide(self, env, obs, executed: int | None) -> int:
        """The action for `obs`; `executed` is the action executed after the previous step
        (None: `obs` starts an episode)."""
        start = executed is None
        if start:
            self.encoder.reset()
        decision = self.session.step(
            self.encoder(env, obs),
            fm.minimal(env),
            episode_start=start,
            grid_size=firl.grid_size_of(env),
            # The server reckons the pose even from a full record (see the lead's report).
            executed_action=None if start or executed == self.returned else executed,
        )
        self.returned = decision.action
        return decision.action


class Lockstep:
    """A takeover hook for Agent.run_episode that compares each of the agent's decisions
    with the reference's on the same observation; `wander(step)` (the step's index in its
    episode) may return the action a person takes over with instead."""

    def __init__(self, reference: Reference, wander=lambda step: None):
        self.reference = reference
        self.wander = wander
        self.steps = self.agree = 0
        self.actions: list[int] = []
        self._executed: int | None = None
        self._step = 0

    def new_episode(self) -> None:
        self._executed = None
        self._step = 0

    def __call__(self, env, obs, info, decision):
        expected = self.reference.decide(env, obs, self._executed)
        self.steps += 1
        self.agree += decision.action == expected
        taken = self.wander(self._step)
        self._step += 1
        self._executed = decision.action if taken is None else taken
        self.actions.append(self._executed)
        return taken


def play_lockstep(agent, env, hook: Lockstep, seeds) -> list[firl.EpisodeResult]:
    results = []
    for seed in seeds:
        hook.new_episode()
        results.append(agent.run_episode(env, seed, takeover=hook))
    return results


def test_the_servers_record_gives_the_actions_of_the_client_side_record(client, minigrid_task):
    task = minigrid_task["name"]
    env = gym.make(fm.ENV_ID)
    hook = Lockstep(Reference(client, task))
    with firl.Agent(client, task, minimal=fm.minimal) as agent:
        results = play_lockstep(agent, env, hook, range(HELD_OUT, HELD_OUT + 40))
    # Measured: 730 of 730 steps agree here; 18,957 of 18,957 over 1,000 3-door episodes and
    # 25,688 of 25,688 over 1,000 4-door ones (README "Python client").
    assert hook.steps > 600 and hook.agree == hook.steps, f"{hook.agree}/{hook.steps}"
    assert sum(r.success for r in results) >= 36


def test_grid_size_comes_from_the_env(client):
    """On a 12×12 grid the unseen-cell counts need the grid side: the agent sends it from
    env.unwrapped.width. Sent as 0 (the server's 9), the server's reckoned pose leaves the
    grid it assumes."""
    task = fitted_door_task(client, "minigrid-3-size-12", size=12)["name"]
    env = gym.make(fm.ENV_ID, size=12)
    assert firl.grid_size_of(env) == 12
    hook = Lockstep(Reference(client, task))
    with firl.Agent(client, task, minimal=fm.minimal) as agent:
        play_lockstep(agent, env, hook, range(HELD_OUT, HELD_OUT + 40))
    # Measured 1,141 of 1,154: on a larger room the interior is placed later, and until
    # then the server's counts are a mean over where it may lie.
    assert hook.steps > 1000 and hook.agree >= 0.97 * hook.steps, f"{hook.agree}/{hook.steps}"

    with firl.Agent(client, task, minimal=fm.minimal, grid_size=0) as agent:
        with pytest.raises(firl.FirlError) as e:  # measured: 16 of these 40 episodes
            for seed in range(HELD_OUT, HELD_OUT + 40):
                agent.run_episode(env, seed)
    assert e.value.code_name == "INVALID_ARGUMENT" and "left a 9x9 grid" in e.value.message


def test_unary_act_chaining_session_state_acts_as_act_stream(client, minigrid_task):
    task = minigrid_task["name"]
    env = gym.make(fm.ENV_ID)
    played = {}
    for unary in (False, True):
        hook = Lockstep(Reference(client, task))
        with firl.Agent(client, task, minimal=fm.minimal, unary=unary) as agent:
            results = play_lockstep(agent, env, hook, range(HELD_OUT, HELD_OUT + 20))
            state = agent.last.session_state
        played[unary] = (hook.actions, [(r.steps, r.total_reward, r.skills) for r in results])
        assert hook.steps > 300
        if unary:
            assert 0 < len(state) < 4096  # "at most a few KB"
        else:
            assert state == b""  # ActStream keeps the record itself
    assert played[True] == played[False]  # measured: 361 steps, each agreeing with the reference


def test_a_unary_episode_keeps_its_controller(client):
    task = fitted_door_task(client, "minigrid-3-refit")["name"]
    env = gym.make(fm.ENV_ID)
    obs, _ = env.reset(seed=HELD_OUT)
    with client.unary_session(task) as session:
        first = session.step(fm.image(env, obs), fm.minimal(env), episode_start=True)
        assert first.controller_version == 1
        assert client.fit(task, progress=False).controller_version == 2
        obs, *_ = env.step(first.action)
        assert session.step(fm.image(env, obs), fm.minimal(env)).controller_version == 1
        obs, _ = env.reset(seed=HELD_OUT + 1)
        again = session.step(fm.image(env, obs), fm.minimal(env), episode_start=True)
        assert again.controller_version == 2


def test_executed_action_is_honoured(client, minigrid_task):
    """A person takes over for four steps in every eight (random turns and moves): told the
    executed actions, the server's record stays the client-side one; not told, it drifts."""
    task = minigrid_task["name"]
    env = gym.make(fm.ENV_ID)
    seeds = range(30)
    rng = np.random.default_rng(3)
    person = [int(a) for a in rng.choice([0, 1, 2, 2], size=40)]

    def wander(step):
        return person[step % 40] if (step // 4) % 2 else None

    told = Lockstep(Reference(client, task), wander)
    with firl.Agent(client, task, minimal=fm.minimal) as agent:
        play_lockstep(agent, env, told, seeds)
    # Measured: 840 of 840 steps agree.
    assert told.steps > 600 and told.agree == told.steps, f"{told.agree}/{told.steps}"

    # The same episodes, the agent's actions (taken over the same way) not reported.
    untold_steps = untold_agree = errors = 0
    reference = Reference(client, task)
    for seed in seeds:
        obs, info = env.reset(seed=seed)
        executed = None
        with client.session(task) as session:
            for step in range(env.unwrapped.max_steps):
                expected = reference.decide(env, obs, executed)
                try:
                    d = session.step(fm.image(env, obs), fm.minimal(env), episode_start=step == 0)
                except firl.FirlError as e:
                    assert "left a 9x9 grid" in e.message
                    errors += 1
                    break
                untold_steps += 1
                untold_agree += d.action == expected
                taken = wander(step)
                executed = d.action if taken is None else taken
                obs, _, terminated, truncated, info = env.step(executed)
                if terminated or truncated:
                    break
    # Measured: 596 of 758 steps agree, 8 of 30 episodes end in an error.
    assert errors >= 4 and untold_agree < 0.9 * untold_steps, (untold_agree, untold_steps)


def test_a_147_value_demonstration_fits_as_the_client_side_record_does(client, minigrid_task):
    recording, uploaded = minigrid_task["recording"], minigrid_task["uploaded"]
    assert {len(s.observation) for s in recording.steps} == {147}
    assert recording.grid_size == 9 and uploaded.steps == len(recording)
    # The same episode with the client-side record (175 values a step), same fit seed.
    twin = fitted_door_task(client, "minigrid-3-175", encode=fm.MinigridObservation(memory=True))
    assert {len(s.observation) for s in twin["recording"].steps} == {175}
    mine = client.get_controller(minigrid_task["name"])
    theirs = client.get_controller(twin["name"])
    assert mine.final_loss == theirs.final_loss and mine.epochs == theirs.epochs
    assert mine.matched_fraction == theirs.matched_fraction > 0.9


def test_bad_session_input_is_refused_naming_the_field(client, minigrid_task, box_task):
    task = minigrid_task["name"]
    env = gym.make(fm.ENV_ID)
    obs, _ = env.reset(seed=5)
    image, s_m = fm.image(env, obs), fm.minimal(env)
    first = client.act(task, image, s_m)
    assert first.session_state

    def refused(call, field):
        with pytest.raises(firl.FirlError) as e:
            call()
        assert e.value.code_name == "INVALID_ARGUMENT", e.value
        assert e.value.message.startswith(f"{field}: "), e.value.message

    refused(lambda: client.act(task, image, s_m, session_state=b"\x01not a state"), "session_state")
    refused(
        lambda: client.act(task, image, s_m, session_state=first.session_state[:9]), "session_state"
    )
    refused(lambda: client.act(task, image, s_m, grid_size=40), "grid_size")
    refused(
        lambda: client.act(task, image, s_m, session_state=first.session_state, executed_action=9),
        "executed_action",
    )
    with client.session(task) as session:
        refused(lambda: session.step(image, s_m, episode_start=True, grid_size=40), "grid_size")
    steps = [
        (s.observation, s.action, s.reward, s.minimal) for s in minigrid_task["recording"].steps
    ]
    refused(lambda: client.upload_demonstration(task, steps, grid_size=40), "grid_size")
    # A pool that reads no record keeps no state.
    refused(
        lambda: client.act("box-task", [0.0] * 4, [1.0], session_state=first.session_state),
        "session_state",
    )
    # Refused before sending.
    with pytest.raises(ValueError, match="grid_size: -1"):
        client.act(task, image, s_m, grid_size=-1)
    with firl.Agent(client, task, minimal=fm.minimal) as agent:
        with pytest.raises(RuntimeError, match="override: no act"):
            agent.override(2)
