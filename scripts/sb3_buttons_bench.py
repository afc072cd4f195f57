#!/usr/bin/env python3
"""Stable-Baselines3's PPO env steps/s at firl's buttons-world skill configuration, on firl's
PressOne(red) task ported to Python: the figure `firl bench ppo --world buttons --sb3 <this
script's python>` prints beside its own, and (`--check`) the proof that the port is firl's task.

The task is firl's `TaskSpec::press_one(Color::Red)` with the training shaping of
`RobotEnvs::step` (`Shaping::default()`), what `firl train-skill --world buttons --color red`
(scripts/train_robot_skills.sh) trains the press-red skill on (src/robot,
src/learn/buttons/vec_env.rs). Ported here, no firl code is called:

- the arena: 2 m x 2 m, border walls 5 cm thick just outside the floor, 0-2 interior wall boxes
  (0.3-0.6 m long, 5 cm thick, horizontal or vertical), the red button and 2-4 buttons of other
  colours (each other one pressed with probability 1/2), buttons solid discs of radius 8 cm,
  the agent a disc of radius 6 cm; layouts drawn as `TaskSpec::generate` draws them (walls,
  then buttons, then the agent, each uniform and redrawn up to 200 times until it keeps
  `CLEARANCE` 0.25 m to every obstacle and to the border, the agent 2 cm to walls and
  REACH + 2 cm to buttons; the whole layout redrawn when something finds no place). firl
  draws from ChaCha8 seeded by the episode seed; here numpy's seeded Generator draws from the
  same distributions: the same layouts in distribution, never the same draws for a seed;
- the motion of `World::move_agent`: the command clamped to [-1, 1] per component, shortened
  to length <= 1, times 0.6 m/s * 0.1 s, swept against every wall box and button disc with
  the shape cast parry2d does (the agent disc grown by the 1 mm skin; disc against disc is
  parry's closed form, computed in float32 the way parry computes it; disc against box is
  the exact time of impact against the rounded box), up to the first contact, the part of
  the rest along the contact normal dropped, at most 4 sweeps, a contact that the motion
  leaves (or grazes) within 1e-4 of the start ignored as parry ignores it, and the motion
  undone if it ended overlapping anything;
- the 8 range sensors (ray casts from the agent's centre against the walls), the press (the
  nearest button whose rim is within 5 cm of the agent's, before the motion), the rewards and
  the ends of `Episode::step` (+1 and success for red, -1 and failure for an unpressed other
  button, nothing for a pressed one, 100 steps at most), the 34 observation values of
  `Episode::observe_into`;
- the shaping of `RobotEnvs::step`: + the decrease of the route length to red's reach (the
  instructor's occupancy grid, 50 x 50 cells of 4 cm free where the centre keeps 7.5 cm to
  every obstacle, and its 8-connected distance field without corner cutting; the route length
  of a position is the least field value plus straight distance over the 5 x 5 cells around
  it, the straight rim gap where none is finite), - 0.1 for a step that starts with red in
  reach and does not press, - 0.05 for a press with red out of reach, and - 0.9 * steps / 100
  on success.

`--check FIXTURE` (numpy and gymnasium only) replays tests/fixtures/buttons_port.json, made
by the real Rust world (tests/it/buttons_port.rs; regenerate it with
`FIRL_REGENERATE_BUTTONS_PORT=1 cargo test --test firl buttons_port`): every step from the
fixture's state before it (agent position, pressed flags, step count, so errors cannot
compound), comparing the agent's position, the observation, the task reward, the shaped
reward and the episode's end within 1e-4 (but see wall contacts below); then it draws layouts and checks the constraints
`TaskSpec::generate` guarantees and the fixture's layout statistics (2,000 Rust layouts).

Where the port is not bit-for-bit firl's world: positions, the motion's bookkeeping, the
disc-disc casts and the press reach are float32 as firl computes them, and match firl's to
float32 rounding; the disc-box times of impact, the range sensors, the occupancy grid and the
distance field are float64. parry finds a disc-box contact by GJK, to its tolerances, which
this port does not reimplement, so at wall contacts the two differ: parry's sweep can stop up
to about a millimetre short of the skin, its contact normal on a rounded corner is off by a
fraction of a degree, and an agent that starts inside the 1 mm skin of a wall and pushes into
it at an angle can stay put for the whole step in firl (its inexact contact normal leaves a
sliver of the motion pointing into the wall, each of the 4 sweeps hits it again at time 0, and
the cap drops the rest) where the port slides along the wall. `--check` holds every step
without a wall contact to 1e-4 and counts the wall-contact steps that differ (at most 5% of
the fixture's steps may; when this was written, 26 of the 149 wall-contact steps of 874, all
but 6 of them by under 4 mm, and the 6 by one step's motion, 1.4-3.8 cm). The episode seeds
are the Generator's, not `TRAINING_SEED_BIT` ChaCha8 seeds.

The PPO configuration is firl's `skill_config` (src/learn/buttons/skills.rs) as
`learn::ppo::gaussian::train` runs it: 16 envs (DummyVecEnv), n_steps 128, 5 epochs of 8
minibatches (batch_size 256), Adam (eps 1e-5) at lr 1e-3 annealed linearly per update to
1e-3 / updates at the last (firl's `lr * (1 - update / updates)`; SB3 evaluates its schedule
after the rollout, so the callable maps SB3's progress back to firl's update index), gamma
0.99, gae_lambda 0.95, clip 0.2, no value clipping, ent_coef 0, max_grad_norm 0.5 over all
parameters, per-minibatch advantage normalisation (sample std + 1e-8), separate actor and
critic MLPs 34-64-64 tanh, orthogonal init (gains sqrt 2, 0.01 for the mean, 1 for the
value, zero biases), a state-independent log_std starting at -0.5, actions clipped to
[-1, 1] for the env and the unclipped sample scored. Differences that remain:

- vf_coef is 0.25: firl's value loss is 0.5 * mean squared error times value_coef 0.5, SB3's
  is the mean squared error times vf_coef, so 0.25 gives the same gradients;
- episodes that hit the 100-step limit are reported as terminated (no bootstrap), as firl
  treats them (its observation has no clock); SB3 would bootstrap a truncation;
- firl's `skill_config` also runs a greedy evaluation every 100,000 env steps (a benchmark
  run turns it off); SB3 runs none;
- random streams differ (initial weights, samples, minibatch orders, layouts), and burn's
  float32 kernels are not torch's.

The CPU only; torch's intra-op threads as torch picks them unless --threads is given.

How to run (from the repository root):

    python3 -m venv .venv-sb3
    .venv-sb3/bin/pip install -r scripts/sb3_requirements.txt
    .venv-sb3/bin/python scripts/sb3_buttons_bench.py --steps 32768
    .venv-sb3/bin/python scripts/sb3_buttons_bench.py --check tests/fixtures/buttons_port.json

It prints one line, `sb3 <steps/s> env steps/s (<steps> steps in <s> s, SB3 <v>, torch <v>,
<n> threads; the port alone <steps/s> env steps/s)`, then the same as JSON on the next line
with --json. "The port alone" steps the 16 environments with random actions, resets
included, right after the training: the part of SB3's time that is this Python port's (firl's
Rust world steps in microseconds), so the ratio firl prints depends on this port's speed.
"""

