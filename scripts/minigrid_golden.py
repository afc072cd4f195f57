#!/usr/bin/env python3
"""Generate the golden MiniGrid fixture for firl's MiniGrid port.

The REAL Farama Minigrid package is used as the oracle: every world is built
from an explicit JSON *layout* (see below) inside a MiniGridEnv subclass, and
Minigrid's own observations, rewards, flags, agent state and carried object are
recorded while stepping (biased) random action sequences.  No Minigrid code is
copied here; it is only imported and called.

How to run (from the repository root):

    python3 -m venv .venv-golden
    .venv-golden/bin/pip install -r scripts/requirements-golden.txt
    .venv-golden/bin/python scripts/minigrid_golden.py \
        --out tests/fixtures/minigrid_golden.json --cases 400 --seed 20261212

Output is fully deterministic for a given --seed / --cases and package set.
Event statistics are printed to stderr at the end.

Layout format (the project's documented format):

    {"size": 9, "see_through_walls": true,
     "agent": {"pos": [x, y], "dir": d},
     "walls": [[x, y], ...],
     "doors": [{"pos": [x, y], "color": "red", "state": "open"|"closed"|"locked"}],
     "objects": [{"type": "key"|"ball", "color": "blue", "pos": [x, y]}]}

Square grid of side `size` with MiniGrid's outer wall border; all listed
positions are distinct interior cells, distinct from the agent position.

Fixture format ("firl-minigrid-golden/1"): one JSON object, one case per line.
Each case: {"id", "name", "layout", "actions", "steps"}; steps[0] is the state
after reset (obs/agent/carrying), steps[i+1] the state after actions[i]
(plus reward/terminated/truncated).  obs is obs["image"] (7x7x3 uint8)
flattened in numpy C order: index = (x*7 + y)*3 + c.
"""

from __future__ import annotations

import argparse
import json
import random
import sys
from importlib import metadata

import numpy as np
from minigrid.core.grid import Grid
from minigrid.core.mission import MissionSpace
from minigrid.core.world_object import Ball, Door, Key, Wall
from minigrid.minigrid_env import MiniGridEnv

FORMAT = "firl-minigrid-golden/1"
ACTION_NAMES = ["left", "right", "forward", "pickup", "drop", "toggle", "done"]
LEFT, RIGHT, FORWARD, PICKUP, DROP, TOGGLE, DONE = range(7)
COLORS = ["red", "green", "blue", "purple", "yellow", "grey"]
SIZES = [5, 6, 7, 8, 9, 11, 13, 16]
DOOR_STATES = ["open", "closed", "locked"]
# Same convention as Minigrid's DIR_TO_VEC: 0 right, 1 down, 2 left, 3 up.
DIR_VEC = [(1, 0), (0, 1), (-1, 0), (0, -1)]
# Biased action distribution (weights in percent).
ACTION_WEIGHTS = [15, 15, 35, 10, 8, 12, 5]
VIEW = 7


class LayoutEnv(MiniGridEnv):
    """A MiniGridEnv whose grid is built exactly from a layout dict."""

    def __init__(self, layout: dict):
        self.layout = layout
        super().__init__(
            mission_space=MissionSpace(mission_func=lambda: "golden"),
            grid_size=layout["size"],
            max_steps=10**6,
            see_through_walls=layout["see_through_walls"],
            agent_view_size=VIEW,
        )

    def _gen_grid(self, width, height):
        lay = self.layout
        self.grid = Grid(width, height)
        self.grid.wall_rect(0, 0, width, height)
        for x, y in lay["walls"]:
            self.grid.set(x, y, Wall())
        for d in lay["doors"]:
            st = d["state"]
            door = Door(d["color"], is_open=(st == "open"), is_locked=(st == "locked"))
            self.put_obj(door, *d["pos"])
        for o in lay["objects"]:
            cls = {"key": Key, "ball": Ball}[o["type"]]
            self.put_obj(cls(o["color"]), *o["pos"])
        self.agent_pos = tuple(lay["agent"]["pos"])
        self.agent_dir = lay["agent"]["dir"]
        self.mission = "golden"


