#!/usr/bin/env python3
"""Farama Minigrid's env steps/s on firl's OpenDoors(red, blue, yellow) task, random actions:
the figure `firl bench env --minigrid <this script's python>` prints beside its own.

The task is the Python client's port of firl's task to the real Minigrid
(`firl.minigrid.OpenDoorsEnv`, clients/python: the same episode distribution, rewards and step
limit, 9x9, walls not see-through, 28 steps). Each step is `env.step(action)`, which computes
Minigrid's observation (the 7x7x3 egocentric image and its visibility) as firl's "step +
observation" rows do, and an ended episode is reset, as firl's rows amortise their resets.
No Minigrid code is copied here; it is imported.

How to run (from the repository root; the client's `minigrid` extra brings Minigrid):

    python3 -m venv .venv && .venv/bin/pip install './clients/python[minigrid]'
    .venv/bin/python scripts/minigrid_env_bench.py --steps 50000

It prints one line, `minigrid <steps/s> env steps/s (<steps> steps in <s> s, best of <r>,
Minigrid <v>)`, then the same as JSON on the next line with --json.
"""

from __future__ import annotations

import argparse
import json
import time

import minigrid
import numpy as np
from firl.minigrid import OpenDoorsEnv


def steps_per_second(steps: int, seed: int) -> tuple[float, float]:
    """Seconds for `steps` random-action steps (resets included), and steps/s."""
    env = OpenDoorsEnv(order=("red", "blue", "yellow"))
    rng = np.random.default_rng(seed)
    actions = rng.integers(0, 7, size=steps)
    env.reset(seed=seed)
    episode = 0
    start = time.perf_counter()
    for a in actions:
        _, _, terminated, truncated, _ = env.step(int(a))
        if terminated or truncated:
            episode += 1
            env.reset(seed=seed + episode)
    elapsed = time.perf_counter() - start
    return elapsed, steps / elapsed


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--steps", type=int, default=50_000, help="env steps per round")
    parser.add_argument("--rounds", type=int, default=3, help="rounds; the best is reported")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--json", action="store_true", help="also print the figures as JSON")
    args = parser.parse_args()
    if args.steps < 1 or args.rounds < 1:
        parser.error("--steps and --rounds must be at least 1")
    elapsed, rate = min(
        (steps_per_second(args.steps, args.seed + r) for r in range(args.rounds)),
        key=lambda t: t[0],
    )
    print(
        f"minigrid {rate:.0f} env steps/s ({args.steps} steps in {elapsed:.2f} s, best of "
        f"{args.rounds}, Minigrid {minigrid.__version__})"
    )
    if args.json:
        print(
            json.dumps(
                {
                    "steps_per_s": rate,
                    "steps": args.steps,
                    "seconds": elapsed,
                    "rounds": args.rounds,
                    "minigrid": minigrid.__version__,
                }
            )
        )


if __name__ == "__main__":
    main()