from __future__ import annotations

import argparse
import heapq
import json
import math
import sys
import time
from typing import ClassVar

import gymnasium as gym
import numpy as np

F = np.float32

COLORS = ["red", "green", "blue", "purple", "yellow", "grey"]
TARGET = 0  # red, the index in COLORS
ARENA = 2.0
HALF = 1.0
AGENT_RADIUS = F(0.06)
BUTTON_RADIUS = F(0.08)
REACH = F(0.05)
STEP_LENGTH = F(0.6) * F(0.1)  # MAX_SPEED * DT
SKIN = F(1e-3)
WALL_THICKNESS = F(0.05)
RANGE_RAYS = 8
RANGE_MAX = 0.5
SLIDE_ITERATIONS = 4
# parry2d: a contact within this time of impact of the start that the motion leaves is none.
GRAZE_TOI = 1e-4
CLEARANCE = 0.25
WALL_LENGTH = (0.3, 0.6)
START_GAP = 0.02
ATTEMPTS = 200
MIN_WALLS, MAX_WALLS = 0, 2
MIN_OTHERS, MAX_OTHERS = 2, 4
MAX_STEPS = 100
GRID = 50
CELL = F(ARENA) / F(GRID)
FREE_GAP = float(AGENT_RADIUS + F(0.015))  # AGENT_RADIUS + MARGIN
PRESS_REACH = float(BUTTON_RADIUS + AGENT_RADIUS + REACH)
# Shaping::default()
PROGRESS, IDLE_IN_REACH, STRAY_PRESS, SPEED = 1.0, 0.1, 0.05, True
OBS_LEN = 2 + 4 * len(COLORS) + RANGE_RAYS

_R_AGENT = float(AGENT_RADIUS)
_R_BUTTON = float(BUTTON_RADIUS)
_CAST_BOX_RADIUS = float(AGENT_RADIUS) + float(SKIN)  # the agent grown by the skin
_RSUM_BALLS = (AGENT_RADIUS + BUTTON_RADIUS) + SKIN  # parry's order, float32
_RAY_MAX = float(AGENT_RADIUS + F(RANGE_MAX))
_RAYS = []
for _k in range(RANGE_RAYS):
    _angle = F(_k) * F(math.tau) / F(RANGE_RAYS)
    _RAYS.append((float(np.cos(_angle)), float(np.sin(_angle))))


def _border_walls() -> list[tuple[float, float, float, float]]:
    t, a = F(WALL_THICKNESS / F(2)), F(ARENA / 2)
    long = F(a + WALL_THICKNESS)
    walls = [
        (-t, a, t, long),
        (F(ARENA) + t, a, t, long),
        (a, -t, long, t),
        (a, F(ARENA) + t, long, t),
    ]
    return [tuple(float(v) for v in w) for w in walls]


BORDER = _border_walls()


def _box_gap(w1, w2) -> float:
    """Distance between two axis-aligned boxes (cx, cy, hx, hy)."""
    dx = max(abs(w1[0] - w2[0]) - w1[2] - w2[2], 0.0)
    dy = max(abs(w1[1] - w2[1]) - w1[3] - w2[3], 0.0)
    return math.hypot(dx, dy)


def _point_box(px: float, py: float, w) -> tuple[float, float, float]:
    """Distance from a point to a solid box and the box's nearest point."""
    qx = min(max(px, w[0] - w[2]), w[0] + w[2])
    qy = min(max(py, w[1] - w[3]), w[1] + w[3])
    return math.hypot(px - qx, py - qy), qx, qy