# --------------------------------------------------------------------------
# Validation helpers
# --------------------------------------------------------------------------


def expected_cells(layout: dict) -> dict:
    n = layout["size"]
    exp = {}
    for i in range(n):
        for p in ((i, 0), (i, n - 1), (0, i), (n - 1, i)):
            exp[p] = ("wall", "grey", None)
    for x, y in layout["walls"]:
        exp[(x, y)] = ("wall", "grey", None)
    for d in layout["doors"]:
        exp[tuple(d["pos"])] = ("door", d["color"], d["state"])
    for o in layout["objects"]:
        exp[tuple(o["pos"])] = (o["type"], o["color"], None)
    return exp


def door_state(obj) -> str:
    if obj.is_open:
        return "open"
    return "locked" if obj.is_locked else "closed"


def actual_cells(env: MiniGridEnv) -> dict:
    got = {}
    for x in range(env.grid.width):
        for y in range(env.grid.height):
            obj = env.grid.get(x, y)
            if obj is None:
                continue
            st = door_state(obj) if obj.type == "door" else None
            got[(x, y)] = (obj.type, obj.color, st)
    return got


def check_layout(layout: dict) -> None:
    n = layout["size"]
    seen = {tuple(layout["agent"]["pos"])}
    ps = [tuple(p) for p in layout["walls"]]
    ps += [tuple(d["pos"]) for d in layout["doors"]]
    ps += [tuple(o["pos"]) for o in layout["objects"]]
    for p in ps + [tuple(layout["agent"]["pos"])]:
        assert 1 <= p[0] <= n - 2 and 1 <= p[1] <= n - 2, (p, n)
    for p in ps:
        assert p not in seen, ("duplicate position", p)
        seen.add(p)
    assert layout["agent"]["dir"] in range(4)
    for d in layout["doors"]:
        assert d["color"] in COLORS and d["state"] in DOOR_STATES
    for o in layout["objects"]:
        assert o["color"] in COLORS and o["type"] in ("key", "ball")


def carried(env):
    c = env.carrying
    return None if c is None else {"type": c.type, "color": c.color}


def agent_state(env):
    return [int(env.agent_pos[0]), int(env.agent_pos[1]), int(env.agent_dir)]


def image(obs) -> list:
    img = obs["image"]
    assert img.shape == (VIEW, VIEW, 3), img.shape
    assert img.dtype == np.uint8, img.dtype
    return [int(v) for v in img.flatten().tolist()]


# --------------------------------------------------------------------------
# Running a case through Minigrid
# --------------------------------------------------------------------------


class Stats:
    def __init__(self):
        self.cases = 0
        self.steps = 0
        self.door_changes = 0
        self.unlocks = 0
        self.locked_toggle_fails = 0
        self.closes = 0
        self.opens = 0
        self.pickups = 0
        self.drops = 0
        self.occlusion_cases = 0
        self.through_door = 0
        self.carry_views = 0

    def report(self, out=sys.stderr):
        print(
            f"cases={self.cases} total_steps={self.steps} "
            f"door_state_changes={self.door_changes} "
            f"(opens={self.opens} closes={self.closes} unlocks_with_key={self.unlocks}) "
            f"locked_toggle_without_matching_key={self.locked_toggle_fails} "
            f"pickups={self.pickups} drops={self.drops} "
            f"occlusion_cases={self.occlusion_cases} "
            f"steps_standing_on_open_door={self.through_door} "
            f"steps_carrying={self.carry_views}",
            file=out,
        )


def doors_snapshot(env) -> dict:
    snap = {}
    for x in range(env.grid.width):
        for y in range(env.grid.height):
            obj = env.grid.get(x, y)
            if obj is not None and obj.type == "door":
                snap[(x, y)] = door_state(obj)
    return snap


