import numpy as np
import pytest
from stable_baselines3 import PPO
from stable_baselines3.common.env_util import make_vec_env
from stable_baselines3.common.vec_env import VecNormalize

from imap_rl.envs.tasks import get_task
from imap_rl.envs.victims import load_victim
from imap_rl.errors import ImapError


@pytest.fixture(scope="module")
def sb3_model(tmp_path_factory):
    import torch

    d = tmp_path_factory.mktemp("sb3")
    venv = VecNormalize(make_vec_env("Hopper-v4", n_envs=2, seed=0), clip_obs=7.0)
    model = PPO(
        "MlpPolicy",
        venv,
        n_steps=64,
        batch_size=64,
        n_epochs=1,
        seed=0,
        policy_kwargs={"activation_fn": torch.nn.ReLU, "net_arch": [32, 16]},
    )
    model.learn(128)  # updates the normaliser statistics and the weights
    model.save(d / "model.zip")
    venv.save(str(d / "vecnorm.pkl"))
    return d, model, venv


def test_sb3_actions_match_predict(sb3_model):
    d, model, venv = sb3_model
    victim = load_victim(f"sb3:{d / 'model.zip'}+{d / 'vecnorm.pkl'}", get_task("hopper"))
    obs = np.random.default_rng(0).normal(size=(6, 11)) * 2
    nobs = venv.normalize_obs(obs)
    np.testing.assert_allclose(victim.normalize(obs), nobs, rtol=1e-5, atol=1e-5)
    ref, _ = model.predict(nobs, deterministic=True)
    np.testing.assert_allclose(victim.act(victim.normalize(obs)), ref, rtol=1e-4, atol=1e-5)
    assert victim.obs_clip == 7.0


def test_sb3_without_vecnormalize_uses_raw_observations(sb3_model):
    d, model, _ = sb3_model
    victim = load_victim(f"sb3:{d / 'model.zip'}", get_task("hopper"))
    obs = np.random.default_rng(1).normal(size=(3, 11)).astype(np.float32)
    np.testing.assert_array_equal(victim.normalize(obs), obs)
    np.testing.assert_allclose(victim.act(obs), model.predict(obs, deterministic=True)[0], rtol=1e-4, atol=1e-5)


def test_bad_sb3_inputs(tmp_path, sb3_model):
    with pytest.raises(ImapError, match="not found"):
        load_victim(f"sb3:{tmp_path / 'nope.zip'}", get_task("hopper"))
    bad = tmp_path / "bad.zip"
    bad.write_bytes(b"not a zip")
    with pytest.raises(ImapError, match="not a Stable-Baselines3 model zip"):
        load_victim(f"sb3:{bad}", get_task("hopper"))
    d, _, _ = sb3_model
    with pytest.raises(ImapError, match="expects 11-dim observations, but task walker2d gives 17"):
        load_victim(f"sb3:{d / 'model.zip'}", get_task("walker2d"))