def _ray_box(px, py, dx, dy, x0, x1, y0, y1):
    """First t >= 0 at which p + t d is in the box (0 inside), or None."""
    t0, t1 = 0.0, math.inf
    for o, d, lo, hi in ((px, dx, x0, x1), (py, dy, y0, y1)):
        if d == 0.0:
            if o < lo or o > hi:
                return None
        else:
            a, b = (lo - o) / d, (hi - o) / d
            if a > b:
                a, b = b, a
            t0, t1 = max(t0, a), min(t1, b)
    return t0 if t0 <= t1 else None


def _ray_disc(px, py, dx, dy, cx, cy, r):
    """First t >= 0 at which p + t d is in the disc (0 inside), or None."""
    ox, oy = px - cx, py - cy
    c = ox * ox + oy * oy - r * r
    if c <= 0.0:
        return 0.0
    b = ox * dx + oy * dy
    if b >= 0.0:
        return None
    a = dx * dx + dy * dy
    disc = b * b - a * c
    if disc < 0.0:
        return None
    return (-b - math.sqrt(disc)) / a


def _cast_box(px, py, rx, ry, w):
    """The agent disc (grown by the skin) swept by (rx, ry) against a wall box: (toi, nx, ny)
    with toi in [0, 1] and the agent's outward normal at the contact, or None."""
    cx, cy, hx, hy = w
    r = _CAST_BOX_RADIUS
    reach = r + abs(rx) + abs(ry) + 1e-6
    if abs(px - cx) > hx + reach or abs(py - cy) > hy + reach:
        return None
    # The rounded box: two cross rectangles and four corner discs.
    hits = [
        _ray_box(px, py, rx, ry, cx - hx - r, cx + hx + r, cy - hy, cy + hy),
        _ray_box(px, py, rx, ry, cx - hx, cx + hx, cy - hy - r, cy + hy + r),
    ]
    for sx in (-1.0, 1.0):
        for sy in (-1.0, 1.0):
            hits.append(_ray_disc(px, py, rx, ry, cx + sx * hx, cy + sy * hy, r))
    hits = [t for t in hits if t is not None]
    if not hits:
        return None
    toi = min(hits)
    if toi > 1.0:
        return None
    if toi < GRAZE_TOI:
        # parry: the closest-point normal at the start, and no hit if the motion leaves it.
        d, qx, qy = _point_box(px, py, w)
        if d == 0.0:
            return None
        nx, ny = (qx - px) / d, (qy - py) / d
        if -(nx * rx + ny * ry) >= 0.0:
            return None
        return toi, nx, ny
    ex, ey = px + rx * toi, py + ry * toi
    d, qx, qy = _point_box(ex, ey, w)
    return toi, (qx - ex) / d, (qy - ey) / d


def _cast_ball(ax, ay, rx, ry, bx, by):
    """parry2d's `cast_shapes_ball_ball` for the agent (grown by the skin) swept by
    (rx, ry) against a button at (bx, by), in float32 as parry computes it."""
    # pos12 translation t2 - t1; center = -that; ray from 0 along vel12 = -rest.
    dcx, dcy = bx - ax, by - ay  # ray.origin - center
    dirx, diry = -rx, -ry
    radius = _RSUM_BALLS
    a = dirx * dirx + diry * diry
    b = dcx * dirx + dcy * diry
    c = (dcx * dcx + dcy * dcy) - radius * radius
    if a == 0:
        if c > 0:
            return None
        toi = F(0)
    elif c > 0 and b > 0:
        return None
    else:
        delta = b * b - a * c
        if delta < 0:
            return None
        t = (-b - np.sqrt(delta)) / a
        toi = F(0) if t <= 0 else t
    if toi > 1:
        return None
    nx = (dirx * toi + dcx) / radius  # (ray.point_at(toi) - center) / radius
    ny = (diry * toi + dcy) / radius
    if toi < F(GRAZE_TOI) and nx * dirx + ny * diry >= 0:
        return None
    return toi, nx, ny