def run_case(case_id: int, name: str, layout: dict, actions: list, reset_seed: int,
             stats: Stats) -> dict:
    check_layout(layout)
    env = LayoutEnv(layout)
    obs, _ = env.reset(seed=reset_seed)
    assert agent_state(env) == [*layout["agent"]["pos"], layout["agent"]["dir"]]
    assert actual_cells(env) == expected_cells(layout), f"grid mismatch in case {case_id}"
    assert env.carrying is None

    steps = [{"obs": image(obs), "agent": agent_state(env), "carrying": carried(env)}]
    occluded = (not layout["see_through_walls"]) and 0 in steps[0]["obs"]
    for a in actions:
        before_doors = doors_snapshot(env)
        before_carry = env.carrying
        fwd = env.grid.get(*env.front_pos)
        if a == TOGGLE and fwd is not None and fwd.type == "door" and fwd.is_locked and not (
                before_carry is not None and before_carry.type == "key"
                and before_carry.color == fwd.color):
            stats.locked_toggle_fails += 1
        obs, reward, terminated, truncated, _ = env.step(a)
        after_doors = doors_snapshot(env)
        for p, st in before_doors.items():
            st2 = after_doors[p]
            if st2 != st:
                stats.door_changes += 1
                if st == "locked":
                    stats.unlocks += 1
                elif st2 == "open":
                    stats.opens += 1
                else:
                    stats.closes += 1
        if before_carry is None and env.carrying is not None:
            stats.pickups += 1
        if before_carry is not None and env.carrying is None:
            stats.drops += 1
        if env.carrying is not None:
            stats.carry_views += 1
        here = env.grid.get(*env.agent_pos)
        if here is not None and here.type == "door":
            stats.through_door += 1
        rec = {
            "obs": image(obs),
            "agent": agent_state(env),
            "carrying": carried(env),
            "reward": float(reward),
            "terminated": bool(terminated),
            "truncated": bool(truncated),
        }
        occluded = occluded or ((not layout["see_through_walls"]) and 0 in rec["obs"])
        steps.append(rec)
    env.close()
    stats.cases += 1
    stats.steps += len(actions)
    stats.occlusion_cases += int(occluded)
    return {"id": case_id, "name": name, "layout": layout, "actions": list(actions),
            "steps": steps}


# --------------------------------------------------------------------------
# Random case generation
# --------------------------------------------------------------------------


def random_actions(rng: random.Random, n: int) -> list:
    return rng.choices(range(7), weights=ACTION_WEIGHTS, k=n)


