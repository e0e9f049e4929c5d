import pickle

import numpy as np
import pytest
import torch

from imap_rl.envs.victims.gym_compete import (
    GymCompeteVictim,
    infer_layout,
    layout_size,
    unpickle_parameters,
    victim_from_parameters,
)
from imap_rl.errors import ImapError

# Legacy (MuJoCo <= 2.1.1) humanoid torso mass: the zoo's observation statistics carry it.
LEGACY_TORSO_MASS = 8.32


@pytest.mark.parametrize(
    "rel, layout, obs_dim",
    [
        ("multicomp/YouShallNotPassHumans-v0/agent1_parameters-v1.pkl", "mlp", 380),
        ("multicomp/YouShallNotPassHumans-v0/agent2_parameters-v1.pkl", "mlp", 380),
        ("multicomp/KickAndDefend-v0/agent1_parameters-v1.pkl", "lstm", 384),
        ("multicomp/KickAndDefend-v0/agent2_parameters-v1.pkl", "lstm", 384),
    ],
)
def test_zoo_files_decompose_exactly(zoo_file, rel, layout, obs_dim):
    flat = unpickle_parameters(zoo_file(rel).read_bytes())
    assert infer_layout(flat.size) == (layout, obs_dim, 17)
    v = victim_from_parameters(flat)
    assert (v.layout, v.obs_dim, v.act_dim) == (layout, obs_dim, 17)
    # observation layout: qpos (24 or 22) | qvel (23) | cinert (13 x 10, mass last): torso mass at index 9
    cinert0 = (24 if obs_dim == 380 else 22) + 23
    assert v.normalizer.mean[cinert0 + 9] == pytest.approx(LEGACY_TORSO_MASS, abs=0.02)
    assert v.normalizer.clip == 5.0
    a = v.act(v.normalize(np.zeros((3, obs_dim))))
    assert a.shape == (3, 17) and np.isfinite(a).all()


def test_wrong_size_is_refused(zoo_file):
    flat = unpickle_parameters(zoo_file("multicomp/YouShallNotPassHumans-v0/agent2_parameters-v1.pkl").read_bytes())
    with pytest.raises(ImapError, match="59039 elements.*needs"):
        victim_from_parameters(flat, obs_dim=384, act_dim=17, layout="mlp")
    with pytest.raises(ImapError, match="fits no known layout"):
        victim_from_parameters(flat[:-5])


def test_only_arrays_are_accepted():
    with pytest.raises(ImapError, match="one flat array"):
        unpickle_parameters(pickle.dumps(np.zeros((2, 2), np.float32), protocol=3))


def _flat_with_policy(layout, d, a, rng):
    n = layout_size(layout, d, a)
    flat = rng.normal(size=n).astype(np.float32) * 0.3
    # sane filters: count 10, sum = 10 * mean, sumsq = 10 * (mean^2 + 1)
    mean = rng.normal(size=d)
    flat[3 : 3 + d], flat[3 + d : 3 + 2 * d], flat[3 + 2 * d] = 10 * mean, 10 * (mean**2 + 1), 10
    return flat


def test_mlp_forward_and_normaliser_match_definition():
    rng = np.random.default_rng(1)
    flat = _flat_with_policy("mlp", 5, 3, rng)
    v = victim_from_parameters(flat, obs_dim=5, act_dim=3, layout="mlp")
    obs = rng.normal(size=(4, 5)) * 4
    mean = flat[3:8] / 10
    x = np.clip((obs - mean) / np.sqrt(np.maximum(flat[8:13] / 10 - mean**2, 1e-2)), -5, 5)
    w0, b0, w1, b1, w2, b2 = v.params
    np.testing.assert_allclose(
        v.act(v.normalize(obs)), np.tanh(np.tanh(x @ w0 + b0) @ w1 + b1) @ w2 + b2, rtol=1e-4, atol=1e-5
    )


def test_lstm_cell_matches_torch_with_tf_gate_order():
    rng = np.random.default_rng(2)
    d, a = 6, 3
    v: GymCompeteVictim = victim_from_parameters(
        _flat_with_policy("lstm", d, a, rng), obs_dim=d, act_dim=a, layout="lstm"
    )
    we, be, kernel, bias, wo, bo = v.params
    # TF BasicLSTMCell: kernel [x;h] -> gates (i, j, f, o), forget bias +1. Torch LSTMCell: (i, f, g, o).
    i, j, f, o = np.split(kernel, 4, axis=1)
    bi, bj, bf, bo_ = np.split(bias, 4)
    cell = torch.nn.LSTMCell(128, 128)
    with torch.no_grad():
        w = np.concatenate([i, f, j, o], axis=1).T  # (512, 256)
        cell.weight_ih.copy_(torch.from_numpy(w[:, :128].copy()))
        cell.weight_hh.copy_(torch.from_numpy(w[:, 128:].copy()))
        cell.bias_ih.copy_(torch.from_numpy(np.concatenate([bi, bf + 1.0, bj, bo_])))
        cell.bias_hh.zero_()
    obs = rng.normal(size=(5, 2, d))  # 5 steps, 2 envs
    v.reset(np.ones(2, bool))
    h = c = torch.zeros(2, 128)
    for t in range(5):
        nobs = v.normalize(obs[t])
        got = v.act(nobs)
        with torch.no_grad():
            e = torch.relu(torch.from_numpy(nobs) @ torch.from_numpy(we) + torch.from_numpy(be))
            h, c = cell(e, (h, c))
            ref = (h @ torch.from_numpy(wo) + torch.from_numpy(bo)).numpy()
        np.testing.assert_allclose(got, ref, rtol=1e-4, atol=1e-5)