class World:
    """The arena: interior walls (cx, cy, hx, hy), buttons (colour index, x, y, pressed) and
    the agent, positions float32 as in firl."""

    def __init__(self, walls, buttons, agent):
        self.walls = [tuple(float(F(v)) for v in w) for w in walls]
        self.all_walls = BORDER + self.walls
        self.colors = [c for c, _, _, _ in buttons]
        self.bpos = [(F(x), F(y)) for _, x, y, _ in buttons]
        self.pressed = [bool(p) for _, _, _, p in buttons]
        self.agent = (F(agent[0]), F(agent[1]))
        self.delicate = False
        self.by_color = {c: k for k, c in reversed(list(enumerate(self.colors)))}

    @classmethod
    def from_json(cls, w: dict) -> World:
        walls = [(*x["center"], *x["half_extents"]) for x in w["walls"]]
        buttons = [(COLORS.index(b["color"]), *b["pos"], b["pressed"]) for b in w["buttons"]]
        return cls(walls, buttons, w["agent"])

    def overlaps_at(self, x: float, y: float) -> bool:
        if any(_point_box(x, y, w)[0] < _R_AGENT for w in self.all_walls):
            return True
        rsum = _R_AGENT + _R_BUTTON
        return any(math.hypot(x - bx, y - by) < rsum for bx, by in self.bpos)

    def move_agent(self, vx: float, vy: float) -> bool:
        """`World::move_agent`: returns whether anything was hit."""
        if math.isnan(vx) or math.isnan(vy):
            return False
        dx, dy = F(min(max(vx, -1.0), 1.0)), F(min(max(vy, -1.0), 1.0))
        length = np.sqrt(dx * dx + dy * dy)
        if length > 1:
            recip = F(1) / length
            dx, dy = dx * recip, dy * recip
        rx, ry = dx * STEP_LENGTH, dy * STEP_LENGTH
        start = self.agent
        ax, ay = start
        hit_any = False
        # Whether the motion met a wall box (parry's answer comes from GJK, to its tolerances:
        # see the module doc) or its slide was cut off by the sweep cap.
        self.delicate = False
        for sweep in range(SLIDE_ITERATIONS):
            if np.sqrt(rx * rx + ry * ry) < F(1e-7):
                break
            first = None
            pxf, pyf, rxf, ryf = float(ax), float(ay), float(rx), float(ry)
            for w in self.all_walls:
                hit = _cast_box(pxf, pyf, rxf, ryf, w)
                if hit is not None and (first is None or F(hit[0]) < first[0]):
                    first, wall = (F(hit[0]), F(hit[1]), F(hit[2])), True
            far = float(_RSUM_BALLS) + abs(rxf) + abs(ryf) + 1e-5
            for bx, by in self.bpos:
                if abs(float(bx) - pxf) > far or abs(float(by) - pyf) > far:
                    continue
                hit = _cast_ball(ax, ay, rx, ry, bx, by)
                if hit is not None and (first is None or hit[0] < first[0]):
                    first, wall = hit, False
            if first is None:
                ax, ay = ax + rx, ay + ry
                break
            hit_any = True
            self.delicate |= wall or sweep == SLIDE_ITERATIONS - 1
            toi, nx, ny = first
            toi = min(max(toi, F(0)), F(1))
            ax, ay = ax + rx * toi, ay + ry * toi
            keep = F(1) - toi
            rx, ry = rx * keep, ry * keep
            into = rx * nx + ry * ny
            if into > 0:
                rx, ry = rx - nx * into, ry - ny * into
        self.agent = (ax, ay)
        if self.overlaps_at(float(ax), float(ay)):
            self.agent = start
        return hit_any

    def range_sensors(self) -> list[float]:
        ax, ay = float(self.agent[0]), float(self.agent[1])
        out = []
        for dx, dy in _RAYS:
            toi = _RAY_MAX
            for cx, cy, hx, hy in self.all_walls:
                t = _ray_box(ax, ay, dx, dy, cx - hx, cx + hx, cy - hy, cy + hy)
                if t is not None and t < toi:
                    toi = t
            out.append(min(max((toi - _R_AGENT) / RANGE_MAX, 0.0), 1.0))
        return out

    def gap_to_button(self, k: int):
        """parry's ball-ball distance, float32."""
        dx, dy = self.bpos[k][0] - self.agent[0], self.bpos[k][1] - self.agent[1]
        d2 = dx * dx + dy * dy
        rsum = AGENT_RADIUS + BUTTON_RADIUS
        return F(0) if d2 <= rsum * rsum else np.sqrt(d2) - rsum

    def button_in_reach(self):
        best, best_gap = None, None
        for k in range(len(self.bpos)):
            gap = self.gap_to_button(k)
            if gap <= REACH and (best is None or gap < best_gap):
                best, best_gap = k, gap
        return best

    def observe(self) -> np.ndarray:
        out = np.zeros(OBS_LEN, dtype=np.float32)
        ax, ay = self.agent
        out[0], out[1] = ax / F(HALF) - F(1), ay / F(HALF) - F(1)
        for c in range(len(COLORS)):
            k = self.by_color.get(c)
            if k is not None:
                bx, by = self.bpos[k]
                out[2 + 4 * c : 6 + 4 * c] = (
                    1.0,
                    (bx - ax) / F(HALF),
                    (by - ay) / F(HALF),
                    float(self.pressed[k]),
                )
        out[2 + 4 * len(COLORS) :] = self.range_sensors()
        return out

    def obstacle_distances(self, px: np.ndarray, py: np.ndarray) -> np.ndarray:
        """Distance from each point to the nearest obstacle (solid), vectorised."""
        best = np.full(px.shape, np.inf)
        for cx, cy, hx, hy in self.all_walls:
            dx = np.maximum(np.abs(px - cx) - hx, 0.0)
            dy = np.maximum(np.abs(py - cy) - hy, 0.0)
            best = np.minimum(best, np.hypot(dx, dy))
        for bx, by in self.bpos:
            best = np.minimum(
                best, np.maximum(np.hypot(px - float(bx), py - float(by)) - _R_BUTTON, 0.0)
            )
        return best


