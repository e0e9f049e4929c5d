import sys
import types
from collections import OrderedDict

import numpy as np
import pytest
import torch

from imap_rl.errors import ImapError
from imap_rl.tasks import get_task
from imap_rl.victims import load_victim
from imap_rl.victims.atla import LstmVictim, load_checkpoint, victim_from_checkpoint


def test_mlp_forward_matches_torch_reference(zoo_file):
    path = zoo_file("mujoco_robust/PPO/model-ppo-walker.model")
    victim = load_victim(f"atla:{path}", get_task("walker2d"))
    ckpt = load_checkpoint(path.read_bytes())
    sd = ckpt["policy_model"]
    rs = ckpt["envs"][0].get("state_filter").get("rs")
    mu = torch.tensor(rs.get("_M"), dtype=torch.float64)
    sigma = torch.sqrt(torch.tensor(rs.get("_S"), dtype=torch.float64) / (rs.get("_n") - 1))
    obs = np.random.default_rng(0).normal(size=(5, 17)) * 3
    x = torch.clamp((torch.tensor(obs) - mu) / (sigma + 1e-8), -10, 10).float()
    h = torch.tanh(x @ sd["affine_layers.0.weight"].T + sd["affine_layers.0.bias"])
    h = torch.tanh(h @ sd["affine_layers.1.weight"].T + sd["affine_layers.1.bias"])
    ref = (h @ sd["final_mean.weight"].T + sd["final_mean.bias"]).numpy()
    np.testing.assert_allclose(victim.act(victim.normalize(obs)), ref, rtol=1e-4, atol=1e-5)
    assert victim.obs_clip == 10.0


def _fake_atla_checkpoint(tmp_path, policy_model) -> bytes:
    """A checkpoint pickling policy_gradients classes, as the real zoo files do."""
    mod = types.ModuleType("policy_gradients.torch_utils")
    pg = types.ModuleType("policy_gradients")

    class RunningStat:
        pass

    class ZFilter:
        pass

    for cls in (RunningStat, ZFilter):
        cls.__module__ = mod.__name__
        cls.__qualname__ = cls.__name__
        setattr(mod, cls.__name__, cls)
    sys.modules.update({"policy_gradients": pg, mod.__name__: mod})
    try:
        rs = RunningStat()
        rs._n, rs._M, rs._S = 101, np.linspace(-1, 1, 4), np.full(4, 400.0)
        zf = ZFilter()
        zf.center, zf.scale, zf.clip, zf.rs = True, True, 10.0, rs
        path = tmp_path / "fake.model"
        torch.save({"policy_model": policy_model, "envs": [{"state_filter": zf}]}, path)
    finally:
        del sys.modules["policy_gradients"], sys.modules[mod.__name__]
    return path.read_bytes()


def test_lstm_checkpoint_matches_torch_lstm(tmp_path):
    torch.manual_seed(0)
    emb, lstm, out = torch.nn.Linear(4, 6), torch.nn.LSTM(6, 5, batch_first=True), torch.nn.Linear(5, 2)
    sd = OrderedDict({f"embedding_layer.{k}": v for k, v in emb.state_dict().items()})
    sd.update({f"lstm.{k}": v for k, v in lstm.state_dict().items()})
    sd.update({f"output_layer.{k}": v for k, v in out.state_dict().items()})
    sd["log_stdev"] = torch.zeros(2)
    victim = victim_from_checkpoint(load_checkpoint(_fake_atla_checkpoint(tmp_path, sd)), "fake")
    assert isinstance(victim, LstmVictim)
    seq = torch.randn(3, 7, 4)  # 3 envs, 7 steps
    with torch.no_grad():
        ref = out(lstm(emb(seq))[0]).numpy()
    victim.reset(np.ones(3, bool))
    got = np.stack([victim.act(seq[:, t].numpy()) for t in range(7)], axis=1)
    np.testing.assert_allclose(got, ref, rtol=1e-4, atol=1e-5)
    # resetting one env restarts only its recurrent state
    victim.reset(np.array([False, True, False]))
    a = victim.act(seq[:, 0].numpy())
    np.testing.assert_allclose(a[1], ref[1, 0], rtol=1e-4, atol=1e-5)
    assert not np.allclose(a[0], ref[0, 0], atol=1e-3)
    # ZFilter: sigma = sqrt(S / (n - 1)) = 2
    np.testing.assert_allclose(victim.normalizer.scale, 2.0 + 1e-8)


def test_non_checkpoint_is_refused(tmp_path):
    p = tmp_path / "x.model"
    torch.save({"something": 1}, p)
    with pytest.raises(ImapError, match="not an ATLA checkpoint"):
        load_checkpoint(p.read_bytes())
    with pytest.raises(ImapError, match="cannot read ATLA checkpoint"):
        load_checkpoint(b"garbage bytes")


def test_checkpoint_with_foreign_global_is_refused(tmp_path):
    class Evil:
        def __reduce__(self):
            import os

            return (os.system, ("echo pwned",))

    p = tmp_path / "evil.model"
    torch.save({"policy_model": {}, "envs": [Evil()]}, p)
    with pytest.raises(ImapError, match="forbidden global '(os|posix).system'"):
        load_checkpoint(p.read_bytes())
