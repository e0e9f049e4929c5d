import sys
import types
from collections import OrderedDict

import numpy as np
import pytest
import torch

from imap_rl.envs.tasks import get_task
from imap_rl.envs.victims import load_victim
from imap_rl.envs.victims.atla import LstmVictim, load_checkpoint, victim_from_checkpoint
from imap_rl.errors import ImapError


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


def _fake_atla_checkpoint(tmp_path, policy_model, obs_dim: int = 4) -> bytes:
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
        rs._n, rs._M, rs._S = 101, np.linspace(-1, 1, obs_dim), np.full(obs_dim, 400.0)
        zf = ZFilter()
        zf.center, zf.scale, zf.clip, zf.rs = True, True, 10.0, rs
        path = tmp_path / "fake.model"
        torch.save({"policy_model": policy_model, "envs": [{"state_filter": zf}]}, path)
    finally:
        del sys.modules["policy_gradients"], sys.modules[mod.__name__]
    return path.read_bytes()


def _lstm_policy(obs_dim, emb_dim, hidden, act_dim):
    """Torch modules of an ATLA LSTM policy (embedding, LSTM, output) and its checkpoint's state dict."""
    emb, lstm = torch.nn.Linear(obs_dim, emb_dim), torch.nn.LSTM(emb_dim, hidden, batch_first=True)
    out = torch.nn.Linear(hidden, act_dim)
    sd = OrderedDict({f"embedding_layer.{k}": v for k, v in emb.state_dict().items()})
    sd.update({f"lstm.{k}": v for k, v in lstm.state_dict().items()})
    sd.update({f"output_layer.{k}": v for k, v in out.state_dict().items()})
    sd["log_stdev"] = torch.zeros(act_dim)
    return emb, lstm, out, sd


def test_lstm_checkpoint_matches_torch_lstm(tmp_path):
    torch.manual_seed(0)
    emb, lstm, out, sd = _lstm_policy(4, 6, 5, 2)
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


@pytest.mark.parametrize("direct", [True, False])
def test_an_attacked_lstm_victim_keeps_its_memory_through_each_episode_and_starts_afresh_at_the_next(tmp_path, direct):
    """Under the observation threat the victim's LSTM sees each episode as one sequence from a zero state."""
    from imap_rl.envs.threats.single_agent import SingleAgentThreat

    torch.manual_seed(1)
    emb, lstm, out_layer, sd = _lstm_policy(11, 8, 8, 3)
    victim = victim_from_checkpoint(load_checkpoint(_fake_atla_checkpoint(tmp_path, sd, obs_dim=11)), "fake")
    inputs, actions, act = [], [], victim.act

    def recording_act(nobs, *args, **kwargs):
        a = act(nobs, *args, **kwargs)
        inputs.append(np.array(nobs))
        actions.append(np.array(a))
        return a

    victim.act = recording_act
    threat = SingleAgentThreat(get_task("hopper"), victim, 2, kind="observation", direct=direct)
    threat.reset(0)
    rng = np.random.default_rng(0)
    ended = []  # per step: which envs' episodes ended there (the next step starts a new one)
    for t in range(150):
        out = threat.step(rng.uniform(-1, 1, (2, 11)).astype(np.float32))
        ended.append(out.terminated | out.truncated)
        if t == 6:  # restart env 1 alone, so that the two envs' episodes end at different steps
            threat.reset_slot(1, 99)
            threat.begin_episodes(np.array([False, True]))
            ended[t][1] = True
    threat.close()
    assert len(inputs) == 150  # the victim acts once per step
    for j in range(2):  # cut env j's steps where its episodes ended; replay each through torch from a zero state
        cuts = [0] + [t + 1 for t in range(149) if ended[t][j]] + [150]
        assert len(cuts) >= 5  # the random-weight hopper falls: several episodes in 150 steps
        for a, b in zip(cuts, cuts[1:], strict=False):
            seq = torch.from_numpy(np.stack([x[j] for x in inputs[a:b]]))[None]
            with torch.no_grad():
                ref = out_layer(lstm(emb(seq))[0])[0].numpy()
            np.testing.assert_allclose(np.stack([x[j] for x in actions[a:b]]), ref, rtol=1e-4, atol=1e-5)


@pytest.mark.parametrize("direct", [True, False])
def test_the_observation_threat_perturbs_a_zoo_victim_inside_its_own_normaliser(zoo, direct):
    """The ε-ball is around the victim's normalised input (ATLA's ZFilter), not around the raw observation."""
    from imap_rl.envs.threats.single_agent import SingleAgentThreat

    task = get_task("hopper")
    victim = load_victim("zoo:ATLA-PPO/hopper", task)
    pairs, normalize, act = [], victim.normalize, victim.act
    victim.normalize = lambda obs: pairs.append([np.array(obs), normalize(obs)]) or pairs[-1][1]

    def recording_act(nobs, *args, **kwargs):
        pairs[-1].append(np.array(nobs))
        return act(nobs, *args, **kwargs)

    victim.act = recording_act
    threat = SingleAgentThreat(task, victim, 3, kind="observation", eps=0.075, direct=direct)
    threat.reset(0)
    rng = np.random.default_rng(0)
    for _ in range(40):
        threat.step(rng.choice([-1.0, 1.0], (3, 11)).astype(np.float32))
    threat.close()
    raw, clean, seen = (np.stack([p[i] for p in pairs if len(p) == 3]) for i in range(3))
    assert len(raw) == 40
    gap = np.abs(seen - clean)
    assert gap.max() <= 0.075 + 1e-5 and np.mean(np.isclose(gap, 0.075, atol=1e-5)) > 0.95  # ±ε on each entry
    scale = victim.normalizer.scale
    np.testing.assert_allclose(clean, np.clip((raw - victim.normalizer.mean) / scale, -10, 10), rtol=1e-5, atol=1e-5)
    # in raw units the same perturbation is ε·scale, far from ε wherever the normaliser's scale is not 1
    assert np.abs(scale - 1).max() > 0.5 and np.abs(seen * scale - clean * scale).max() > 2 * 0.075
