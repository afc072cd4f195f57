#!/usr/bin/env python3
"""Generate Stable-Baselines3 policy fixtures for firl's SB3 inference path.

What it makes
-------------
For each of seven small SB3 models (PPO, A2C, SAC, TD3, DQN; see MODELS below)
this script builds the model with real PyTorch + Stable-Baselines3, trains it
briefly on CPU (a few thousand steps, so the weights are not just the init),
and writes two files into --out:

  <name>.safetensors  ``model.policy.state_dict()`` saved with
                      ``safetensors.torch.save_file``, with SB3's OWN key names
                      (``mlp_extractor.policy_net.0.weight``, ``action_net.weight``,
                      ``log_std``, ``actor.latent_pi.0.weight``, ``actor.mu.weight``,
                      ``critic.qf0.0.weight``, ``q_net.q_net.0.weight`` ...), every
                      tensor contiguous float32 (cloned, so nothing shares memory).
  <name>.json         metadata plus the oracle: >= 200 observations and, for each,
                      ``model.predict(np.array(obs, dtype=np.float32),
                      deterministic=True)[0]`` called one observation at a time
                      (int for Discrete, list of floats for Box).

JSON fields: name, algorithm, sb3_version, torch_version, env,
observation_space {shape, low, high} (an infinite bound is written as null),
action_space {"kind":"discrete","n"} | {"kind":"box","low","high"},
net_arch (hidden widths of the ACTOR), activation ("tanh"|"relu", of the actor),
squash (true: the actor output goes through tanh and is rescaled from [-1,1] to
[low,high] by SB3's unscale_action; false: SB3 clips the Gaussian mean to
[low,high]), keys [{name, shape, dtype}], actor {layers, hidden_activation,
output} (which Linear layers, in order, make the deterministic actor; the hidden
activation is applied after every layer but the last), observations, actions,
raw_outputs (torch outputs BEFORE argmax / clip / rescale: logits, Q-values,
Gaussian mean, SAC pre-tanh mu, TD3 post-tanh mu; informational, for tolerance
checks), min_margin (discrete: smallest top1-top2 gap of raw_outputs over the
observations; near-ties are filtered out), notes, sha256 (of the .safetensors).

Floats are written as the shortest decimal that round-trips the float32 value,
so parsing them as f32 gives back exactly the values that were fed to predict /
that predict returned.

Before writing anything the script checks that a plain numpy (float64)
re-implementation of each actor -- matmuls with the state_dict, activation,
argmax / clip / tanh-rescale -- reproduces predict on EVERY observation
(assert; the max abs difference is printed for Box actions).

How to run (from the repository root)
-------------------------------------

    python3 -m venv /work/venv-sb3
    /work/venv-sb3/bin/pip install -r scripts/sb3_requirements.txt
    /work/venv-sb3/bin/python scripts/sb3_fixtures.py --out tests/fixtures/sb3

Everything is seeded (python/numpy/torch via SB3's set_random_seed, torch
single-threaded and deterministic algorithms, env + action-space seeds, and a
per-model numpy Generator for the observation sets), so a rerun with the same
package set on the same CPU type gives byte-identical files (compare the
printed sha256 column). The whole run takes ~30-40 s on 2 CPU cores.

VecNormalize fixture
--------------------
``ppo_cartpole_vecnorm`` is PPO trained on CartPole inside SB3's ``VecNormalize``
(norm_obs and norm_reward, clip_obs 10, epsilon 1e-8, so the running statistics are
those of 4096 real steps). Its JSON also holds ``vec_normalize`` {mean, var (float64, as
``repr`` writes them), epsilon, clip_obs, norm_obs, norm_reward, count} and
``normalized_observations``: ``venv.normalize_obs(raw)`` (SB3's float64 numpy, then
float32), the inputs ``actions`` were predicted on:
``model.predict(venv.normalize_obs(raw), deterministic=True)``. ``observations`` stay the
raw ones a client sends. Some of them lie beyond the clip (``clipped_observations`` counts
those with at least one clamped value). ``service_normalisation`` reports how far the
service's float32 formula ``clamp((raw - f32(mean)) / f32(sqrt(var + epsilon)), +-clip)``
is from SB3's inputs (values bit-identical, largest difference in float32 ulps and
absolute) and asserts that the numpy actor takes SB3's action on EVERY fixture
observation from the service's inputs too. It is made only when named
(``--only ppo_cartpole_vecnorm``), and ``--only`` leaves the other files untouched.

One deliberate deviation from plain training: ppo_pendulum's action_net is
multiplied by 12 after training (see MODELS), because SB3-default PPO keeps
the Gaussian mean far inside [-2, 2] after a few thousand steps and predict's
clipping would otherwise never be exercised. Its json says so (notes,
action_net_scale).
"""

from __future__ import annotations

