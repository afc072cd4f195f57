"""OpenDoors on the real Farama Minigrid: firl's OpenDoors task (src/env/task.rs) as a
MiniGridEnv, with the same episode distribution, rewards and step limit.

An episode: an n×n grid with MiniGrid's outer wall; the target doors (closed) at distinct
uniformly random interior cells, then `distractors` closed doors of other colours, then the
agent at another random cell with a random heading. Opening the next door in order pays +1;
opening any other door (out of order or a distractor) pays -1 and ends the episode;
re-opening a door already rewarded pays 0. The episode succeeds (and ends) when every target
door has been opened in order and is open. It is truncated after (N+1)·(n-2) steps (28 for
three doors on 9×9). Episodes are drawn from the env's seeded generator, `reset(seed=...)`,
so they are reproducible; they are not the same episodes as firl's own generator (ChaCha8)
draws for a seed, only the same distribution.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any, SupportsFloat

from minigrid.core.actions import Actions
from minigrid.core.grid import Grid
from minigrid.core.mission import MissionSpace
from minigrid.core.world_object import Door
from minigrid.minigrid_env import MiniGridEnv

from ..errors import InvalidArgument

COLORS = ("red", "green", "blue", "purple", "yellow", "grey")
MAX_DOORS = len(COLORS)

FEATURE_NAMES = (
    "door_open.red",
    "door_open.green",
    "door_open.blue",
    "door_open.purple",
    "door_open.yellow",
    "door_open.grey",
    "agent_x",
    "agent_y",
    "agent_dir",
    "carrying",
    "step_fraction",
)


def max_steps(doors: int, size: int) -> int:
    """The step limit of an OpenDoors task with `doors` targets on a size×size grid."""
    return (doors + 1) * (size - 2)


class OpenDoorsEnv(MiniGridEnv):
    """Open the doors of `order` in sequence (firl's OpenDoors task).

    `info` carries "success" (every target opened in order and open) and "progress" (targets
    opened in order so far) after reset and every step.
    """

    def __init__(
        self,
        order: Sequence[str] = ("red", "blue", "yellow"),
        size: int = 9,
        distractors: int = 0,
        see_through_walls: bool = False,
        **kwargs: Any,
    ) -> None:
        order = tuple(order)
        if not order:
            raise InvalidArgument("order: the task must name at least one door")
        for k, colour in enumerate(order):
            if colour not in COLORS:
                raise InvalidArgument(f"order[{k}]: {colour!r} is not one of {', '.join(COLORS)}")
            if colour in order[:k]:
                raise InvalidArgument(f"order[{k}]: {colour} is listed twice")
        if not 5 <= size <= 32:
            raise InvalidArgument(f"size: must be 5..=32, got {size}")
        if distractors < 0 or len(order) + distractors > MAX_DOORS:
            raise InvalidArgument(
                f"distractors: {len(order)} targets + {distractors} distractors; at most "
                f"{MAX_DOORS} doors (one per colour)"
            )
        if len(order) + distractors + 1 > (size - 2) ** 2:
            raise InvalidArgument(
                f"size: {len(order) + distractors} doors and the agent do not fit {size}x{size}"
            )
        self.order = order
        self.distractors = distractors
        self.targets: list[tuple[int, int]] = []
        self.progress = 0
        mission = f"open the {', '.join(order)} doors in this order"
        super().__init__(
            mission_space=MissionSpace(mission_func=lambda: mission),
            grid_size=size,
            max_steps=max_steps(len(order), size),
            see_through_walls=see_through_walls,
            agent_view_size=7,
            **kwargs,
        )

    def __repr__(self) -> str:
        return (
            f"OpenDoorsEnv(order={self.order}, size={self.width}, distractors={self.distractors})"
        )

    def _door(self, x: int, y: int) -> Door:
        door = self.grid.get(x, y)
        assert isinstance(door, Door), f"no door at ({x}, {y})"
        return door

    def _gen_grid(self, width: int, height: int) -> None:
        self.grid = Grid(width, height)
        self.grid.wall_rect(0, 0, width, height)
        others = [c for c in COLORS if c not in self.order]
        self.np_random.shuffle(others)
        inner = width - 2
        cells = iter(self.np_random.permutation(inner * inner).tolist())

        def free_cell() -> tuple[int, int]:
            k = next(cells)
            return 1 + k % inner, 1 + k // inner

        self.targets = []
        for colour in self.order:
            x, y = free_cell()
            self.put_obj(Door(colour, is_open=False), x, y)
            self.targets.append((x, y))
        for colour in others[: self.distractors]:
            self.put_obj(Door(colour, is_open=False), *free_cell())
        self.agent_pos = free_cell()
        self.agent_dir = int(self.np_random.integers(0, 4))
        self.progress = 0

    def reset(
        self, *, seed: int | None = None, options: dict[str, Any] | None = None
    ) -> tuple[Any, dict[str, Any]]:
        obs, _ = super().reset(seed=seed, options=options)
        return obs, self._info(False)

    def step(self, action: Any) -> tuple[Any, SupportsFloat, bool, bool, dict[str, Any]]:
        fx, fy = (int(v) for v in self.front_pos)
        front = self.grid.get(fx, fy) if 0 <= fx < self.width and 0 <= fy < self.height else None
        closed_door = front if isinstance(front, Door) and not front.is_open else None
        obs, _, _, _, _ = super().step(action)
        reward, terminated = 0.0, False
        if closed_door is not None and action == Actions.toggle and closed_door.is_open:
            k = self.targets.index((fx, fy)) if (fx, fy) in self.targets else None
            if k == self.progress:
                reward = 1.0
                self.progress += 1
            elif k is None or k > self.progress:
                reward, terminated = -1.0, True  # out of order or a distractor
        success = not terminated and self.progress == len(self.targets) and self._targets_open()
        terminated = terminated or success
        truncated = not terminated and self.step_count >= self.max_steps
        return obs, reward, terminated, truncated, self._info(success)

    def _targets_open(self) -> bool:
        return all(self._door(x, y).is_open for x, y in self.targets)

    def _info(self, success: bool) -> dict[str, Any]:
        return {"success": success, "progress": self.progress}

    def minimal_obs(self) -> list[float]:
        """s^m: the open flags of the target doors, in task order (as firl's episodes give)."""
        return [float(self._door(x, y).is_open) for x, y in self.targets]

    def features(self) -> list[float]:
        """The named features of FEATURE_NAMES, as firl's episodes give them."""
        f = [0.0] * len(FEATURE_NAMES)
        for obj in self.grid.grid:
            if isinstance(obj, Door) and obj.is_open:
                f[COLORS.index(obj.color)] = 1.0
        f[6], f[7] = float(self.agent_pos[0]), float(self.agent_pos[1])
        f[8] = float(self.agent_dir)
        f[9] = float(self.carrying is not None)
        f[10] = self.step_count / self.max_steps
        return f

    def layout(self) -> dict[str, Any]:
        """The world as a firl layout (README "Layouts"), e.g. for `firl env replay`: call it
        right after reset (a layout has no record of doors already opened in order)."""
        doors, objects = [], []
        for y in range(self.height):
            for x in range(self.width):
                obj = self.grid.get(x, y)
                if obj is None or obj.type == "wall":
                    continue
                if isinstance(obj, Door):
                    state = "open" if obj.is_open else "locked" if obj.is_locked else "closed"
                    doors.append({"pos": [x, y], "color": obj.color, "state": state})
                else:
                    objects.append({"type": obj.type, "color": obj.color, "pos": [x, y]})
        walls = [
            [x, y]
            for y in range(1, self.height - 1)
            for x in range(1, self.width - 1)
            if (o := self.grid.get(x, y)) is not None and o.type == "wall"
        ]
        return {
            "size": self.width,
            "see_through_walls": self.see_through_walls,
            "agent": {
                "pos": [int(self.agent_pos[0]), int(self.agent_pos[1])],
                "dir": int(self.agent_dir),
            },
            "doors": doors,
            "objects": objects,
            "walls": walls,
            "task": list(self.order),
            "max_steps": self.max_steps,
        }