def _cell_centres() -> tuple[np.ndarray, np.ndarray]:
    i = np.arange(GRID * GRID)
    x = ((i % GRID).astype(np.float32) + F(0.5)) * CELL
    y = ((i // GRID).astype(np.float32) + F(0.5)) * CELL
    return x.astype(np.float64), y.astype(np.float64)


CELL_X, CELL_Y = _cell_centres()
_STEP = float(CELL)
_DIAGONAL = float(CELL * F(math.sqrt(2)))


class Field:
    """`vec_env::Field`: the occupancy grid of an episode and the distance field to a button."""

    def __init__(self, world: World):
        self.free = (world.obstacle_distances(CELL_X, CELL_Y) >= FREE_GAP).reshape(GRID, GRID)
        self.target = None
        self.dist = None

    def distance_field(self, gx: float, gy: float, reach: float) -> np.ndarray:
        """`Occupancy::distance_field`: Dijkstra over the 8-connected free cells without
        corner cutting, from every free cell within `reach` of the goal."""
        free = self.free.ravel()
        dist = np.full(GRID * GRID, np.inf)
        goal = free & (np.hypot(CELL_X - gx, CELL_Y - gy) <= reach)
        dist[goal] = 0.0
        heap = [(0.0, int(i)) for i in np.flatnonzero(goal)]
        heapq.heapify(heap)
        nbrs = _neighbours(self.free)
        while heap:
            d, i = heapq.heappop(heap)
            if d > dist[i]:
                continue
            for j, step in nbrs[i]:
                c = d + step
                if c < dist[j]:
                    dist[j] = c
                    heapq.heappush(heap, (c, j))
        return dist

    def route_to_next(self, world: World, k):
        """The route length from the agent to button k's reach (the straight gap where the
        grid has none)."""
        if k is None:
            return None
        if self.target != k:
            bx, by = world.bpos[k]
            self.dist = self.distance_field(float(bx), float(by), PRESS_REACH)
            self.target = k
        return field_at(self.dist, world.agent)


def _neighbours(free: np.ndarray) -> list[list[tuple[int, float]]]:
    out: list[list[tuple[int, float]]] = [[] for _ in range(GRID * GRID)]
    f = free.tolist()
    for y in range(GRID):
        for x in range(GRID):
            if not f[y][x]:
                continue
            row = out[y * GRID + x]
            for dx, dy in ((1, 0), (-1, 0), (0, 1), (0, -1), (1, 1), (1, -1), (-1, 1), (-1, -1)):
                nx, ny = x + dx, y + dy
                if not (0 <= nx < GRID and 0 <= ny < GRID) or not f[ny][nx]:
                    continue
                if dx and dy:
                    if not f[y][nx] or not f[ny][x]:
                        continue
                    row.append((ny * GRID + nx, _DIAGONAL))
                else:
                    row.append((ny * GRID + nx, _STEP))
    return out


def field_at(dist: np.ndarray, agent) -> float | None:
    """`instructor::field_at`: the least field value plus straight distance over the free
    cells of the 5 x 5 block around the position."""
    cx, cy = int(agent[0] / CELL), int(agent[1] / CELL)
    px, py = float(agent[0]), float(agent[1])
    best = math.inf
    for y in range(max(cy - 2, 0), min(cy + 2, GRID - 1) + 1):
        for x in range(max(cx - 2, 0), min(cx + 2, GRID - 1) + 1):
            i = y * GRID + x
            v = dist[i]
            if v != math.inf:
                best = min(best, v + math.hypot(CELL_X[i] - px, CELL_Y[i] - py))
    return best if best != math.inf else None


def generate(rng: np.random.Generator) -> World:
    """`TaskSpec::generate` for PressOne(red): the same distributions, numpy's draws."""
    others = [c for c in range(len(COLORS)) if c != TARGET]
    others = [others[i] for i in rng.permutation(len(others))]
    n_others = int(rng.integers(MIN_OTHERS, MAX_OTHERS + 1))
    n_walls = int(rng.integers(MIN_WALLS, MAX_WALLS + 1))
    while True:
        placed = _place(rng, n_walls, [TARGET] + others[:n_others])
        if placed is not None:
            walls, buttons, agent = placed
            for b in buttons[1:]:
                b[3] = bool(rng.random() < 0.5)
            return World(walls, buttons, agent)


def _place(rng, n_walls, colors):
    walls: list[tuple[float, float, float, float]] = []
    for _ in range(n_walls):
        for _ in range(ATTEMPTS):
            half = float(F(rng.uniform(*WALL_LENGTH)) / F(2))
            t = float(WALL_THICKNESS / F(2))
            hx, hy = (half, t) if rng.random() < 0.5 else (t, half)
            x = float(F(rng.uniform(CLEARANCE + hx, ARENA - CLEARANCE - hx)))
            y = float(F(rng.uniform(CLEARANCE + hy, ARENA - CLEARANCE - hy)))
            wall = (x, y, hx, hy)
            if all(_box_gap(wall, w) >= CLEARANCE for w in walls):
                walls.append(wall)
                break
        else:
            return None
    lo = CLEARANCE + _R_BUTTON
    buttons: list[list] = []
    for color in colors:
        for _ in range(ATTEMPTS):
            x, y = float(F(rng.uniform(lo, ARENA - lo))), float(F(rng.uniform(lo, ARENA - lo)))
            ok = all(_point_box(x, y, w)[0] - _R_BUTTON >= CLEARANCE for w in walls) and all(
                math.hypot(x - bx, y - by) - 2 * _R_BUTTON >= CLEARANCE for _, bx, by, _ in buttons
            )
            if ok:
                buttons.append([color, x, y, False])
                break
        else:
            return None
    lo = _R_AGENT + START_GAP
    for _ in range(ATTEMPTS):
        x, y = float(F(rng.uniform(lo, ARENA - lo))), float(F(rng.uniform(lo, ARENA - lo)))
        ok = all(
            max(_point_box(x, y, w)[0] - _R_AGENT, 0.0) >= START_GAP for w in BORDER + walls
        ) and all(
            max(math.hypot(x - bx, y - by) - _R_AGENT - _R_BUTTON, 0.0) >= float(REACH) + START_GAP
            for _, bx, by, _ in buttons
        )
        if ok:
            return walls, buttons, (x, y)
    return None


class ButtonsEnv(gym.Env):
    """firl's PressOne(red) with `RobotEnvs`' training shaping. An episode that reaches the
    step limit is reported as terminated (firl does not bootstrap it either); `info` has the
    task's own reward, success and whether the limit ended it."""

    metadata: ClassVar[dict] = {"render_modes": []}

    def __init__(self):
        self.observation_space = gym.spaces.Box(-np.inf, np.inf, (OBS_LEN,), np.float32)
        self.action_space = gym.spaces.Box(-1.0, 1.0, (3,), np.float32)
        self.world: World | None = None

    def reset(self, *, seed=None, options=None):
        super().reset(seed=seed)
        self.load(generate(self.np_random))
        return self.world.observe(), {}

    def load(self, world: World) -> None:
        """Starts an episode on `world` (a fixture's layout, a generated one)."""
        self.world = world
        self.target = world.by_color[TARGET]
        self.field = Field(world)
        self.set_state(world.agent, world.pressed, 0)

    def set_state(self, agent, pressed, steps: int) -> None:
        w = self.world
        w.agent = (F(agent[0]), F(agent[1]))
        w.pressed = [bool(p) for p in pressed]
        self.steps = steps
        self.done = False
        self.success = False

    def next_target(self):
        return None if self.world.pressed[self.target] else self.target

    def step(self, action):
        assert not self.done, "step called on a finished episode"
        w = self.world
        vx, vy, press = (float(v) for v in np.asarray(action, dtype=np.float32))
        # RobotEnvs::step, before the episode's step.
        nxt = self.next_target()
        before = self._route(nxt)
        in_reach = nxt is not None and w.button_in_reach() == nxt
        idle, stray = press <= 0.0 and in_reach, press > 0.0 and not in_reach
        # Episode::step
        self.steps += 1
        reward, terminated, truncated = 0.0, False, False
        if press > 0.0:
            k = w.button_in_reach()
            if k is not None and not w.pressed[k]:
                w.pressed[k] = True
                if k == nxt:
                    reward, terminated, self.success = 1.0, True, True
                else:
                    reward, terminated = -1.0, True
        if not terminated:
            w.move_agent(vx, vy)
            truncated = self.steps >= MAX_STEPS
        self.done = terminated or truncated
        shaped = reward
        now = self._route(self.next_target())
        if before is not None and now is not None and before[0] == now[0]:
            shaped += PROGRESS * (before[1] - now[1])
        if idle:
            shaped -= IDLE_IN_REACH
        if stray:
            shaped -= STRAY_PRESS
        if self.success and SPEED:
            shaped -= 0.9 * self.steps / MAX_STEPS
        info = {"task_reward": reward, "success": self.success, "truncated_by_limit": truncated}
        return w.observe(), float(F(shaped)), self.done, False, info

    def _route(self, k):
        if k is None:
            return None
        g = self.field.route_to_next(self.world, k)
        return k, (float(self.world.gap_to_button(k)) if g is None else g)


# ---------------------------------------------------------------------------------------------
# --check


def _check_layouts(fixture_stats: dict, n_constraints: int = 500, n_stats: int = 2000) -> str:
    rng = np.random.default_rng(12345)
    worlds = [generate(rng) for _ in range(max(n_constraints, n_stats))]
    eps = 1e-5
    for i, w in enumerate(worlds[:n_constraints]):
        where = f"layout {i}"
        assert MIN_WALLS <= len(w.walls) <= MAX_WALLS, where
        assert 1 + MIN_OTHERS <= len(w.colors) <= 1 + MAX_OTHERS, where
        assert w.colors[0] == TARGET and not w.pressed[0], where
        assert len(set(w.colors)) == len(w.colors), where
        boxes = list(w.walls)
        for cx, cy, hx, hy in boxes:
            long, short = max(hx, hy), min(hx, hy)
            assert abs(short - float(WALL_THICKNESS) / 2) < eps, where
            assert WALL_LENGTH[0] - eps <= 2 * long <= WALL_LENGTH[1] + eps, where
            for b in BORDER:
                assert _box_gap((cx, cy, hx, hy), b) >= CLEARANCE - eps, where
        for a in range(len(boxes)):
            for b in range(a + 1, len(boxes)):
                assert _box_gap(boxes[a], boxes[b]) >= CLEARANCE - eps, where
        for k, (bx, by) in enumerate(w.bpos):
            bx, by = float(bx), float(by)
            for wall in BORDER + boxes:
                assert _point_box(bx, by, wall)[0] - _R_BUTTON >= CLEARANCE - eps, where
            for j in range(k + 1, len(w.bpos)):
                ox, oy = (float(v) for v in w.bpos[j])
                assert math.hypot(bx - ox, by - oy) - 2 * _R_BUTTON >= CLEARANCE - eps, where
        ax, ay = (float(v) for v in w.agent)
        for wall in BORDER + boxes:
            assert _point_box(ax, ay, wall)[0] - _R_AGENT >= START_GAP - eps, where
        for k in range(len(w.bpos)):
            assert float(w.gap_to_button(k)) >= float(REACH) + START_GAP - eps, where
        assert not w.overlaps_at(ax, ay) and w.button_in_reach() is None, where
    samples: dict[str, list[float]] = {k: [] for k in fixture_stats if k != "layouts"}
    for w in worlds[:n_stats]:
        samples["walls"].append(len(w.walls))
        for _, _, hx, hy in w.walls:
            samples["horizontal"].append(float(hx > hy))
            samples["wall_length"].append(2 * max(hx, hy))
        samples["others"].append(len(w.colors) - 1)
        samples["pressed"].extend(float(p) for p in w.pressed[1:])
        tx, ty = (float(v) for v in w.bpos[0])
        ax, ay = (float(v) for v in w.agent)
        samples["target_x"].append(tx)
        samples["target_y"].append(ty)
        samples["agent_x"].append(ax)
        samples["agent_y"].append(ay)
        samples["agent_target"].append(math.hypot(ax - tx, ay - ty))
        pos = [(float(x), float(y)) for x, y in w.bpos]
        samples["button_gap"].append(
            min(
                math.hypot(p[0] - q[0], p[1] - q[1]) - 2 * _R_BUTTON
                for i, p in enumerate(pos)
                for q in pos[i + 1 :]
            )
        )
    worst = (0.0, "")
    for name, xs in samples.items():
        ref = fixture_stats[name]
        xs = np.asarray(xs)
        se = math.sqrt(ref["sd"] ** 2 / ref["n"] + xs.std(ddof=1) ** 2 / len(xs))
        z = abs(xs.mean() - ref["mean"]) / se
        if z > 4.5:
            raise AssertionError(
                f"layout statistic {name}: port mean {xs.mean():.4f} vs Rust {ref['mean']:.4f} "
                f"({z:.1f} standard errors)"
            )
        worst = max(worst, (z, name))
    return (
        f"{n_constraints} layouts keep TaskSpec::generate's constraints, {len(samples)} "
        f"statistics of {n_stats} within 4.5 s.e. of Rust's (worst {worst[0]:.1f} on {worst[1]})"
    )


TOLERANCE = 1e-4
# Steps at a delicate contact (`World.delicate`) may differ by more; at most this share of the
# fixture's steps may, or the check fails as for any other difference.
DELICATE_SHARE = 0.05


def check(path: str) -> int:
    with open(path) as f:
        fixture = json.load(f)
    assert fixture["format"] == "firl-buttons-port/1", fixture["format"]
    task = fixture["task"]
    ours = {
        "kind": {
            "press_one": {"target": "red", "min_others": MIN_OTHERS, "max_others": MAX_OTHERS}
        },
        "min_walls": MIN_WALLS,
        "max_walls": MAX_WALLS,
    }
    assert task == ours, f"the fixture's task is not the port's: {task}"
    shaping = fixture["shaping"]
    ours = {"progress": PROGRESS, "idle_in_reach": IDLE_IN_REACH, "stray_press": STRAY_PRESS}
    assert all(abs(shaping[k] - v) < 1e-6 for k, v in ours.items()), f"shaping {shaping}"
    assert shaping["speed"] is SPEED and fixture["max_steps"] == MAX_STEPS
    fields = ("agent", "obs", "reward", "shaped")
    worst = {k: (0.0, "") for k in fields}
    worst_delicate = {k: (0.0, "") for k in fields}
    bad: list[str] = []
    delicate_off: list[str] = []
    steps = delicate = 0
    env = ButtonsEnv()
    for case in fixture["episodes"]:
        world = World.from_json(case["world"])
        env.load(world)
        name = f"env seed {case['env_seed']} ({case['policy']})"
        off = float(np.abs(world.observe() - np.asarray(case["obs0"], np.float32)).max())
        if off > TOLERANCE:
            bad.append(f"{name}: first observation off by {off:.2e}")
        agent, pressed = case["world"]["agent"], [b["pressed"] for b in case["world"]["buttons"]]
        for t, s in enumerate(case["steps"]):
            env.set_state(agent, pressed, t)
            obs, shaped, done, _, info = env.step(np.asarray(s["action"], np.float32))
            at = f"{name} step {t}"
            got = {
                "agent": float(np.abs(np.asarray(env.world.agent, np.float64) - s["agent"]).max()),
                "obs": float(np.abs(obs.astype(np.float64) - s["obs"]).max()),
                "reward": abs(info["task_reward"] - s["reward"]),
                "shaped": abs(shaped - s["shaped"]),
            }
            flags = (done, info["success"], info["truncated_by_limit"])
            expected = (s["done"], s["success"], s["truncated"])
            if flags != expected:
                bad.append(f"{at}: done/success/truncated {flags}, the fixture {expected}")
            steps += 1
            delicate += env.world.delicate
            into = worst_delicate if env.world.delicate else worst
            for k, v in got.items():
                if v > into[k][0]:
                    into[k] = (v, at)
            if max(got.values()) > TOLERANCE:
                line = f"{at}: " + ", ".join(f"{k} {v:.1e}" for k, v in got.items())
                (delicate_off if env.world.delicate else bad).append(line)
            agent = s["agent"]
            pressed = [s["obs"][5 + 4 * c] > 0.5 for c in world.colors]
    if len(delicate_off) > DELICATE_SHARE * steps:
        bad.append(
            f"{len(delicate_off)} of {steps} steps at delicate contacts differ (at most "
            f"{DELICATE_SHARE:.0%} may)"
        )

    def table(w):
        return ", ".join(f"{k} {v:.1e}" for k, (v, _) in w.items())

    if bad:
        print(f"port check FAILED against {path} (tolerance {TOLERANCE}):", file=sys.stderr)
        for line in bad[:30]:
            print(f"  {line}", file=sys.stderr)
        print(f"  worst |diff| elsewhere: {table(worst)}", file=sys.stderr)
        return 1
    layouts = _check_layouts(fixture["layouts"])
    print(
        f"port check passed: {len(fixture['episodes'])} episodes, {steps} steps of the Rust world "
        f"replayed from its states; worst |diff| {table(worst)} (tolerance {TOLERANCE}); "
        f"done/success/truncation all equal; {delicate} steps at delicate contacts, "
        f"{len(delicate_off)} of them beyond the tolerance (worst {table(worst_delicate)}); "
        f"{layouts}"
    )
    for line in delicate_off:
        print(f"  delicate contact beyond the tolerance: {line}")
    return 0


# ---------------------------------------------------------------------------------------------
# The benchmark


def make_env(seed: int):
    def thunk():
        env = ButtonsEnv()
        env.reset(seed=seed)
        return env

    return thunk


def env_steps_per_s(n_envs: int, steps: int, seed: int) -> float:
    """The port alone: `n_envs` environments stepped in turn with seeded uniform random
    actions for `steps` env steps, resets (and their distance fields) included, as
    DummyVecEnv steps them."""
    rng = np.random.default_rng(seed)
    envs = [make_env(seed + i)() for i in range(n_envs)]
    actions = rng.uniform(-1.0, 1.0, (steps // n_envs + 1, n_envs, 3)).astype(np.float32)
    start = time.perf_counter()
    for t in range(steps // n_envs):
        for k, env in enumerate(envs):
            if env.step(actions[t, k])[2]:
                env.reset()
    return (steps // n_envs) * n_envs / (time.perf_counter() - start)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--steps", type=int, default=32_768, help="env steps to train")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--threads", type=int, default=0, help="torch threads (0: torch's own)")
    parser.add_argument("--json", action="store_true", help="also print the figures as JSON")
    parser.add_argument("--check", metavar="FIXTURE", help="check the port against firl's fixture")
    args = parser.parse_args()
    if args.check:
        sys.exit(check(args.check))

    import stable_baselines3
    import torch
    from stable_baselines3 import PPO
    from stable_baselines3.common.vec_env import DummyVecEnv

    if args.threads:
        torch.set_num_threads(args.threads)
    n_envs, n_steps, minibatches, lr = 16, 128, 8, 1e-3
    batch = n_envs * n_steps
    updates = max(math.ceil(args.steps / batch), 1)
    total = updates * batch

    def learning_rate(progress_remaining: float) -> float:
        # SB3 calls this after update u's rollout with 1 - (u + 1) * batch / total; firl's
        # update u trains at lr * (1 - u / updates).
        u = max(round((1.0 - progress_remaining) * total / batch) - 1, 0)
        return lr * (1.0 - u / updates)

    venv = DummyVecEnv([make_env(args.seed + i) for i in range(n_envs)])
    model = PPO(
        "MlpPolicy",
        venv,
        n_steps=n_steps,
        batch_size=batch // minibatches,
        n_epochs=5,
        learning_rate=learning_rate,
        gamma=0.99,
        gae_lambda=0.95,
        clip_range=0.2,
        clip_range_vf=None,
        normalize_advantage=True,
        ent_coef=0.0,
        vf_coef=0.25,
        max_grad_norm=0.5,
        target_kl=None,
        policy_kwargs={
            "net_arch": {"pi": [64, 64], "vf": [64, 64]},
            "activation_fn": torch.nn.Tanh,
            "log_std_init": -0.5,
            "ortho_init": True,
        },
        device="cpu",
        seed=args.seed,
        verbose=0,
    )
    episodes: list[tuple[float, bool]] = []
    start = time.perf_counter()
    model.learn(total_timesteps=total, callback=episode_log(episodes))
    seconds = time.perf_counter() - start
    # After the training, so that its figure is not taken in a different moment of the machine.
    port_alone = env_steps_per_s(n_envs, min(total, 8192), args.seed)
    steps = model.num_timesteps
    last = episodes[-200:]
    figures = {
        "steps_per_s": steps / seconds,
        "steps": steps,
        "seconds": seconds,
        "sb3": stable_baselines3.__version__,
        "torch": torch.__version__,
        "threads": torch.get_num_threads(),
        "episodes": len(episodes),
        "last_200_success_rate": sum(s for _, s in last) / max(len(last), 1),
        "last_200_mean_task_return": sum(r for r, _ in last) / max(len(last), 1),
        "port_alone_steps_per_s": port_alone,
    }
    print(
        f"sb3 {figures['steps_per_s']:.0f} env steps/s ({steps} steps in {seconds:.1f} s, "
        f"SB3 {figures['sb3']}, torch {figures['torch']}, {figures['threads']} threads; "
        f"the port alone {port_alone:.0f} env steps/s)"
    )
    if args.json:
        print(json.dumps(figures))


def episode_log(out: list):
    """SB3's callback (imported late) that collects every finished episode's task return and
    success into `out`."""
    from stable_baselines3.common.callbacks import BaseCallback

    class EpisodeLog(BaseCallback):
        """Collects (task return, success) of every finished training episode."""

        def __init__(self):
            super().__init__()
            self.returns = None

        def _on_step(self) -> bool:
            infos, dones = self.locals["infos"], self.locals["dones"]
            if self.returns is None:
                self.returns = [0.0] * len(infos)
            for k, (info, done) in enumerate(zip(infos, dones)):
                self.returns[k] += info["task_reward"]
                if done:
                    out.append((self.returns[k], bool(info["success"])))
                    self.returns[k] = 0.0
            return True

    return EpisodeLog()


if __name__ == "__main__":
    main()
