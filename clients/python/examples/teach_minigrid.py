#!/usr/bin/env python3
"""Teach a Minigrid OpenDoors task from one demonstration, training nothing.

Against a running `firl serve` (its built-in pool of six door skills): creates a task over
that pool, records one demonstration on the real Farama Minigrid with the scripted
demonstrator, uploads it, fits the controller on the server (progress bar), then plays N
held-out episodes (seeds the demonstration did not use) through one ActStream, and prints the
success rate. It sends only what the environment gives: MiniGrid's 147 image values a step
(and s^m, the target doors' open flags), in the demonstration and in play; the server
computes the door memory and unseen-cell counts its pool reads. With --client-record it
sends the client-side record instead (175 values a step, from the env's true pose).

    firl serve &                                   # or: cargo run --release -- serve
    python clients/python/examples/teach_minigrid.py --episodes 500
    python clients/python/examples/teach_minigrid.py --episodes 500 --doors 4
"""

from __future__ import annotations

import argparse
import math
import sys
import time
from collections.abc import Sequence
from typing import Any

import gymnasium as gym
import numpy as np

import firl
import firl.minigrid as fm

ORDERS = {3: ("red", "blue", "yellow"), 4: ("red", "blue", "yellow", "green")}


def arguments(argv: Sequence[str] | None = None) -> argparse.Namespace:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--server", default="127.0.0.1:50051", help="host:port, http://… or https://…")
    p.add_argument("--token", help="bearer token (default: $FIRL_TOKEN); needs role instructor")
    p.add_argument("--ca", help="PEM of the CA that signed the server's certificate (https)")
    p.add_argument("--cert", help="client certificate PEM (mutual TLS)")
    p.add_argument("--key", help="client key PEM (mutual TLS)")
    p.add_argument(
        "--doors",
        type=int,
        choices=sorted(ORDERS),
        default=3,
        help="3: red, blue, yellow; 4: then green (default 3)",
    )
    p.add_argument(
        "--episodes", type=int, default=500, help="held-out episodes to play (default 500)"
    )
    p.add_argument(
        "--demo-seed",
        type=int,
        default=0,
        help="reset seed of the demonstration (the next solvable one from here; default 0)",
    )
    p.add_argument(
        "--eval-seed",
        type=int,
        default=1_000_000,
        help="held-out episodes use seeds eval-seed, eval-seed+1, … (default 1000000)",
    )
    p.add_argument("--fit-seed", type=int, default=0, help="seed of the controller fit (default 0)")
    p.add_argument("--task", help="task name (default: teach-minigrid-<order>, numbered if taken)")
    p.add_argument(
        "--client-record",
        action="store_true",
        help="send the door memory and unseen-cell counts computed here from the env's pose "
        "(175 values a step) instead of the 147 image values alone",
    )
    p.add_argument("--no-progress", action="store_true", help="no progress bars")
    p.add_argument(
        "--min-success",
        type=float,
        default=0.0,
        help="exit with status 1 when the success rate is below this (CI's check; default 0)",
    )
    return p.parse_args(argv)


def builtin_pool(client: firl.Client) -> list[str]:
    """The server's built-in OpenDoors skills, in colour order."""
    skills = client.list_skills(labels={"world": "minigrid-opendoors", "source": "builtin"})
    if not skills:
        sys.exit(
            f"error: {client.server} has no built-in OpenDoors skills "
            "(was it started with --no-seed?)"
        )
    rank = {f"open-{c}": k for k, c in enumerate(fm.COLORS)}
    return sorted((s.name for s in skills), key=lambda n: (rank.get(n, len(rank)), n))


def create_task(
    client: firl.Client, name: str | None, order: Sequence[str], pool: list[str], fit_seed: int
) -> str:
    """Creates the task; without --task, numbers the default name until one is free."""
    base = name or "teach-minigrid-" + "-".join(order)
    for k in range(1, 1000):
        candidate = base if k == 1 else f"{base}-{k}"
        try:
            client.create_task(
                candidate,
                pool,
                observation="minimal",
                fit={"seed": fit_seed},
                description=f"open the {', '.join(order)} doors in order (Minigrid, one demo)",
            )
            return candidate
        except firl.FirlError as e:
            if e.code_name != "ALREADY_EXISTS" or name:
                raise
    sys.exit(f"error: no free task name {base}-N")


