"""An evaluation's episode i depends on i alone: the same returns, lengths and outcomes with 1, 8 or 16
environments side by side, on a dense, a goal and a maze task, clean, under random noise and under an
adversary (the victims' and the adversary's forward passes are computed a row at a time)."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from imap_rl.algo.adversary import Adversary
from imap_rl.algo.config import AttackConfig
from imap_rl.algo.ppo import GaussianPolicy, RunningMeanStd
from imap_rl.envs.threats.factory import make_threat
from imap_rl.envs.victims.base import rowwise
from imap_rl.evaluate import evaluate_adversary


def a_strong_untrained_adversary(task: str) -> Adversary:
    threat = make_threat(task, None, 1)
    obs_dim, act_dim = threat.obs.shape[1], threat.act_dim
    threat.close()
    torch.manual_seed(0)
    policy = GaussianPolicy(obs_dim, act_dim, (16,))
    with torch.no_grad():
        policy.mean[-1].weight.mul_(300.0)  # outputs well inside (-1, 1) and far from 0: the perturbation matters
    return Adversary(policy, RunningMeanStd((obs_dim,)), 10.0, {})


@pytest.mark.parametrize("task,episodes", [("hopper", 12), ("ant-umaze", 12), ("fetch-reach", 20)])
def test_episode_i_is_the_same_with_1_8_or_16_envs(task, episodes):
    cfg = AttackConfig(task=task)
    adversary = a_strong_untrained_adversary(task)
    runs = [
        evaluate_adversary(cfg, adversary, episodes=episodes, envs=n, attacks=("none", "random", "adversary"))
        for n in (1, 8, 16)
    ]
    for name in ("none", "random", "adversary"):
        first = runs[0]["results"][name]
        for other in runs[1:]:
            result = other["results"][name]
            for key in ("returns", "lengths", "victim_won", "adversary_won"):
                assert result.get(key) == first.get(key), (task, name, key)
    clean, attacked = (runs[0]["results"][k]["returns"] for k in ("none", "adversary"))
    assert clean != attacked  # the adversary changes the episodes: its actions are part of what is compared


def test_a_rowwise_product_does_not_depend_on_the_rows_beside_it():
    rng = np.random.default_rng(0)
    for k, n in [(11, 64), (27, 256), (256, 256)]:
        w = rng.standard_normal((k, n)).astype(np.float32)
        x = rng.standard_normal((64, k)).astype(np.float32)
        full = rowwise(x, w)
        assert np.allclose(full, x @ w, rtol=1e-5, atol=1e-4)
        for m in (1, 3, 8, 16):
            for i in (0, 5):
                assert np.array_equal(rowwise(x[i : i + m], w), full[i : i + m])
