#!/usr/bin/env python3
"""Stable-Baselines3's PPO env steps/s at rl-zoo's MiniGrid configuration, on firl's
OpenOneDoor(red) task rebuilt in the real Farama Minigrid: the figure `firl bench ppo
--sb3 <this script's python>` prints beside its own.

The task is firl's: a 9x9 room, the red door and 2-5 other doors (each other one open with
probability 1/2) on random interior cells, the agent on another random cell facing a random
way; opening the red door ends the episode with reward 1 - 0.9 * steps / 21 (firl's speed
shaping, on in its training), opening any other door ends it with reward -1; 21 steps at
most. The observation is Minigrid's 7x7x3 egocentric image, flattened to 147 values
(ImgObsWrapper, FlattenObservation). No Minigrid code is copied here; it is imported.

The PPO configuration is rl-zoo's for MiniGrid (hyperparams/ppo.yml, the MiniGrid entries):
8 envs (DummyVecEnv), n_steps 128, batch_size 64, n_epochs 10, gamma 0.99, gae_lambda 0.95,
learning_rate 2.5e-4, clip_range 0.2, ent_coef 0.0, and SB3's default MlpPolicy (two hidden
layers of 64, tanh). rl-zoo's entries also wrap the env in FlatObsWrapper (the mission text
too) and VecNormalize; here the observation is firl's 147 values, not normalised, so both
sides learn from the same inputs (VecNormalize would only add work to SB3's side). The CPU only; torch's intra-op threads as torch picks them (all cores)
unless --threads is given.

How to run (from the repository root):

    python3 -m venv .venv-sb3
    .venv-sb3/bin/pip install -r scripts/sb3_requirements.txt minigrid==3.2.0
    .venv-sb3/bin/python scripts/sb3_ppo_bench.py --steps 32768

It prints one line, `sb3 <steps/s> env steps/s (<steps> steps in <s> s, SB3 <v>, torch <v>,
<n> threads)`, then the same as JSON on the next line with --json.
"""

from __future__ import annotations

import argparse
import json
import time

import gymnasium as gym
import minigrid
import numpy as np
import stable_baselines3
import torch
from minigrid.core.grid import Grid
from minigrid.core.mission import MissionSpace
from minigrid.core.world_object import Door
from minigrid.minigrid_env import MiniGridEnv
from minigrid.wrappers import ImgObsWrapper
from stable_baselines3 import PPO
from stable_baselines3.common.vec_env import DummyVecEnv

COLORS = ["red", "green", "blue", "purple", "yellow", "grey"]
SIZE = 9
MAX_STEPS = 3 * (SIZE - 2)


class OpenOneDoor(MiniGridEnv):
    """firl's OpenOneDoor(red) in Minigrid's world."""

    def __init__(self, **kwargs):
        super().__init__(
            mission_space=MissionSpace(mission_func=lambda: "open the red door"),
            grid_size=SIZE,
            max_steps=MAX_STEPS,
            see_through_walls=False,
            **kwargs,
        )

    def _gen_grid(self, width, height):
        self.grid = Grid(width, height)
        self.grid.wall_rect(0, 0, width, height)
        cells = [(x, y) for y in range(1, height - 1) for x in range(1, width - 1)]
        order = self.np_random.permutation(len(cells))
        free = iter(cells[i] for i in order)
        self.target = Door("red", is_open=False)
        self.grid.set(*next(free), self.target)
        others = [c for c in COLORS if c != "red"]
        self.np_random.shuffle(others)
        for color in others[: int(self.np_random.integers(2, 6))]:
            is_open = bool(self.np_random.integers(0, 2))
            self.grid.set(*next(free), Door(color, is_open=is_open))
        self.agent_pos = np.array(next(free))
        self.agent_dir = int(self.np_random.integers(0, 4))
        self.mission = "open the red door"

    def step(self, action):
        front = self.grid.get(*self.front_pos)
        was_open = isinstance(front, Door) and front.is_open
        obs, reward, terminated, truncated, info = super().step(action)
        if self.target.is_open:
            reward, terminated = self._reward(), True
        elif isinstance(front, Door) and front.is_open and not was_open:
            # Opening any other door fails the episode, as in firl.
            reward, terminated = -1.0, True
        return obs, reward, terminated, truncated, info

    def _reward(self):
        return 1 - 0.9 * (self.step_count / self.max_steps)


def make_env(seed: int):
    def thunk():
        env = gym.wrappers.FlattenObservation(ImgObsWrapper(OpenOneDoor()))
        env.reset(seed=seed)
        return env

    return thunk


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--steps", type=int, default=32_768, help="env steps to train")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--threads", type=int, default=0, help="torch threads (0: torch's own)")
    parser.add_argument("--json", action="store_true", help="also print the figures as JSON")
    args = parser.parse_args()
    if args.threads:
        torch.set_num_threads(args.threads)
    venv = DummyVecEnv([make_env(args.seed + i) for i in range(8)])
    model = PPO(
        "MlpPolicy",
        venv,
        n_steps=128,
        batch_size=64,
        n_epochs=10,
        gamma=0.99,
        gae_lambda=0.95,
        learning_rate=2.5e-4,
        clip_range=0.2,
        ent_coef=0.0,
        device="cpu",
        seed=args.seed,
        verbose=0,
    )
    start = time.perf_counter()
    model.learn(total_timesteps=args.steps)
    seconds = time.perf_counter() - start
    steps = model.num_timesteps
    figures = {
        "steps_per_s": steps / seconds,
        "steps": steps,
        "seconds": seconds,
        "sb3": stable_baselines3.__version__,
        "torch": torch.__version__,
        "minigrid": minigrid.__version__,
        "threads": torch.get_num_threads(),
    }
    print(
        f"sb3 {figures['steps_per_s']:.0f} env steps/s ({steps} steps in {seconds:.1f} s, "
        f"SB3 {figures['sb3']}, torch {figures['torch']}, {figures['threads']} threads)"
    )
    if args.json:
        print(json.dumps(figures))


if __name__ == "__main__":
    main()
