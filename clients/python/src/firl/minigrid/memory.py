"""What a Minigrid client sends the service.

`image` is MiniGrid's observation as the service reads it: obs["image"] flattened in C order,
147 values. That is all the server needs: an ActStream session, unary Act with
`session_state` and a demonstration upload compute the door memory and unseen-cell counts of
skills that read them from the images and actions (README "Sessions").
`MinigridObservation(memory=True)` adds the raw door memory (24 values) and unseen-cell counts
(4) after the image, computed from the image and the agent's true pose by the README's recipes
("Door memory", "Unseen cells") but unscaled, as the wire wants them: the client-side record,
for servers or pools that want it sent (it is exact from the first step, where the server's
unseen counts are a mean over the places the room may still lie).
"""

from __future__ import annotations

from typing import Any

import numpy as np
import numpy.typing as npt

from ..gym import minigrid_image

Cell = tuple[int, int]

IMAGE_LEN = 147
DOOR = 4
DIR_TO_VEC = ((1, 0), (0, 1), (-1, 0), (0, -1))


# obs["image"] (7×7×3) flattened in C order: index (x*7 + y)*3 + c, 147 values.
image = minigrid_image


def minimal(env: Any, obs: Any = None, info: dict[str, Any] | None = None) -> list[float]:
    """s^m of an OpenDoorsEnv: its target doors' open flags in task order."""
    flags: list[float] = env.unwrapped.minimal_obs()
    return flags


def _pose(env: Any) -> tuple[Cell, int, int]:
    e = env.unwrapped
    return (int(e.agent_pos[0]), int(e.agent_pos[1])), int(e.agent_dir), int(e.width)


def _world(pos: Cell, d: int, i: int, j: int) -> Cell:
    """The grid cell shown at view cell (i, j) of an agent at `pos` facing `d`."""
    f, r = DIR_TO_VEC[d], DIR_TO_VEC[(d + 1) % 4]
    ahead, right = 6 - j, i - 3
    return pos[0] + ahead * f[0] + right * r[0], pos[1] + ahead * f[1] + right * r[1]


def _egocentric(pos: Cell, d: int, x: int, y: int) -> tuple[int, int]:
    """(ahead, right) of cell (x, y) from an agent at `pos` facing `d`."""
    f, r = DIR_TO_VEC[d], DIR_TO_VEC[(d + 1) % 4]
    dx, dy = x - pos[0], y - pos[1]
    return dx * f[0] + dy * f[1], dx * r[0] + dy * r[1]


class MemoryRecord:
    """The agent's record of one episode: the doors it has seen and the cells it has seen.
    Call `observe` after the reset and after every step, in order."""

    def __init__(self) -> None:
        self.doors: dict[int, tuple[Cell, bool]] = {}
        self.seen: set[Cell] = set()

    def __repr__(self) -> str:
        return f"<MemoryRecord {len(self.doors)} doors known, {len(self.seen)} cells seen>"

    def observe(self, img: npt.ArrayLike, pos: Cell, d: int, size: int) -> None:
        """Adds what the image `img`, seen from `pos` facing `d` in a grid of side `size`,
        shows."""
        img = np.asarray(img).reshape(7, 7, 3)
        for i in range(7):
            for j in range(7):
                obj, colour, state = (int(v) for v in img[i, j])
                if obj == 0:
                    continue  # unseen
                x, y = _world(pos, d, i, j)
                if 0 <= x < size and 0 <= y < size:
                    self.seen.add((x, y))
                if obj == DOOR and (i, j) != (3, 6):  # not the agent's own cell
                    self.doors[colour] = ((x, y), state == 0)

    def door_memory(self, pos: Cell, d: int) -> list[int]:
        """24 raw values: per colour (red, green, blue, purple, yellow, grey) known, open,
        ahead, right; all 0 for a colour not seen."""
        out = []
        for colour in range(6):
            if colour not in self.doors:
                out += [0, 0, 0, 0]
                continue
            (x, y), is_open = self.doors[colour]
            out += [1, int(is_open), *_egocentric(pos, d, x, y)]
        return out

    def unseen_cells(self, pos: Cell, d: int, size: int) -> list[int]:
        """4 raw counts of never-seen interior cells: ahead, right, behind, left."""
        out = [0, 0, 0, 0]
        for y in range(1, size - 1):
            for x in range(1, size - 1):
                if (x, y) in self.seen:
                    continue
                ahead, right = _egocentric(pos, d, x, y)
                if abs(right) <= abs(ahead):
                    out[0 if ahead > 0 else 2] += 1
                else:
                    out[1 if right > 0 else 3] += 1
        return out


class MinigridObservation:
    """An observation encoder (env, obs, info) -> values for the Recorder or the Agent:
    the 147 image values, followed with `memory` by the raw door memory and unseen-cell
    counts (175 values). Stateful with `memory`: `reset()` starts a new episode's record, and
    it must see every observation of the episode in order."""

    def __init__(self, memory: bool = False) -> None:
        self.memory = memory
        self.record = MemoryRecord()

    def __repr__(self) -> str:
        return f"MinigridObservation(memory={self.memory})"

    def reset(self) -> None:
        """Starts a new episode's record."""
        self.record = MemoryRecord()

    def __call__(self, env: Any, obs: Any, info: dict[str, Any] | None = None) -> npt.NDArray[Any]:
        img = image(env, obs)
        if not self.memory:
            return img
        pos, d, size = _pose(env)
        self.record.observe(img, pos, d, size)
        extra = self.record.door_memory(pos, d) + self.record.unseen_cells(pos, d, size)
        return np.concatenate([img.astype(np.float32), np.asarray(extra, dtype=np.float32)])