import argparse
import hashlib
import json
import os
import sys
import time

os.environ.setdefault("CUDA_VISIBLE_DEVICES", "")
os.environ.setdefault("OMP_NUM_THREADS", "1")
os.environ.setdefault("MKL_NUM_THREADS", "1")

import gymnasium as gym  # noqa: E402
import numpy as np  # noqa: E402
import safetensors.torch  # noqa: E402
import stable_baselines3 as sb3  # noqa: E402
import torch  # noqa: E402
from gymnasium import spaces  # noqa: E402
from stable_baselines3 import A2C, DQN, PPO, SAC, TD3  # noqa: E402
from stable_baselines3.common.utils import set_random_seed  # noqa: E402
from stable_baselines3.common.vec_env import DummyVecEnv, VecNormalize  # noqa: E402

torch.set_num_threads(1)
torch.use_deterministic_algorithms(True)

SEED = 20260501
# A discrete fixture observation is dropped when its top-1/top-2 gap (float64
# reference) is below this: a Rust f32 implementation with another summation
# order could legitimately flip such a near-tie.
MIN_MARGIN = 1e-4


# --------------------------------------------------------------------------
# Tiny custom env: a flattened MiniGrid 7x7x3 egocentric image.
# --------------------------------------------------------------------------
class FlatMiniGridEnv(gym.Env):
    """Random valid flattened MiniGrid egocentric images, Discrete(7) actions.

    obs: Box(0, 10, (147,), float32), cell-major: index = cell*3 + channel with
    channel 0 = object (0..10), 1 = colour (0..5), 2 = state (0..2), all
    integer-valued floats.  Following MiniGrid's flattening of obs["image"]
    (index = (x*7 + y)*3 + c), the agent sits at view (x=3, y=6) facing up, so
    the cell ahead is (3, 5) -> cell 26 -> flat index 78 (its object channel).
    Reward: +1 for action 2 ("forward") when the cell ahead is empty (object 1),
    +0.5 for a turn (action 0/1) when it is a wall (object 2), else 0.
    Every step draws a fresh random image; episodes are truncated at 32 steps.
    """

    AHEAD = (3 * 7 + 5) * 3
    metadata: dict = {"render_modes": []}

    def __init__(self):
        super().__init__()
        self.observation_space = spaces.Box(0.0, 10.0, shape=(147,), dtype=np.float32)
        self.action_space = spaces.Discrete(7)
        self._obs = None
        self._t = 0

    @staticmethod
    def random_image(rng: np.random.Generator) -> np.ndarray:
        obj = rng.integers(0, 11, size=49)
        u = rng.random(49)
        obj = np.where(u < 0.35, 1, np.where(u < 0.55, 2, obj))  # many empty / wall cells
        col = rng.integers(0, 6, size=49)
        st = rng.integers(0, 3, size=49)
        return np.stack([obj, col, st], axis=1).reshape(-1).astype(np.float32)

    def reset(self, *, seed=None, options=None):
        super().reset(seed=seed)
        self._t = 0
        self._obs = self.random_image(self.np_random)
        return self._obs.copy(), {}

    def step(self, action):
        ahead = self._obs[self.AHEAD]
        a = int(action)
        if a == 2 and ahead == 1.0:
            r = 1.0
        elif a in (0, 1) and ahead == 2.0:
            r = 0.5
        else:
            r = 0.0
        self._t += 1
        self._obs = self.random_image(self.np_random)
        return self._obs.copy(), r, False, self._t >= 32, {}


# --------------------------------------------------------------------------
# Model specs
# --------------------------------------------------------------------------
MODELS = [
    dict(name="ppo_cartpole", algo="PPO", env="CartPole-v1", steps=4096, kwargs={},
         net_arch=[64, 64], activation="tanh"),
    dict(name="a2c_cartpole", algo="A2C", env="CartPole-v1", steps=4000,
         kwargs=dict(policy_kwargs=dict(net_arch=dict(pi=[32, 32], vf=[64]),
                                        activation_fn=torch.nn.ReLU)),
         net_arch=[32, 32], activation="relu"),
    # SB3-default PPO on Pendulum keeps |mean| < 0.4 after a few thousand steps
    # (orthogonal init with gain 0.01 on action_net), so predict's clipping would
    # never fire; action_net is therefore scaled by ACTION_NET_SCALE after training.
    dict(name="ppo_pendulum", algo="PPO", env="Pendulum-v1", steps=4096, kwargs={},
         net_arch=[64, 64], activation="tanh", action_net_scale=12.0),
    dict(name="sac_pendulum", algo="SAC", env="Pendulum-v1", steps=1500,
         kwargs=dict(policy_kwargs=dict(net_arch=[64, 64]), learning_starts=100),
         net_arch=[64, 64], activation="relu"),
    dict(name="td3_pendulum", algo="TD3", env="Pendulum-v1", steps=1500,
         kwargs=dict(policy_kwargs=dict(net_arch=[64, 64]), learning_starts=100),
         net_arch=[64, 64], activation="relu"),
    dict(name="dqn_cartpole", algo="DQN", env="CartPole-v1", steps=4000,
         kwargs=dict(policy_kwargs=dict(net_arch=[64, 64]), learning_starts=200,
                     # last target sync at step 3000, so q_net_target != q_net
                     target_update_interval=1500),
         net_arch=[64, 64], activation="relu"),
    dict(name="ppo_minigrid_flat", algo="PPO", env="FlatMiniGrid", steps=4096, kwargs={},
         net_arch=[64, 64], activation="tanh"),
]
ALGOS = {"PPO": PPO, "A2C": A2C, "SAC": SAC, "TD3": TD3, "DQN": DQN}
# Trained inside VecNormalize; built only when named with --only (see the module doc).
VECNORM_MODELS = [
    dict(name="ppo_cartpole_vecnorm", algo="PPO", env="CartPole-v1", steps=4096, kwargs={},
         net_arch=[64, 64], activation="tanh", clip_obs=10.0, epsilon=1e-8),
]


