"""VecNormalize statistics as a skill's normalisation, without torch: the committed fixture
tests/fixtures/sb3/ppo_cartpole_vecnorm.* (PPO trained on CartPole under SB3's VecNormalize
by scripts/sb3_fixtures.py, with `model.predict(venv.normalize_obs(raw))` on every fixture
observation) and duck-typed VecNormalize-like objects for the spec conversion."""

from __future__ import annotations

import json
from pathlib import Path
from types import SimpleNamespace

import numpy as np
import pytest

import firl
from firl import skills

FIXTURE = Path(__file__).resolve().parents[3] / "tests" / "fixtures" / "sb3"


@pytest.fixture(scope="module")
def vecnorm():
    meta = json.loads((FIXTURE / "ppo_cartpole_vecnorm.json").read_text())
    weights = (FIXTURE / "ppo_cartpole_vecnorm.safetensors").read_bytes()
    return meta, weights


def like_vec_normalize(meta, **changes):
    """An object with the attributes of SB3's VecNormalize that the conversion reads."""
    stats = meta["vec_normalize"]
    fields = dict(
        obs_rms=SimpleNamespace(
            mean=np.asarray(stats["mean"], np.float64), var=np.asarray(stats["var"], np.float64)
        ),
        epsilon=stats["epsilon"],
        clip_obs=stats["clip_obs"],
        norm_obs=stats["norm_obs"],
        norm_reward=stats["norm_reward"],
        observation_space=SimpleNamespace(shape=(4,)),
    )
    fields.update(changes)
    return SimpleNamespace(**fields)


def test_the_spec_holds_the_statistics_as_float32(vecnorm):
    meta, _ = vecnorm
    stats = meta["vec_normalize"]
    spec = skills.vec_normalize_spec(like_vec_normalize(meta))
    mean, var = np.asarray(stats["mean"]), np.asarray(stats["var"])
    assert spec.kind == "box" and list(spec.shape) == [4]
    np.testing.assert_array_equal(np.float32(spec.offset), mean.astype(np.float32))
    np.testing.assert_array_equal(
        np.float32(spec.scale), np.sqrt(var + stats["epsilon"]).astype(np.float32)
    )
    assert spec.clip == 10.0
    # The service's float32 formula on those values: SB3's inputs up to the bits the fixture
    # script measured, and clamped where SB3 clamps.
    raw = np.asarray(meta["observations"], np.float32)
    want = np.asarray(meta["normalized_observations"], np.float32)
    served = np.clip(
        (raw - np.float32(spec.offset)) / np.float32(spec.scale), -spec.clip, spec.clip
    ).astype(np.float32)
    assert int(np.sum(served == want)) == meta["service_normalisation"]["bit_identical"]
    assert float(np.max(np.abs(served - want))) <= meta["service_normalisation"]["max_abs"]
    assert np.array_equal(np.abs(want) == 10.0, np.abs(served) == 10.0)
    assert int(np.sum(np.abs(want) == 10.0)) >= 10


def test_the_other_settings_and_refusals(vecnorm):
    meta, _ = vecnorm
    raw = skills.vec_normalize_spec(like_vec_normalize(meta, norm_obs=False))
    assert list(raw.scale) == [] and list(raw.offset) == [] and raw.clip == 0.0
    assert skills.vec_normalize_spec(like_vec_normalize(meta, clip_obs=float("inf"))).clip == 0.0
    with pytest.raises(firl.InvalidArgument, match="clip_obs"):
        skills.vec_normalize_spec(like_vec_normalize(meta, clip_obs=0.0))
    with pytest.raises(firl.InvalidArgument, match="norm_obs_keys=\\['image'\\]"):
        skills.vec_normalize_spec(
            like_vec_normalize(meta, obs_rms={"image": None}, norm_obs_keys=["image"])
        )
    with pytest.raises(firl.InvalidArgument, match="observation shape"):
        skills.vec_normalize_spec(
            like_vec_normalize(meta, observation_space=SimpleNamespace(shape=(5,)))
        )
    with pytest.raises(firl.InvalidArgumentType, match="obs_rms"):
        skills.vec_normalize_spec(SimpleNamespace(clip_obs=10.0))
    # Found through a chain of VecEnv wrappers, as model.get_env() returns them.
    inner = like_vec_normalize(meta)
    assert skills.find_vec_normalize(SimpleNamespace(venv=SimpleNamespace(venv=inner))) is inner
    assert skills.find_vec_normalize(SimpleNamespace(venv=None)) is None


def test_vec_normalize_and_observation_are_not_both_taken(client, vecnorm):
    meta, _ = vecnorm
    with pytest.raises(firl.InvalidArgument, match="not both"):
        client.put_sb3_skill(
            "never", object(), vec_normalize=like_vec_normalize(meta), observation=skills.box([4])
        )


def test_the_skill_acts_as_predict_on_normalised_inputs(client, vecnorm):
    meta, weights = vecnorm
    spec = skills.vec_normalize_spec(like_vec_normalize(meta))
    data = skills.Weights(
        weights, firl.pb.WEIGHTS_FORMAT_SB3_POLICY_SAFETENSORS, firl.pb.NetworkConfig()
    )
    stored = client.put_skill("vecnorm-cartpole", data, spec, skills.discrete(2))
    assert stored.observation.clip == 10.0 and list(stored.observation.offset) == list(spec.offset)
    raw = meta["observations"]
    assert client.act_skill_batch("vecnorm-cartpole", raw) == meta["actions"]
    # The same weights read raw: the normalisation is what makes them act as SB3.
    client.put_skill("vecnorm-raw", data, skills.box([4]), skills.discrete(2))
    unnormalised = client.act_skill_batch("vecnorm-raw", raw)
    assert sum(a != b for a, b in zip(unnormalised, meta["actions"], strict=True)) > 0
    # A clip the service refuses is named.
    bad = skills.box([4], clip=-1.0)
    with pytest.raises(firl.InvalidArgument, match="observation.clip"):
        client.put_skill("vecnorm-bad", data, bad, skills.discrete(2))
