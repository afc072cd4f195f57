"""A scripted demonstrator for OpenDoors: an exact breadth-first planner over the Minigrid
state (position, heading, which doors are open, progress), as firl's instructor
(src/env/instructor.rs) plans over its own world. It finds the shortest action sequence that
completes the episode without ever opening a door out of order."""

from __future__ import annotations

from collections import deque
from typing import Any

from minigrid.core.actions import Actions
from minigrid.core.world_object import Door

from ..errors import FailedPrecondition

# (x, y, heading, open doors as a bit mask, targets opened in order)
State = tuple[int, int, int, int, int]

DIR_TO_VEC = ((1, 0), (0, 1), (-1, 0), (0, -1))
# Tie-breaking order as firl's instructor: pickup, drop and done never help.
PLAN_ACTIONS = (Actions.left, Actions.right, Actions.forward, Actions.toggle)


def plan(env: Any) -> list[int] | None:
    """The shortest action list completing `env`'s OpenDoors episode from its current state
    (an OpenDoorsEnv, wrapped or not), or None when none exists. The step limit is not
    applied; compare the length with `env.unwrapped.steps_remaining`."""
    e = env.unwrapped
    doors = [
        ((x, y), obj)
        for y in range(e.height)
        for x in range(e.width)
        if isinstance(obj := e.grid.get(x, y), Door)
    ]
    index_of = {pos: k for k, (pos, _) in enumerate(doors)}
    targets = [index_of[p] for p in e.targets]
    all_targets = sum(1 << d for d in targets)
    open_mask = sum(1 << k for k, (_, door) in enumerate(doors) if door.is_open)
    start: State = (
        int(e.agent_pos[0]),
        int(e.agent_pos[1]),
        int(e.agent_dir),
        open_mask,
        int(e.progress),
    )

    def is_goal(state: State) -> bool:
        return state[4] == len(targets) and state[3] & all_targets == all_targets

    def walkable(x: int, y: int, mask: int) -> bool:
        if (x, y) in index_of:
            return bool(mask >> index_of[(x, y)] & 1)
        return e.grid.get(x, y) is None

    if is_goal(start):
        return []
    parent: dict[State, tuple[State, int] | None] = {start: None}
    queue = deque([start])
    while queue:
        s = queue.popleft()
        x, y, d, mask, progress = s
        for action in PLAN_ACTIONS:
            if action == Actions.left:
                n = (x, y, (d + 3) % 4, mask, progress)
            elif action == Actions.right:
                n = (x, y, (d + 1) % 4, mask, progress)
            else:
                fx, fy = x + DIR_TO_VEC[d][0], y + DIR_TO_VEC[d][1]
                if not (0 <= fx < e.width and 0 <= fy < e.height):
                    continue
                if action == Actions.forward:
                    if not walkable(fx, fy, mask):
                        continue
                    n = (fx, fy, d, mask, progress)
                else:
                    door = index_of.get((fx, fy))
                    if door is None or doors[door][1].is_locked:
                        continue  # nothing to toggle, or a key would be needed
                    bit = 1 << door
                    if mask & bit:
                        n = (x, y, d, mask & ~bit, progress)
                    else:
                        k = targets.index(door) if door in targets else None
                        if k is None or k > progress:
                            continue  # out of order or a distractor: the episode would fail
                        n = (x, y, d, mask | bit, progress + (k == progress))
            if n in parent:
                continue
            parent[n] = (s, int(action))
            if is_goal(n):
                path = []
                step = parent[n]
                while step is not None:
                    n, a = step
                    path.append(a)
                    step = parent[n]
                return path[::-1]
            queue.append(n)
    return None


class Demonstrator:
    """A callable policy (env, obs, info) -> action that follows the shortest plan, replanning
    from the current state at every step (so it also takes over a half-played episode).
    Raises RuntimeError in an episode it cannot complete."""

    def __repr__(self) -> str:
        return "Demonstrator()"

    def __call__(self, env: Any, obs: Any = None, info: dict[str, Any] | None = None) -> int:
        actions = plan(env)
        if not actions:
            raise FailedPrecondition("the OpenDoors episode cannot be completed from this state")
        return actions[0]


def solvable(env: Any) -> bool:
    """Whether the current episode can be completed within its remaining steps."""
    actions = plan(env)
    return actions is not None and len(actions) <= env.unwrapped.steps_remaining