def make_env(env_id: str) -> gym.Env:
    if env_id == "FlatMiniGrid":
        return FlatMiniGridEnv()
    return gym.make(env_id)


def env_description(env_id: str) -> str:
    if env_id == "FlatMiniGrid":
        return ("FlatMiniGrid (custom, defined in scripts/sb3_fixtures.py): "
                "Box(0,10,(147,),float32) flattened MiniGrid 7x7x3 egocentric image "
                "(object 0..10, colour 0..5, state 0..2 per cell, cell-major), Discrete(7)")
    return env_id


# --------------------------------------------------------------------------
# Helpers
# --------------------------------------------------------------------------
def f32(v) -> float:
    """Python float holding the shortest decimal that round-trips float32 v."""
    x = np.float32(v)
    s = float(np.format_float_scientific(x, unique=True))
    assert np.float32(s) == x or (np.isnan(x) and np.isnan(s))
    return s


def bound(v) -> float | None:
    return None if not np.isfinite(v) else f32(v)


def actor_spec(algo: str, sd: dict, action_space) -> dict:
    """Ordered Linear layers of the deterministic actor, and its output step."""
    def seq(prefix: str) -> list[str]:
        idx = sorted(int(k[len(prefix) + 1:].split(".")[0]) for k in sd
                     if k.startswith(prefix + ".") and k.endswith(".weight")
                     and k[len(prefix) + 1:].split(".")[0].isdigit())
        return [f"{prefix}.{i}" for i in idx]

    discrete = isinstance(action_space, spaces.Discrete)
    if algo in ("PPO", "A2C"):
        layers = seq("mlp_extractor.policy_net") + ["action_net"]
        out = "argmax" if discrete else "clip"
    elif algo == "SAC":
        layers = seq("actor.latent_pi") + ["actor.mu"]
        out = "tanh_rescale"
    elif algo == "TD3":
        layers = seq("actor.mu")  # last Linear is followed by nn.Tanh (no params)
        out = "tanh_rescale"
    elif algo == "DQN":
        layers = seq("q_net.q_net")
        out = "argmax"
    else:
        raise ValueError(algo)
    return {"layers": layers, "output": out}


def numpy_actor(sd64: dict, spec: dict, act: str, x: np.ndarray, low=None, high=None):
    """Plain float64 numpy forward pass. Returns (raw, action)."""
    h = x.astype(np.float64)
    n = len(spec["layers"])
    for i, p in enumerate(spec["layers"]):
        h = sd64[p + ".weight"] @ h + sd64[p + ".bias"]
        if i < n - 1:
            h = np.tanh(h) if act == "tanh" else np.maximum(h, 0.0)
    out = spec["output"]
    if out == "argmax":
        return h, int(np.argmax(h))
    if out == "clip":
        return h, np.clip(h, low, high)
    if out == "tanh_rescale":
        t = np.tanh(h)
        return h, low + 0.5 * (t + 1.0) * (high - low)
    raise ValueError(out)


def torch_raw(model, algo: str, obs: np.ndarray) -> np.ndarray:
    """The policy's own torch output before argmax / clip / rescale."""
    pol = model.policy
    with torch.no_grad():
        t, _ = pol.obs_to_tensor(obs)
        if algo in ("PPO", "A2C"):
            feats = pol.extract_features(t, pol.pi_features_extractor)
            lat = pol.mlp_extractor.forward_actor(feats)
            r = pol.action_net(lat)
        elif algo == "SAC":
            feats = pol.actor.extract_features(t, pol.actor.features_extractor)
            r = pol.actor.mu(pol.actor.latent_pi(feats))
        elif algo == "TD3":
            r = pol.actor(t)
        elif algo == "DQN":
            r = pol.q_net(t)
        else:
            raise ValueError(algo)
    return r.cpu().numpy().reshape(-1)


