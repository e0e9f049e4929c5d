import numpy as np
import pytest
import torch

from imap_rl.ppo import RunningMeanStd, ReturnNormalizer, gae, log_prob, policy_loss
from imap_rl.schedules import Schedule


def naive_gae(r, v, v_next, term, done, gamma, lam):
    T, n = r.shape
    adv = np.zeros((T, n))
    for j in range(n):
        for t in range(T):
            a, discount = 0.0, 1.0
            for u in range(t, T):
                delta = r[u, j] + gamma * v_next[u, j] * (1 - term[u, j]) - v[u, j]
                a += discount * delta
                if done[u, j]:
                    break
                discount *= gamma * lam
            adv[t, j] = a
    return adv


def test_gae_matches_naive_sum_with_truncation_bootstrap():
    rng = np.random.default_rng(0)
    T, n = 12, 3
    r, v, vn = rng.normal(size=(T, n)), rng.normal(size=(T, n)), rng.normal(size=(T, n))
    term = np.zeros((T, n))
    trunc = np.zeros((T, n))
    term[4, 0] = 1
    trunc[7, 1] = 1  # time limit: bootstraps from V(final obs) but stops the recursion
    done = np.maximum(term, trunc)
    adv, ret = gae(r, v, vn, term, done, 0.99, 0.95)
    np.testing.assert_allclose(adv, naive_gae(r, v, vn, term, done, 0.99, 0.95), rtol=1e-5, atol=1e-5)
    np.testing.assert_allclose(ret, adv + v, rtol=1e-6)


def test_policy_loss_clips():
    adv = torch.tensor([1.0, -1.0])
    old = torch.zeros(2)
    loss, frac = policy_loss(torch.log(torch.tensor([2.0, 2.0])), old, adv, 0.2)
    # ratio 2: positive advantage is capped at 1.2, negative one keeps 2
    assert loss.item() == pytest.approx(-(1.2 * 1 + 2 * -1) / 2)
    assert frac.item() == 1.0


def test_log_prob_matches_torch():
    m, ls, a = torch.randn(5, 3), torch.randn(3) * 0.2, torch.randn(5, 3)
    ref = torch.distributions.Normal(m, ls.exp()).log_prob(a).sum(-1)
    torch.testing.assert_close(log_prob(m, ls.expand(5, 3), a), ref)


def test_running_mean_std_matches_numpy():
    rng = np.random.default_rng(1)
    x = rng.normal(3, 2, size=(1000, 4))
    rms = RunningMeanStd((4,))
    for chunk in np.split(x, 10):
        rms.update(chunk)
    np.testing.assert_allclose(rms.mean, x.mean(0), rtol=1e-4)
    np.testing.assert_allclose(rms.var, x.var(0), rtol=1e-3)


def test_return_normalizer_scales_to_unit_return_std():
    rng = np.random.default_rng(2)
    norm = ReturnNormalizer(8, 0.99)
    for _ in range(20):
        r = norm(rng.normal(5.0, 1.0, size=(64, 8)) * 100, np.zeros((64, 8), bool))
    assert 0.01 < np.abs(r).mean() < 1.0  # raw rewards of ~500 are scaled to O(0.1)


def test_schedules():
    assert Schedule("const").update(0.5, -1.0) == 1.0
    assert Schedule("linear").update(0.25, -1.0) == pytest.approx(0.75)
    assert Schedule("exp").update(0.5, -1.0) == pytest.approx(0.001**0.5)
    br = Schedule("br", eta=10.0)
    assert br.update(0.0, -1.0) == 1.0  # first batch: λ = 0
    # J rises from -1.0 to -0.9, short of the target -1/1.2 = -0.8333: λ = 10 * 0.0667
    assert br.update(0.1, -0.9) == pytest.approx(1 / (1 + 10 * (-1 / 1.2 + 0.9)))
    lam = br.lam
    br.update(0.2, -0.5)  # beats the target -0.75 by 0.25 -> λ = max(λ - 2.5, 0) = 0
    assert br.lam == max(lam - 10 * (-0.5 + 0.9 / 1.2), 0.0) == 0.0 and br.tau == 1.0
    pos = Schedule("br", eta=1.0)
    pos.update(0, 0.5)
    pos.update(0, 0.55)  # target 1.2 * 0.5 = 0.6 -> λ = 0.05
    assert pos.lam == pytest.approx(0.05)
    succ = Schedule("br", eta=1.0, success_task=True)
    succ.update(0, 0.9)
    succ.update(0, 0.95)  # target min(1.08, 1) = 1 -> λ = 0.05
    assert succ.lam == pytest.approx(0.05)