def encoder(client_record: bool) -> Any:
    """What a step sends: the 147 image values (the server computes the rest), or with
    `client_record` the image followed by the client-side record."""
    return fm.MinigridObservation(memory=True) if client_record else fm.image


def record_demonstration(env: gym.Env[Any, Any], seed: int, client_record: bool) -> firl.Recording:
    """One demonstration by the scripted demonstrator, on the first solvable seed from `seed`.
    Whatever its steps send, the stored demonstration has the door memory and unseen-cell
    counts, so it serves any of the built-in pools."""
    recorder = firl.Recorder(env, encode=encoder(client_record), minimal=fm.minimal)
    for s in range(seed, seed + 1000):
        env.reset(seed=s)
        if fm.solvable(env):
            recording = recorder.record(fm.Demonstrator(), seed=s)
            assert recording.info["success"], "the demonstrator's plan completes the episode"
            return recording
    sys.exit(f"error: no solvable episode among seeds {seed}..{seed + 999}")


def wilson(successes: int, n: int, z: float = 1.96) -> tuple[float, float]:
    """95% Wilson score interval of a success rate."""
    if n == 0:
        return 0.0, 1.0
    p = successes / n
    centre = (p + z * z / (2 * n)) / (1 + z * z / n)
    half = z * math.sqrt(p * (1 - p) / n + z * z / (4 * n * n)) / (1 + z * z / n)
    return centre - half, centre + half


def main(argv: Sequence[str] | None = None) -> float:
    args = arguments(argv)
    order = ORDERS[args.doors]
    env = gym.make(fm.ENV_ID, order=order)
    with firl.Client(
        args.server, token=args.token, ca=args.ca, cert=args.cert, key=args.key
    ) as client:
        client.wait_ready()
        pool = builtin_pool(client)
        task = create_task(client, args.task, order, pool, args.fit_seed)
        print(f"created task {task!r} over the server's pool: {', '.join(pool)}")

        demo = record_demonstration(env, args.demo_seed, args.client_record)
        print(
            f"recorded a demonstration with the scripted demonstrator: seed {demo.seed}, "
            f"{len(demo)} steps, return {demo.total_reward:g}"
        )
        uploaded = client.upload_demonstration(
            task,
            demo.steps,
            description=f"scripted demonstrator, Minigrid reset seed {demo.seed}",
            grid_size=demo.grid_size,
        )
        sent = int(np.size(demo.steps[0].observation))
        print(f"uploaded demonstration {uploaded.id} ({uploaded.steps} steps, {sent} values each)")

        job = client.fit(task, progress=not args.no_progress)
        print(
            f"fit job {job.id} succeeded: controller version {job.controller_version}, "
            f"{job.epoch} epochs, loss {job.loss:.2e}"
        )

        seeds = range(args.eval_seed, args.eval_seed + args.episodes)
        if demo.seed in seeds:
            sys.exit(f"error: the demonstration's seed {demo.seed} is among the held-out seeds")
        started = time.perf_counter()
        agent = firl.Agent(client, task, minimal=fm.minimal, encode=encoder(args.client_record))
        with agent:
            results = firl.play(env, agent, seeds, progress=not args.no_progress)
        took = time.perf_counter() - started
    wins = sum(r.success for r in results)
    steps = sum(r.steps for r in results)
    low, high = wilson(wins, len(results))
    rate = wins / max(1, len(results))
    print(
        f"played {len(results)} held-out episodes through ActStream ({steps} steps, "
        f"{steps / took:.0f} steps/s, {sent} values per step)"
    )
    print(
        f"success: {wins}/{len(results)} held-out episodes ({100 * rate:.1f}%, "
        f"95% interval {100 * low:.1f}–{100 * high:.1f}%), {len(order)} doors"
    )
    if rate < args.min_success:
        sys.exit(f"error: success rate {rate:.3f} is below --min-success {args.min_success}")
    return rate


if __name__ == "__main__":
    main()