def visited_states(model, env_id: str, n: int, seed: int) -> list[np.ndarray]:
    env = make_env(env_id)
    out: list[np.ndarray] = []
    ep = 0
    while len(out) < n:
        obs, _ = env.reset(seed=seed + ep)
        ep += 1
        for t in range(400):
            if t % 3 == 0:
                out.append(np.asarray(obs, dtype=np.float32))
            a, _ = model.predict(obs, deterministic=True)
            obs, _, term, trunc, _ = env.step(a)
            if term or trunc or len(out) >= n:
                break
    env.close()
    return out[:n]


def candidate_observations(model, spec: dict, rng: np.random.Generator) -> list[np.ndarray]:
    env_id = spec["env"]
    obs: list[np.ndarray] = []
    if env_id == "CartPole-v1":
        obs += visited_states(model, env_id, 120, SEED + 1000)
        # in the dynamics-relevant range
        obs += list(rng.uniform([-2.4, -3, -0.21, -3], [2.4, 3, 0.21, 3], size=(80, 4)))
        # the whole (finite) observation box and beyond
        obs += list(rng.uniform([-4.8, -10, -0.42, -10], [4.8, 10, 0.42, 10], size=(40, 4)))
        obs += list(rng.uniform(-20, 20, size=(20, 4)))
    elif env_id == "Pendulum-v1":
        obs += visited_states(model, env_id, 100, SEED + 2000)
        th_ = rng.uniform(-np.pi, np.pi, size=50)
        obs += list(np.stack([np.cos(th_), np.sin(th_), rng.uniform(-8, 8, size=50)], 1))
        obs += list(rng.uniform([-1, -1, -8], [1, 1, 8], size=(50, 3)))
        # outside the observation box (large |theta_dot| drives the mean past +-2)
        obs += list(rng.uniform([-3, -3, -40], [3, 3, 40], size=(40, 3)))
    elif env_id == "FlatMiniGrid":
        obs += [FlatMiniGridEnv.random_image(rng) for _ in range(260)]
    else:
        raise ValueError(env_id)
    return [np.asarray(o, dtype=np.float32) for o in obs]


def train(spec: dict):
    set_random_seed(SEED)
    torch.manual_seed(SEED)
    env = make_env(spec["env"])
    env.reset(seed=SEED)
    env.action_space.seed(SEED)
    cls = ALGOS[spec["algo"]]
    model = cls("MlpPolicy", env, seed=SEED, device="cpu", verbose=0, **spec["kwargs"])
    init = {k: v.detach().clone() for k, v in model.policy.state_dict().items()}
    model.learn(total_timesteps=spec["steps"])
    return model, init


