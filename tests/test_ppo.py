import numpy as np
import pytest
import torch

from imap_rl.algo.ppo import ReturnNormalizer, RunningMeanStd, gae, log_prob, mix_advantages, policy_loss
from imap_rl.algo.schedules import Schedule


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
    # first batch (the authors' rule): J_{k-1} is J_0 itself, so J = -1.0 misses its own target -1/1.2
    lam0 = 10 * (-1 / 1.2 + 1.0)
    assert br.update(0.0, -1.0) == pytest.approx(1 / (1 + lam0)) == pytest.approx(0.375)
    # J rises from -1.0 to -0.9, short of the target -1/1.2 = -0.8333: λ grows by 10 * 0.0667
    assert br.update(0.1, -0.9) == pytest.approx(1 / (1 + lam0 + 10 * (-1 / 1.2 + 0.9)))
    lam = br.lam
    br.update(0.2, -0.5)  # beats the target -0.75 by 0.25 -> λ = max(λ - 2.5, 0) = 0
    assert br.lam == max(lam - 10 * (-0.5 + 0.9 / 1.2), 0.0) == 0.0 and br.tau == 1.0
    pos = Schedule("br", eta=1.0)
    pos.update(0, 0.5)  # first batch: target 0.6 -> λ = 0.1
    assert pos.lam == pytest.approx(0.1)
    pos.update(0, 0.55)  # target 1.2 * 0.5 = 0.6 -> λ = 0.1 + 0.05
    assert pos.lam == pytest.approx(0.15)
    succ = Schedule("br", eta=1.0, success_task=True)
    succ.update(0, 0.9)  # success task, first batch: J_{k-1} = 0, the target 0 is met -> λ = 0
    assert succ.lam == 0.0 and succ.tau == 1.0
    succ.update(0, 0.95)  # target min(1.08, 1) = 1 -> λ = 0.05
    assert succ.lam == pytest.approx(0.05)


def _minibatch_normalised(a):
    return (a - a.mean()) / (a.std() + 1e-8)


def test_raw_units_mix_is_gae_on_raw_rewards_with_denormalised_values():
    """Our ``raw`` mix (GAE on rewards / σ, values in normalised units, then σ_in/σ_ex) is the authors'
    rule: GAE on raw rewards with values × σ, ``adv_ex + τ·adv_in``, normalised per minibatch."""
    rng = np.random.default_rng(3)
    T, n, tau = 64, 4, 0.7
    term = rng.random((T, n)) < 0.03
    done = term | (rng.random((T, n)) < 0.02)
    r_ex, r_in = rng.normal(-1.2, 0.4, (T, n)), rng.gamma(2.0, 0.2, (T, n))
    s_ex, s_in = 31.0, 4.1
    v = {k: rng.normal(size=(T, n)) for k in ("ex", "in", "ex1", "in1")}
    a_ex, _ = gae(r_ex / s_ex, v["ex"], v["ex1"], term, done, 0.99, 0.95)
    a_in, _ = gae(r_in / s_in, v["in"], v["in1"], term, done, 0.99, 0.95)
    ours = _minibatch_normalised(mix_advantages(a_ex, a_in, tau, s_ex, s_in, "raw"))
    raw_ex, _ = gae(r_ex, s_ex * v["ex"], s_ex * v["ex1"], term, done, 0.99, 0.95)
    raw_in, _ = gae(r_in, s_in * v["in"], s_in * v["in1"], term, done, 0.99, 0.95)
    np.testing.assert_allclose(ours, _minibatch_normalised(raw_ex + tau * raw_in), rtol=1e-4, atol=1e-4)
    # per-stream: the streams' own scales cancel, so the intrinsic weight is τ whatever r_in's size
    per = _minibatch_normalised(mix_advantages(a_ex, a_in, tau, s_ex, s_in, "per-stream"))
    np.testing.assert_allclose(per, _minibatch_normalised(raw_ex / s_ex + tau * raw_in / s_in), rtol=1e-4, atol=1e-4)
    assert not np.allclose(ours, per, atol=1e-2)
    assert mix_advantages(a_ex, None, tau, s_ex, s_in, "raw") is a_ex  # SA-RL: untouched