def gen_random_layout(rng: random.Random):
    """Returns (layout, prefix_actions)."""
    size = rng.choice(SIZES)
    stw = rng.random() < 0.5
    interior = [(x, y) for x in range(1, size - 1) for y in range(1, size - 1)]
    free = set(interior)

    ax, ay = rng.choice(interior)
    free.discard((ax, ay))
    adir = rng.randrange(4)

    walls, doors, objects = [], [], []

    def take(p):
        free.discard(p)
        return [p[0], p[1]]

    def near_cells(radius):
        return sorted(
            p for p in free if max(abs(p[0] - ax), abs(p[1] - ay)) <= radius
        )

    def pick_pos(near_prob=0.5, radius=2):
        if not free:
            return None
        if rng.random() < near_prob:
            cand = near_cells(radius)
            if cand:
                return rng.choice(cand)
        return rng.choice(sorted(free))

    # Optional wall line across the room (with door gaps), like MiniGrid rooms.
    max_doors = rng.randint(0, 6)
    if size >= 6 and rng.random() < 0.4:
        vertical = rng.random() < 0.5
        k = rng.randrange(1, size - 1)
        line = [(k, t) if vertical else (t, k) for t in range(1, size - 1)]
        line = [p for p in line if p in free]
        gaps = rng.sample(line, min(len(line), rng.randint(1, 2))) if line else []
        for p in line:
            if p in gaps:
                if len(doors) < max_doors:
                    doors.append({"pos": take(p), "color": rng.choice(COLORS),
                                  "state": rng.choice(DOOR_STATES)})
                # else: leave the gap as an empty (still free) cell
            else:
                walls.append(take(p))

    # Scattered interior walls.
    for _ in range(rng.randint(0, max(0, size - 2 - len(walls) // 2))):
        p = pick_pos(near_prob=0.3, radius=3)
        if p is None:
            break
        walls.append(take(p))

    # Doors.
    while len(doors) < max_doors:
        p = pick_pos(near_prob=0.6, radius=2)
        if p is None:
            break
        doors.append({"pos": take(p), "color": rng.choice(COLORS),
                      "state": rng.choices(DOOR_STATES, weights=[3, 3, 4])[0]})

    # Keys: often a key matching a locked door's colour.
    locked_colors = [d["color"] for d in doors if d["state"] == "locked"]
    for _ in range(rng.randint(0, 3)):
        p = pick_pos(near_prob=0.6, radius=2)
        if p is None:
            break
        if locked_colors and rng.random() < 0.7:
            color = rng.choice(locked_colors)
        else:
            color = rng.choice(COLORS)
        objects.append({"type": "key", "color": color, "pos": take(p)})

    for _ in range(rng.randint(0, 3)):
        p = pick_pos(near_prob=0.4, radius=2)
        if p is None:
            break
        objects.append({"type": "ball", "color": rng.choice(COLORS), "pos": take(p)})

    prefix = []
    mode = rng.random()
    if mode < 0.20 and locked_colors:
        # Key-and-lock scenario: put a key matching a locked door right in front
        # of the agent and the door on one of the agent's sides, then script a
        # pickup / turn / toggle prefix (random actions follow).
        door = rng.choice([d for d in doors if d["state"] == "locked"])
        dx, dy = door["pos"]
        # Re-position the agent next to the door if a free neighbour exists.
        spots = []
        for d_face in range(4):  # direction from agent towards the door
            vx, vy = DIR_VEC[d_face]
            apos = (dx - vx, dy - vy)
            if apos not in free:
                continue
            for turn, fdir in ((LEFT, (d_face + 1) % 4), (RIGHT, (d_face + 3) % 4)):
                fx, fy = DIR_VEC[fdir]
                kpos = (apos[0] + fx, apos[1] + fy)
                if kpos in free and kpos != apos:
                    spots.append((apos, fdir, kpos, turn))
        if spots:
            apos, fdir, kpos, turn = rng.choice(sorted(spots))
            free.add((ax, ay))
            ax, ay = apos
            free.discard(apos)
            adir = fdir
            # Wrong-colour key first sometimes (toggle must fail), else matching.
            if rng.random() < 0.25:
                wrong = rng.choice([c for c in COLORS if c != door["color"]])
                objects.append({"type": "key", "color": wrong, "pos": take(kpos)})
            else:
                objects.append({"type": "key", "color": door["color"], "pos": take(kpos)})
            prefix = [PICKUP, turn, TOGGLE]
            if rng.random() < 0.5:
                prefix += [FORWARD, FORWARD]
    elif mode < 0.45:
        # Face something interesting (door or key/ball) if one is adjacent.
        targets = [tuple(d["pos"]) for d in doors] + [tuple(o["pos"]) for o in objects]
        facing = [d for d in range(4)
                  if (ax + DIR_VEC[d][0], ay + DIR_VEC[d][1]) in targets]
        if facing:
            adir = rng.choice(facing)

    layout = {
        "size": size,
        "see_through_walls": stw,
        "agent": {"pos": [ax, ay], "dir": adir},
        "walls": sorted(walls),
        "doors": doors,
        "objects": objects,
    }
    return layout, prefix


# --------------------------------------------------------------------------
# Hand-crafted edge cases
# --------------------------------------------------------------------------


def L(size, stw, agent, d, walls=(), doors=(), objects=()):
    return {
        "size": size,
        "see_through_walls": stw,
        "agent": {"pos": list(agent), "dir": d},
        "walls": [list(w) for w in walls],
        "doors": [{"pos": list(p), "color": c, "state": s} for p, c, s in doors],
        "objects": [{"type": t, "color": c, "pos": list(p)} for t, c, p in objects],
    }


def edge_cases():
    cases = []
    spin = [LEFT, LEFT, LEFT, LEFT, RIGHT, RIGHT, RIGHT, RIGHT]
    for stw in (True, False):
        s = "stw" if stw else "occl"
        # Corners facing out of the grid; the view extends past the border.
        cases.append((f"corner_top_left_facing_up_{s}", L(7, stw, (1, 1), 3), spin + [FORWARD, DONE]))
        cases.append((f"corner_top_left_facing_left_{s}", L(9, stw, (1, 1), 2), spin))
        cases.append((f"corner_bottom_right_facing_down_{s}", L(9, stw, (7, 7), 1), spin + [FORWARD]))
        cases.append((f"corner_big_grid_{s}", L(16, stw, (14, 1), 0, walls=[(12, 3), (13, 5)]),
                      spin + [RIGHT, FORWARD, FORWARD, FORWARD, LEFT, FORWARD]))
        # Size-5 grid, agent in the middle and on the edge.
        cases.append((f"size5_center_{s}", L(5, stw, (2, 2), 0,
                                            objects=[("ball", "green", (3, 2))]),
                      spin + [PICKUP, LEFT, FORWARD, DROP, RIGHT, RIGHT, FORWARD, DONE]))
        cases.append((f"size5_edge_{s}", L(5, stw, (1, 3), 3, walls=[(2, 2)],
                                          doors=[((3, 1), "yellow", "closed")]),
                      [FORWARD, FORWARD, RIGHT, FORWARD, FORWARD, TOGGLE, FORWARD, LEFT, LEFT] + spin))
        # Carrying a key while looking around.
        cases.append((f"carry_key_look_around_{s}", L(8, stw, (3, 3), 0,
                                                      walls=[(5, 2), (5, 3), (5, 4)],
                                                      objects=[("key", "purple", (4, 3)),
                                                               ("ball", "red", (2, 5))]),
                      [PICKUP] + spin + [FORWARD, LEFT, FORWARD, RIGHT, RIGHT, RIGHT]))
        # Wrong key does not open a locked door; the matching key does.
        # Wall column x=4 with a locked red door at (4,3).
        cases.append((f"locked_door_wrong_then_right_key_{s}", L(
            7, stw, (3, 3), 0,
            walls=[(4, 1), (4, 2), (4, 4), (4, 5)],
            doors=[((4, 3), "red", "locked")],
            objects=[("key", "blue", (3, 2)), ("key", "red", (3, 4))]),
            [TOGGLE,                   # no key: stays locked
             LEFT, PICKUP, RIGHT,      # carry blue key, face door
             TOGGLE, FORWARD,          # wrong key: stays locked, forward blocked
             LEFT, DROP, RIGHT,        # drop blue key back
             RIGHT, PICKUP, LEFT,      # carry red key, face door
             TOGGLE,                   # unlock -> open
             FORWARD,                  # stand on the open door
             LEFT, RIGHT, RIGHT, LEFT,  # look around from the door cell
             FORWARD,                  # through to (5,3)
             LEFT, LEFT,               # face the door again
             TOGGLE, FORWARD,          # close it; forward blocked
             TOGGLE, TOGGLE, TOGGLE,   # open, close, open (now unlocked)
             FORWARD, FORWARD, DONE]))
        # Drop onto occupied cells (ball, wall, door, key) is a no-op; pickup
        # while already carrying is a no-op.
        cases.append((f"drop_occupied_and_double_pickup_{s}", L(
            7, stw, (3, 3), 0,
            doors=[((3, 2), "green", "open")],
            objects=[("key", "yellow", (4, 3)), ("ball", "blue", (3, 4)),
                     ("key", "grey", (2, 3))]),
            [PICKUP, DROP, PICKUP,         # pick key, drop back, pick again
             RIGHT, DROP, PICKUP,          # facing ball: drop no-op, pickup no-op
             RIGHT, DROP, PICKUP,          # facing grey key: drop no-op, pickup no-op
             RIGHT, DROP, TOGGLE, DROP,    # facing open door: drop no-op; close; drop no-op
             TOGGLE, FORWARD, FORWARD,     # re-open, walk onto the door, then to (3,1)
             DROP, LEFT, DROP,             # facing border wall: no-op; facing free (2,1): drop
             LEFT, DROP, RIGHT, PICKUP,    # nothing carried: no-op; pick the key up again
             DONE]))
        # Close an open door, walk through an open door.
        cases.append((f"close_open_walk_through_{s}", L(
            9, stw, (2, 4), 0,
            walls=[(4, y) for y in range(1, 8) if y != 4],
            doors=[((4, 4), "purple", "open")],
            objects=[("ball", "yellow", (6, 4))]),
            [FORWARD, TOGGLE, FORWARD, TOGGLE, FORWARD, FORWARD, FORWARD,
             LEFT, RIGHT, RIGHT, LEFT, FORWARD, PICKUP, LEFT, LEFT, FORWARD,
             FORWARD, TOGGLE, FORWARD, FORWARD, LEFT, LEFT, TOGGLE]))
        # Occlusion behind a wall column with a closed door.
        cases.append((f"occluding_wall_with_closed_door_{s}", L(
            11, stw, (5, 8), 3,
            walls=[(x, 5) for x in range(1, 10) if x != 5],
            doors=[((5, 5), "blue", "closed")],
            objects=[("ball", "purple", (5, 3)), ("key", "green", (3, 2))]),
            [FORWARD, FORWARD, TOGGLE, LEFT, RIGHT, FORWARD, FORWARD, TOGGLE,
             LEFT, RIGHT, RIGHT, LEFT]))
    return cases


# --------------------------------------------------------------------------


def main():
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--out", required=True)
    ap.add_argument("--cases", type=int, default=400)
    ap.add_argument("--seed", type=int, default=20261212)
    args = ap.parse_args()

    rng = random.Random(args.seed)
    stats = Stats()
    cases = []

    for name, layout, acts in edge_cases():
        cases.append(run_case(len(cases), name, layout, acts, rng.randrange(2**31), stats))

    n_random = max(0, args.cases - len(cases))
    for _ in range(n_random):
        layout, prefix = gen_random_layout(rng)
        n = rng.randint(20, 60)
        acts = (prefix + random_actions(rng, n))[:n] if prefix else random_actions(rng, n)
        cases.append(run_case(len(cases), "random", layout, acts, rng.randrange(2**31), stats))

    header = {
        "format": FORMAT,
        "generator": "scripts/minigrid_golden.py",
        "minigrid_version": metadata.version("minigrid"),
        "gymnasium_version": metadata.version("gymnasium"),
        "numpy_version": metadata.version("numpy"),
        "seed": args.seed,
        "actions": ACTION_NAMES,
    }
    dumps = lambda o: json.dumps(o, separators=(",", ":"))
    head = dumps(header)[:-1]  # strip closing brace
    body = ",\n".join(dumps(c) for c in cases)
    text = head + ',"cases":[\n' + body + "\n]}\n"
    with open(args.out, "w") as f:
        f.write(text)

    # Re-load and sanity-check the written file.
    with open(args.out) as f:
        data = json.load(f)
    assert data["format"] == FORMAT and len(data["cases"]) == len(cases)
    for c in data["cases"]:
        assert len(c["steps"]) == len(c["actions"]) + 1
        for st in c["steps"]:
            assert len(st["obs"]) == VIEW * VIEW * 3
            assert all(isinstance(v, int) and 0 <= v <= 255 for v in st["obs"])

    stats.report()
    print(f"wrote {args.out}: {len(text)} bytes", file=sys.stderr)


if __name__ == "__main__":
    main()