def build_fixture(spec: dict, out_dir: str) -> dict:
    t0 = time.time()
    name, algo = spec["name"], spec["algo"]
    model, init = train(spec)
    pol = model.policy
    pol.set_training_mode(False)
    scale = spec.get("action_net_scale")
    if scale is not None:
        with torch.no_grad():
            pol.action_net.weight.mul_(scale)
            pol.action_net.bias.mul_(scale)

    sd = {k: v.detach().cpu().contiguous().float().clone() for k, v in pol.state_dict().items()}
    sd64 = {k: v.numpy().astype(np.float64) for k, v in sd.items()}
    a_space, o_space = model.action_space, model.observation_space
    discrete = isinstance(a_space, spaces.Discrete)
    aspec = actor_spec(algo, sd, a_space)
    for p in aspec["layers"]:
        assert p + ".weight" in sd and p + ".bias" in sd, p
    for p in aspec["layers"]:  # training really moved every actor layer
        assert not torch.equal(init[p + ".weight"].float(), sd[p + ".weight"]), p
    widths = [int(sd[p + ".weight"].shape[0]) for p in aspec["layers"][:-1]]
    assert widths == spec["net_arch"], (widths, spec["net_arch"])
    squash = bool(pol.squash_output) if not discrete else False
    assert squash == (algo in ("SAC", "TD3")) or discrete
    low = high = None
    if not discrete:
        low = a_space.low.astype(np.float64)
        high = a_space.high.astype(np.float64)

    rng = np.random.default_rng(SEED + sum(map(ord, name)))
    cands = candidate_observations(model, spec, rng)

    observations, actions, raws = [], [], []
    dropped = 0
    max_diff = 0.0
    min_margin = float("inf")
    n_clipped = 0
    target_disagree = 0
    norm_disagree = {10.0: 0, 255.0: 0}
    for o in cands:
        o = np.asarray([np.float32(f32(v)) for v in o], dtype=np.float32)
        a = model.predict(np.array(o, dtype=np.float32), deterministic=True)[0]
        raw = torch_raw(model, algo, o)
        ref_raw, ref_a = numpy_actor(sd64, aspec, spec["activation"], o, low, high)
        if discrete:
            a = int(np.asarray(a).reshape(()))
            srt = np.sort(ref_raw)
            margin = float(srt[-1] - srt[-2])
            if margin < MIN_MARGIN:
                dropped += 1
                continue
            assert a == ref_a, (name, o, a, ref_a, ref_raw)
            assert a == int(np.argmax(raw))
            min_margin = min(min_margin, margin)
            if spec["env"] == "FlatMiniGrid":
                for div in (10.0, 255.0):
                    norm_disagree[div] += int(numpy_actor(sd64, aspec, spec["activation"], o / div)[1] != a)
            if algo == "DQN":
                tgt = {k.replace("q_net.q_net", "q_net_target.q_net"): v for k, v in sd64.items()}
                tspec = {"layers": [p.replace("q_net.q_net", "q_net_target.q_net") for p in aspec["layers"]],
                         "output": "argmax"}
                target_disagree += int(numpy_actor(tgt, tspec, "relu", o)[1] != a)
            actions.append(a)
        else:
            a = np.asarray(a, dtype=np.float32).reshape(-1)
            assert a.shape == a_space.shape, (a.shape, a_space.shape)
            d = float(np.max(np.abs(a.astype(np.float64) - ref_a)))
            max_diff = max(max_diff, d)
            assert d < 1e-5, (name, o, a, ref_a)
            assert np.all(a >= a_space.low) and np.all(a <= a_space.high)
            if aspec["output"] == "clip" and np.any((raw < a_space.low) | (raw > a_space.high)):
                n_clipped += 1
            if algo == "TD3":
                tl = [p.replace("actor.mu", "actor_target.mu") for p in aspec["layers"]]
                ta = numpy_actor(sd64, {"layers": tl, "output": "tanh_rescale"}, "relu", o, low, high)[1]
                target_disagree += int(np.max(np.abs(ta - a)) > 1e-3)
            actions.append([f32(v) for v in a])
        observations.append([f32(v) for v in o])
        raws.append([f32(v) for v in raw])

    assert len(observations) >= 200, (name, len(observations))
    if aspec["output"] == "clip":
        assert n_clipped >= 10, f"{name}: only {n_clipped} observations exercise mean clipping"

    notes = []
    if algo in ("PPO", "A2C") and not discrete:
        notes.append("Deterministic action = Gaussian mean = action_net(latent_pi); log_std is a "
                     "state-independent parameter unused by deterministic predict; predict then "
                     f"np.clip()s the mean to [low, high]. {n_clipped} observations here have a "
                     "mean outside the bounds.")
    if scale is not None:
        notes.append(f"After training, action_net.weight and action_net.bias were multiplied by "
                     f"{scale} so that the Gaussian mean leaves [low, high] on some observations "
                     "and predict's clipping is exercised; the saved weights are exactly what "
                     "predict ran with.")
    if algo in ("PPO", "A2C"):
        notes.append("value_net / mlp_extractor.value_net are the critic; not used by predict.")
    if algo == "SAC":
        notes.append("Deterministic action = tanh(actor.mu(actor.latent_pi(obs))), then "
                     "unscale_action: low + 0.5*(a+1)*(high-low) (float32 numpy). actor.log_std is "
                     "a Linear layer (state-dependent std) unused by deterministic predict; "
                     "critic.* and critic_target.* are the twin Q-nets (input obs ++ action).")
    if algo == "TD3":
        notes.append("actor.mu is Sequential(Linear, ReLU, Linear, ReLU, Linear, Tanh); action = "
                     "unscale_action(actor(obs)) = low + 0.5*(a+1)*(high-low). actor_target.* is the "
                     f"Polyak-averaged copy and must NOT be used ({target_disagree} observations would "
                     "differ by > 1e-3 if it were). critic.*, critic_target.* are Q-nets.")
    if algo == "DQN":
        notes.append("Greedy action = argmax(q_net.q_net(obs)). q_net_target.* is the periodically "
                     f"synced target network and must NOT be used ({target_disagree} observations "
                     "would get another action if it were).")
    if spec["env"] == "FlatMiniGrid":
        notes.append(f"Dividing the observation by 10 (or 255) before the network would change "
                     f"the action on {norm_disagree[10.0]} (or {norm_disagree[255.0]}) of these "
                     "observations: a flat Box(0,10) is not an image space, SB3 does not normalise it.")
    notes.append("Box observations are fed raw (SB3 preprocess_obs only casts to float for a "
                 "non-image Box; no normalisation, no clipping to the observation bounds).")

    os.makedirs(out_dir, exist_ok=True)
    st_path = os.path.join(out_dir, f"{name}.safetensors")
    safetensors.torch.save_file(sd, st_path)
    os.chmod(st_path, 0o644)
    with open(st_path, "rb") as fh:
        sha = hashlib.sha256(fh.read()).hexdigest()
    # the saved file must load back to exactly the same tensors
    back = safetensors.torch.load_file(st_path)
    assert list(back) == list(sd) or set(back) == set(sd)
    for k in sd:
        assert torch.equal(back[k], sd[k]), k

    if discrete:
        aspace_json = {"kind": "discrete", "n": int(a_space.n)}
    else:
        aspace_json = {"kind": "box", "low": [f32(v) for v in a_space.low],
                       "high": [f32(v) for v in a_space.high]}
    doc = {
        "name": name,
        "algorithm": algo,
        "sb3_version": sb3.__version__,
        "torch_version": torch.__version__,
        "gymnasium_version": gym.__version__,
        "env": env_description(spec["env"]),
        "train_timesteps": spec["steps"],
        "action_net_scale": scale,
        "seed": SEED,
        "observation_space": {"shape": list(o_space.shape),
                              "low": [bound(v) for v in o_space.low],
                              "high": [bound(v) for v in o_space.high]},
        "action_space": aspace_json,
        "net_arch": spec["net_arch"],
        "activation": spec["activation"],
        "squash": squash,
        "actor": {"layers": aspec["layers"], "hidden_activation": spec["activation"],
                  "output": aspec["output"]},
        "keys": [{"name": k, "shape": list(v.shape), "dtype": "F32"} for k, v in sd.items()],
        "notes": notes,
        "sha256": sha,
        "observations": observations,
        "actions": actions,
        "raw_outputs": raws,
    }
    if discrete:
        doc["min_margin"] = f32(min_margin)
    with open(os.path.join(out_dir, f"{name}.json"), "w") as fh:
        json.dump(doc, fh, separators=(",", ":"))
        fh.write("\n")

    return dict(name=name, algo=algo, n=len(observations), dropped=dropped,
                max_diff=None if discrete else max_diff, clipped=n_clipped,
                margin=None if not discrete else min_margin, target=target_disagree,
                norm=norm_disagree if spec["env"] == "FlatMiniGrid" else None,
                st_bytes=os.path.getsize(st_path),
                js_bytes=os.path.getsize(os.path.join(out_dir, f"{name}.json")),
                sha=sha, secs=time.time() - t0,
                distinct=len({json.dumps(a) for a in actions}))


