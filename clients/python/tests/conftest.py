"""Fixtures: the repository's real `firl serve` binary on 127.0.0.1 (a free port chosen by the
OS, read back from its log) with a fresh data directory, and clients of it.

The binary is $FIRL_BIN, else target/debug/firl of this checkout (`cargo build --bin firl`).
"""

from __future__ import annotations

import os
import re
import subprocess
import time
from pathlib import Path

import gymnasium as gym
import numpy as np
import pytest

import box_skills
import firl
import firl.minigrid as fm
from firl import skills

REPO = Path(__file__).resolve().parents[3]
SERVING = re.compile(r"firl serving addr=(\S+)")


def firl_bin() -> Path:
    path = Path(os.environ.get("FIRL_BIN") or REPO / "target" / "debug" / "firl")
    if not path.is_file():
        pytest.exit(f"no firl binary at {path}: run `cargo build --bin firl` or set FIRL_BIN", 2)
    return path


def run_firl(*args: str, timeout: float = 120) -> str:
    """Runs a firl command to its end; its stdout."""
    done = subprocess.run(
        [str(firl_bin()), *args], capture_output=True, text=True, timeout=timeout, check=False
    )
    if done.returncode != 0:
        raise AssertionError(f"firl {' '.join(args)} exited {done.returncode}: {done.stderr}")
    return done.stdout


class Server:
    """`firl serve` on 127.0.0.1:0 with its data in `data_dir`; `address` once it serves."""

    def __init__(self, data_dir: Path, *extra: str):
        self.data_dir = data_dir
        self.log_path = data_dir.parent / f"{data_dir.name}.log"
        self._log = open(self.log_path, "w")
        self.process = subprocess.Popen(
            [
                str(firl_bin()),
                "serve",
                "--listen",
                "127.0.0.1:0",
                "--data-dir",
                str(data_dir),
                *extra,
            ],
            stdout=self._log,
            stderr=subprocess.STDOUT,
            stdin=subprocess.DEVNULL,
            env={k: v for k, v in os.environ.items() if not k.startswith("FIRL_")},
        )
        self.address = self._wait_serving(timeout=60)

    def _wait_serving(self, timeout: float) -> str:
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            found = SERVING.search(self.log_path.read_text())
            if found:
                return found.group(1)
            if self.process.poll() is not None:
                raise AssertionError(f"firl serve exited {self.process.returncode}:\n{self.log()}")
            time.sleep(0.05)
        self.stop()
        raise AssertionError(f"firl serve did not serve within {timeout} s:\n{self.log()}")

    def log(self) -> str:
        return self.log_path.read_text()

    def client(self, **kwargs) -> firl.Client:
        return firl.Client(self.address, **kwargs)

    def stop(self) -> None:
        if self.process.poll() is None:
            self.process.terminate()
            try:
                self.process.wait(timeout=20)
            except subprocess.TimeoutExpired:
                self.process.kill()
                self.process.wait()
        self._log.close()


@pytest.fixture(scope="session")
def server(tmp_path_factory):
    """One server with the built-in OpenDoors skills for the whole session (tests use task
    and skill names of their own)."""
    s = Server(tmp_path_factory.mktemp("firl") / "data")
    yield s
    s.stop()


@pytest.fixture
def client(server):
    with server.client(token=None) as c:
        c.wait_ready()
        yield c


@pytest.fixture(scope="session")
def nets():
    return box_skills.nets()


@pytest.fixture(scope="session")
def box_task(server, nets):
    """Skills box-left and box-mlp (box_skills), a task over them reading s^m (one flag), a
    demonstration where flag-0 steps take action 0 (only box-left agrees) and flag-1 steps
    box-mlp's action 1 (only box-mlp agrees), and a fitted controller: with flag 1 the task
    acts as box-mlp, which also plays CartPole (test_gym)."""
    with server.client(token=None) as c:
        for name, tensors in nets.items():
            c.put_skill(
                f"box-{name}",
                skills.numpy_weights(tensors, activation="tanh"),
                skills.box([box_skills.OBS]),
                skills.discrete(2),
                description=f"test skill {name}",
                labels={"suite": "python"},
            )
        c.create_task("box-task", ["box-left", "box-mlp"], observation="minimal", fit={"seed": 3})
        rng = np.random.default_rng(11)
        obs = box_skills.observations(rng, nets["mlp"], want=1, n=16)
        # Each phase ends with a rewarded step, as a door opening does.
        steps = [(o, 0, float(k == 7), [0.0]) for k, o in enumerate(obs[:8])]
        steps += [(o, 1, float(k == 7), [1.0]) for k, o in enumerate(obs[8:])]
        demo = c.upload_demonstration("box-task", steps, description="two phases")
        job = c.fit("box-task", progress=False)
    return {"demo": demo, "job": job, "steps": steps}


def builtin_pool(client) -> list[str]:
    return [s.name for s in client.list_skills(labels={"source": "builtin"})]


def first_solvable_seed(env) -> int:
    for seed in range(1000):
        env.reset(seed=seed)
        if fm.solvable(env):
            return seed
    raise AssertionError("no solvable OpenDoors episode among seeds 0..999")


def fitted_door_task(client, name: str, *, size: int = 9, encode=None) -> dict:
    """A 3-door task over the built-in pool fitted from one scripted demonstration, recorded
    on a size×size OpenDoors grid (the first solvable seed from 0) with `encode` (default:
    the 147 image values alone)."""
    client.create_task(name, builtin_pool(client), observation="minimal", fit={"seed": 0})
    env = gym.make(fm.ENV_ID, size=size)
    seed = first_solvable_seed(env)
    recorder = firl.Recorder(env, encode=encode, minimal=fm.minimal)
    recording = recorder.record(fm.Demonstrator(), seed=seed)
    assert recording.info["success"] and recording.total_reward == 3
    uploaded = recorder.upload(client, name)
    job = client.fit(name, progress=False)
    return {"name": name, "recording": recording, "uploaded": uploaded, "job": job}


@pytest.fixture(scope="session")
def minigrid_task(server):
    """A 3-door task over the built-in (unseen-cell) pool, fitted from one scripted
    demonstration whose steps carry only the 147 image values."""
    with server.client(token=None) as c:
        return fitted_door_task(c, "minigrid-3")
