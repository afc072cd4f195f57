"""put_torch_skill and put_sb3_skill: the helpers that need torch and Stable-Baselines3.
Both are optional dependencies the package never installs (CI has neither, so these tests
skip there); with them installed, the service must act as the uploaded model does."""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import pytest

torch = pytest.importorskip("torch")
sb3 = pytest.importorskip("stable_baselines3")

from firl import skills  # noqa: E402


def demo_and_fit(client, task, skill, observations, actions):
    """A one-skill task fitted from a demonstration of that skill's own actions."""
    client.create_task(task, [skill], observation="minimal", fit={"seed": 1})
    steps = [
        (o, a, float(k == len(actions) - 1), [0.0])
        for k, (o, a) in enumerate(zip(observations, actions, strict=True))
    ]
    client.upload_demonstration(task, steps)
    client.fit(task, progress=False)


def test_a_torch_sequential_acts_as_in_torch(client):
    torch.manual_seed(0)
    net = torch.nn.Sequential(torch.nn.Linear(4, 16), torch.nn.Tanh(), torch.nn.Linear(16, 3))
    stored = client.put_torch_skill("torch-seq", net, skills.box([4]), skills.discrete(3))
    assert list(stored.network.sizes) == [4, 16, 3] and stored.network.activation == "tanh"
    obs = np.random.default_rng(0).normal(0, 1, (40, 4)).astype(np.float32)
    with torch.no_grad():
        expected = net(torch.from_numpy(obs)).argmax(dim=1).tolist()
    demo_and_fit(client, "torch-task", "torch-seq", obs[:8], expected[:8])
    got = [d.action for d in client.act_batch("torch-task", list(obs), [[0.0]] * len(obs))]
    assert got == expected


def test_an_sb3_model_acts_as_its_predict(client):
    model = sb3.PPO("MlpPolicy", "CartPole-v1", seed=0, device="cpu")
    stored = client.put_sb3_skill("sb3-ppo-cartpole", model)
    assert stored.observation.kind == "box" and list(stored.observation.shape) == [4]
    env = gym.make("CartPole-v1")
    obs = np.stack([env.observation_space.sample() for _ in range(40)]).astype(np.float32)
    obs = np.clip(obs, -2, 2)
    expected = [int(model.predict(o, deterministic=True)[0]) for o in obs]
    demo_and_fit(client, "sb3-task", "sb3-ppo-cartpole", obs[:8], expected[:8])
    got = [d.action for d in client.act_batch("sb3-task", list(obs), [[0.0]] * len(obs))]
    assert got == expected


def test_a_model_trained_under_vec_normalize_acts_as_predict_on_normalised_inputs(client):
    from stable_baselines3.common.vec_env import DummyVecEnv, VecNormalize

    venv = VecNormalize(DummyVecEnv([lambda: gym.make("CartPole-v1")]), clip_obs=10.0)
    venv.seed(0)
    model = sb3.PPO("MlpPolicy", venv, seed=0, device="cpu", n_steps=256, batch_size=64)
    model.learn(total_timesteps=512)
    venv.training = False
    # Found among model.get_env()'s wrappers, or passed explicitly: the same spec.
    stored = client.put_sb3_skill("sb3-vecnorm", model)
    explicit = skills.sb3_specs(model, venv)[0]
    assert stored.observation.clip == 10.0
    assert list(stored.observation.offset) == list(explicit.offset)
    assert list(stored.observation.scale) == list(explicit.scale)
    raw = client.put_sb3_skill("sb3-vecnorm-raw", model, vec_normalize=False)
    assert raw.observation.clip == 0.0 and list(raw.observation.offset) == []

    rng = np.random.default_rng(0)
    obs = rng.uniform(-3, 3, (200, 4)).astype(np.float32)
    obs[:20] *= 20  # beyond the clip
    normalised = venv.normalize_obs(obs)
    assert np.any(np.abs(normalised) == 10.0)
    with torch.no_grad():
        t = torch.from_numpy(normalised)
        logits = model.policy.action_net(model.policy.mlp_extractor.forward_actor(t)).numpy()
    top = np.sort(logits, axis=1)
    decisive = top[:, -1] - top[:, -2] > 1e-4  # the service computes in float32
    expected = [int(model.predict(n, deterministic=True)[0]) for n in normalised]
    got = client.act_skill_batch("sb3-vecnorm", list(obs))
    same = sum(g == e for g, e in zip(got, expected, strict=True))
    print(
        f"VecNormalize PPO: {same} of {len(obs)} actions equal predict's, {decisive.sum()} decisive"
    )
    assert decisive.sum() > 150
    assert [g for g, d in zip(got, decisive, strict=True) if d] == [
        e for e, d in zip(expected, decisive, strict=True) if d
    ]