def service_normalise(raw: np.ndarray, offset: np.ndarray, scale: np.ndarray,
                      clip: np.float32) -> np.ndarray:
    """What the service computes (src/policy/observation.rs), op for op in float32."""
    x = (raw.astype(np.float32) - offset) / scale
    return np.clip(x, -clip, clip).astype(np.float32)


def ulps(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Distance in float32 steps (both finite, same sign or zero)."""
    def key(v):
        i = v.astype(np.float32).view(np.int32).astype(np.int64)
        return np.where(i < 0, -(i & 0x7FFFFFFF), i)
    return np.abs(key(a) - key(b))


def build_vecnorm_fixture(spec: dict, out_dir: str) -> dict:
    t0 = time.time()
    name, algo = spec["name"], spec["algo"]
    set_random_seed(SEED)
    torch.manual_seed(SEED)
    venv = DummyVecEnv([lambda: make_env(spec["env"])])
    venv = VecNormalize(venv, norm_obs=True, norm_reward=True, clip_obs=spec["clip_obs"],
                        epsilon=spec["epsilon"])
    venv.seed(SEED)
    venv.action_space.seed(SEED)
    model = ALGOS[algo]("MlpPolicy", venv, seed=SEED, device="cpu", verbose=0, **spec["kwargs"])
    init = {k: v.detach().clone() for k, v in model.policy.state_dict().items()}
    model.learn(total_timesteps=spec["steps"])
    venv.training = False  # the statistics are frozen from here on
    pol = model.policy
    pol.set_training_mode(False)
    sd = {k: v.detach().cpu().contiguous().float().clone() for k, v in pol.state_dict().items()}
    sd64 = {k: v.numpy().astype(np.float64) for k, v in sd.items()}
    a_space, o_space = model.action_space, model.observation_space
    assert isinstance(a_space, spaces.Discrete), "the exactness check below is for argmax"
    aspec = actor_spec(algo, sd, a_space)
    for p in aspec["layers"]:
        assert not torch.equal(init[p + ".weight"].float(), sd[p + ".weight"]), p
    widths = [int(sd[p + ".weight"].shape[0]) for p in aspec["layers"][:-1]]
    assert widths == spec["net_arch"], (widths, spec["net_arch"])

    rms = venv.obs_rms
    mean, var = np.asarray(rms.mean, np.float64), np.asarray(rms.var, np.float64)
    assert mean.dtype == np.float64 and var.dtype == np.float64
    clip_obs, eps = float(venv.clip_obs), float(venv.epsilon)
    # What put_sb3_skill declares (clients/python/src/firl/skills.py, vec_normalize_spec).
    offset = mean.astype(np.float32)
    scale = np.sqrt(var + eps).astype(np.float32)
    clip32 = np.float32(clip_obs)

    # Candidate raw observations: states the policy visits (through the frozen VecNormalize),
    # the dynamics-relevant box, the whole observation box, and far beyond it (clipped).
    rng = np.random.default_rng(SEED + sum(map(ord, name)))
    cands: list[np.ndarray] = []
    env = make_env(spec["env"])
    ep = 0
    while len(cands) < 120:
        obs, _ = env.reset(seed=SEED + 3000 + ep)
        ep += 1
        for t in range(400):
            if t % 3 == 0:
                cands.append(np.asarray(obs, dtype=np.float32))
            a, _ = model.predict(venv.normalize_obs(np.asarray(obs, np.float32)),
                                 deterministic=True)
            obs, _, term, trunc, _ = env.step(int(a))
            if term or trunc or len(cands) >= 120:
                break
    env.close()
    cands += list(rng.uniform([-2.4, -3, -0.21, -3], [2.4, 3, 0.21, 3], size=(80, 4)))
    cands += list(rng.uniform([-4.8, -10, -0.42, -10], [4.8, 10, 0.42, 10], size=(40, 4)))
    # mean +- up to 30 standard deviations per value: many beyond clip_obs
    cands += list(mean + np.sqrt(var) * rng.uniform(-30, 30, size=(40, 4)))

    observations, normalized, actions, raws = [], [], [], []
    dropped = clipped = 0
    min_margin = float("inf")
    exact_values = total_values = 0
    max_ulps = 0
    max_abs = 0.0
    for o in cands:
        o = np.asarray([np.float32(f32(v)) for v in o], dtype=np.float32)
        n = venv.normalize_obs(o)
        assert n.dtype == np.float32
        # SB3's own formula, to be sure of what normalize_obs did
        ref = np.clip((o - mean) / np.sqrt(var + eps), -clip_obs, clip_obs).astype(np.float32)
        assert np.array_equal(n, ref), (o, n, ref)
        a = int(np.asarray(model.predict(n, deterministic=True)[0]).reshape(()))
        raw = torch_raw(model, algo, n)
        ref_raw, ref_a = numpy_actor(sd64, aspec, spec["activation"], n)
        srt = np.sort(ref_raw)
        margin = float(srt[-1] - srt[-2])
        if margin < MIN_MARGIN:
            dropped += 1
            continue
        assert a == ref_a == int(np.argmax(raw)), (name, o, a, ref_a, raw)
        served = service_normalise(o, offset, scale, clip32)
        assert numpy_actor(sd64, aspec, spec["activation"], served)[1] == a, (o, n, served)
        exact_values += int(np.sum(served == n))
        total_values += n.size
        max_ulps = max(max_ulps, int(np.max(ulps(served, n))))
        max_abs = max(max_abs, float(np.max(np.abs(served.astype(np.float64) - n))))
        clipped += int(np.any(np.abs(n) >= clip32))
        min_margin = min(min_margin, margin)
        observations.append([f32(v) for v in o])
        normalized.append([f32(v) for v in n])
        actions.append(a)
        raws.append([f32(v) for v in raw])
    assert len(observations) >= 200, (name, len(observations))
    assert clipped >= 10, f"{name}: only {clipped} observations exercise clipping"

    os.makedirs(out_dir, exist_ok=True)
    st_path = os.path.join(out_dir, f"{name}.safetensors")
    safetensors.torch.save_file(sd, st_path)
    os.chmod(st_path, 0o644)
    with open(st_path, "rb") as fh:
        sha = hashlib.sha256(fh.read()).hexdigest()
    back = safetensors.torch.load_file(st_path)
    for k in sd:
        assert torch.equal(back[k], sd[k]), k

    notes = [
        "Trained inside VecNormalize(norm_obs=True, norm_reward=True): actions are "
        "model.predict(venv.normalize_obs(raw), deterministic=True) with venv.training False. "
        "norm_reward only scales the training rewards; acting never reads it.",
        "normalize_obs computes np.clip((raw - mean) / np.sqrt(var + epsilon), -clip_obs, "
        "clip_obs) in float64 (mean and var are float64) and casts to float32.",
        f"The service's float32 inputs (offset = float32(mean), scale = "
        f"float32(sqrt(var + epsilon)), clip = clip_obs) equal SB3's on {exact_values} of "
        f"{total_values} values, the others differ by at most {max_ulps} float32 ulps "
        f"({max_abs:.3g} absolute); the numpy actor takes SB3's action on all "
        f"{len(observations)} observations from them.",
        "value_net / mlp_extractor.value_net are the critic; not used by predict.",
    ]
    doc = {
        "name": name,
        "algorithm": algo,
        "sb3_version": sb3.__version__,
        "torch_version": torch.__version__,
        "gymnasium_version": gym.__version__,
        "env": env_description(spec["env"]),
        "train_timesteps": spec["steps"],
        "action_net_scale": None,
        "seed": SEED,
        "observation_space": {"shape": list(o_space.shape),
                              "low": [bound(v) for v in o_space.low],
                              "high": [bound(v) for v in o_space.high]},
        "action_space": {"kind": "discrete", "n": int(a_space.n)},
        "net_arch": spec["net_arch"],
        "activation": spec["activation"],
        "squash": False,
        "actor": {"layers": aspec["layers"], "hidden_activation": spec["activation"],
                  "output": aspec["output"]},
        "keys": [{"name": k, "shape": list(v.shape), "dtype": "F32"} for k, v in sd.items()],
        "vec_normalize": {"mean": [float(v) for v in mean], "var": [float(v) for v in var],
                          "epsilon": eps, "clip_obs": clip_obs, "norm_obs": bool(venv.norm_obs),
                          "norm_reward": bool(venv.norm_reward), "count": float(rms.count)},
        "service_normalisation": {"values": total_values, "bit_identical": exact_values,
                                  "max_ulps": max_ulps, "max_abs": max_abs},
        "clipped_observations": clipped,
        "notes": notes,
        "sha256": sha,
        "observations": observations,
        "normalized_observations": normalized,
        "actions": actions,
        "raw_outputs": raws,
        "min_margin": f32(min_margin),
    }
    with open(os.path.join(out_dir, f"{name}.json"), "w") as fh:
        json.dump(doc, fh, separators=(",", ":"))
        fh.write("\n")
    return dict(name=name, algo=algo, n=len(observations), dropped=dropped, max_diff=None,
                clipped=clipped, margin=min_margin, target=0, norm=None,
                st_bytes=os.path.getsize(st_path),
                js_bytes=os.path.getsize(os.path.join(out_dir, f"{name}.json")),
                sha=sha, secs=time.time() - t0, distinct=len(set(actions)),
                exact=(exact_values, total_values, max_ulps, max_abs))


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--out", default="tests/fixtures/sb3")
    ap.add_argument("--only", nargs="*", help="subset of model names")
    args = ap.parse_args()
    rows = []
    for spec in MODELS + VECNORM_MODELS:
        if args.only and spec["name"] not in args.only:
            continue
        if spec in VECNORM_MODELS and not args.only:
            continue  # made only when named, so a plain run rewrites what it always did
        build = build_vecnorm_fixture if spec in VECNORM_MODELS else build_fixture
        r = build(spec, args.out)
        print(f"  built {r['name']} in {r['secs']:.1f}s", file=sys.stderr)
        rows.append(r)
    print(f"sb3 {sb3.__version__}  torch {torch.__version__}  gymnasium {gym.__version__}  "
          f"numpy {np.__version__}")
    hdr = (f"{'name':<18} {'algo':<4} {'obs':>4} {'drop':>4} {'distinct':>8} {'max|d|':>9} "
           f"{'clipped':>7} {'margin':>9} {'tgt!=':>5} {'st_B':>7} {'json_B':>7} {'s':>5}  sha256")
    print(hdr)
    for r in rows:
        md = "-" if r["max_diff"] is None else f"{r['max_diff']:.2e}"
        mg = "-" if r["margin"] is None else f"{r['margin']:.2e}"
        print(f"{r['name']:<18} {r['algo']:<4} {r['n']:>4} {r['dropped']:>4} {r['distinct']:>8} "
              f"{md:>9} {r['clipped']:>7} {mg:>9} {r['target']:>5} {r['st_bytes']:>7} "
              f"{r['js_bytes']:>7} {r['secs']:>5.1f}  {r['sha']}")
    for r in rows:
        if r.get("exact"):
            same, total, most, absolute = r["exact"]
            print(f"{r['name']}: service inputs bit-identical to normalize_obs on {same}/{total} "
                  f"values, max {most} ulps ({absolute:.3g} absolute); actions equal on all "
                  f"{r['n']}")
    for r in rows:
        if r["norm"]:
            print(f"{r['name']}: actions that change if obs were divided by 10 / 255: "
                  f"{r['norm'][10.0]} / {r['norm'][255.0]} of {r['n']}")
    total = sum(r["st_bytes"] + r["js_bytes"] for r in rows)
    print(f"total bytes: {total}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
