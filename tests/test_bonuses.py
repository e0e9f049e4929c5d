import numpy as np
import pytest
import torch

from imap_rl.algo.bonuses import BonusConfig, PolicyCoverage, StateCoverage, make_bonus, particle_bonus
from imap_rl.algo.bonuses.buffer import StateBuffer
from imap_rl.algo.bonuses.divergence import Divergence
from imap_rl.algo.bonuses.knn import knn_distances, torch_knn_distances
from imap_rl.algo.bonuses.risk import risk_bonus
from imap_rl.algo.ppo import gaussian_kl


def brute_force_bonus(queries, reference, query_rows, k):
    """log(1 + mean of the k smallest distances), the query's own row excluded."""
    d = np.linalg.norm(queries[:, None, :].astype(np.float64) - reference[None, :, :], axis=-1)
    d[np.arange(len(queries)), query_rows] = np.inf
    return np.log1p(np.sort(d, axis=1)[:, :k].mean(1))


def test_particle_bonus_matches_brute_force():
    rng = np.random.default_rng(0)
    ref = rng.normal(size=(500, 7)).astype(np.float32)
    rows = rng.choice(500, size=60, replace=False)
    np.testing.assert_allclose(
        particle_bonus(ref[rows], ref, 10), brute_force_bonus(ref[rows], ref, rows, 10), rtol=1e-4, atol=1e-5
    )


def test_torch_fallback_matches_brute_force_with_chunking():
    rng = np.random.default_rng(1)
    ref = rng.normal(size=(700, 5)).astype(np.float32)
    d = torch_knn_distances(ref[:50], ref, 4, query_chunk=16, ref_chunk=64)
    full = np.sort(np.linalg.norm(ref[:50, None] - ref[None], axis=-1), axis=1)[:, :4]
    # |q|^2 + |r|^2 - 2 q.r loses ~1e-6 in d^2: self distances come out ~2e-3 instead of 0
    np.testing.assert_allclose(d, full, rtol=1e-3, atol=5e-3)


def test_duplicate_points_count_as_neighbours_not_self():
    pts = np.zeros((12, 3), np.float32)
    pts[11] = 1.0
    b = particle_bonus(pts[:1], pts, 10)  # 10 exact copies besides itself -> mean distance 0
    assert b[0] == pytest.approx(0.0, abs=1e-6)


def test_state_coverage_uses_the_most_recent_states_batch_included():
    rng = np.random.default_rng(2)
    sc = StateCoverage(4, k=3, recent=50)
    seen = []
    for _ in range(4):
        batch = rng.normal(size=(30, 4)).astype(np.float32)
        earlier = np.concatenate(seen)[-20:] if seen else np.zeros((0, 4), np.float32)  # 50 - 30 older states
        ref = np.concatenate([batch, earlier])
        np.testing.assert_allclose(sc(batch), brute_force_bonus(batch, ref, np.arange(30), 3), rtol=1e-4, atol=1e-5)
        seen.append(batch)
    big = rng.normal(size=(80, 4)).astype(np.float32)  # a batch larger than the FIFO: its own reference
    np.testing.assert_allclose(sc(big), brute_force_bonus(big, big, np.arange(80), 3), rtol=1e-4, atol=1e-5)


def test_policy_coverage_is_whole_capped_history_exact_and_ivf():
    rng = np.random.default_rng(3)
    exact = PolicyCoverage(3, k=5, capacity=400, exact_below=10**9)
    ivf = PolicyCoverage(3, k=5, capacity=400, exact_below=150, nprobe=64)
    seen = []
    for step in range(6):
        batch = (rng.normal(size=(100, 3)) + step).astype(np.float32)
        seen.append(batch)
        ref = np.concatenate(seen)[-400:]
        rows = np.arange(len(ref) - 100, len(ref))
        want = brute_force_bonus(batch, ref, rows, 5)
        np.testing.assert_allclose(exact(batch), want, rtol=1e-4, atol=1e-5)
        got = ivf(batch)
        assert np.corrcoef(got, want)[0, 1] > 0.99
    assert ivf.index.backend == "ivf" and exact.index.backend == "exact"


def test_policy_coverage_state_round_trip():
    rng = np.random.default_rng(4)
    a = PolicyCoverage(3, k=3, capacity=250, exact_below=10**9)
    for _ in range(4):
        a(rng.normal(size=(100, 3)).astype(np.float32))
    b = PolicyCoverage(3, k=3, capacity=250, exact_below=10**9)
    b.load_state_dict(a.state_dict())
    x = rng.normal(size=(100, 3)).astype(np.float32)
    np.testing.assert_allclose(a(x), b(x))


def test_state_buffer_fifo_order_and_ids():
    buf = StateBuffer(5, 1)
    for chunk in ([0, 1, 2], [3, 4, 5, 6]):
        buf.add(np.array(chunk, np.float32)[:, None])
    assert buf.ordered()[:, 0].tolist() == [2, 3, 4, 5, 6]
    assert (buf.first_id, buf.total) == (2, 7)


def test_risk_bonus():
    nxt = np.array([[3.0, 4.0], [0.0, 0.0]])
    np.testing.assert_allclose(risk_bonus(nxt, np.zeros((2, 2))), [-5.0, 0.0])


def test_gaussian_kl_matches_torch_distributions():
    g = torch.Generator().manual_seed(0)
    mp, mq = torch.randn(6, 3, generator=g), torch.randn(6, 3, generator=g)
    lp, lq = torch.randn(6, 3, generator=g) * 0.3, torch.randn(6, 3, generator=g) * 0.3
    p = torch.distributions.Normal(mp, lp.exp())
    q = torch.distributions.Normal(mq, lq.exp())
    ref = torch.distributions.kl_divergence(p, q).sum(-1)
    torch.testing.assert_close(gaussian_kl(mp, lp, mq, lq), ref, rtol=1e-5, atol=1e-6)


def test_divergence_mimic_learns_to_follow_the_policy():
    torch.manual_seed(0)
    d = Divergence(4, 2, (16, 16), lr=3e-3, max_grad_norm=10.0)
    obs = torch.randn(256, 4)
    mean, log_std = torch.tanh(obs[:, :2] * 2), torch.full((256, 2), -0.5)
    before = d.bonus(obs, mean, log_std).mean()
    for _ in range(300):
        d.update(obs, mean, log_std)
    after = d.bonus(obs, mean, log_std).mean()
    assert before > 0.3 and after < 0.1 * before


@pytest.mark.parametrize("method", ["sc", "pc"])
def test_multi_agent_coverage_mixes_adversary_and_victim(method):
    rng = np.random.default_rng(5)
    adv, vic = rng.normal(size=(64, 3)).astype(np.float32), rng.normal(size=(64, 5)).astype(np.float32)
    cfg = BonusConfig(k=4, xi=0.25)
    kw = dict(hidden=(8,), lr=1e-3, max_grad_norm=1.0)
    mixed = make_bonus(method, 3, 5, 2, cfg, multi_agent=True, **kw).score(adv, vic)
    want = 0.75 * particle_bonus(adv, adv, 4) + 0.25 * particle_bonus(vic, vic, 4)
    np.testing.assert_allclose(mixed, want, rtol=1e-4, atol=1e-5)
    single = make_bonus(method, 3, 5, 2, cfg, multi_agent=False, **kw).score(adv, vic)
    np.testing.assert_allclose(single, particle_bonus(adv, adv, 4), rtol=1e-4, atol=1e-5)  # ξ only applies in games


def test_ivf_retrains_on_growth_doubling_and_on_full_turnover():
    rng = np.random.default_rng(5)
    pc = PolicyCoverage(3, k=3, capacity=400, exact_below=100, nprobe=64)
    trainings = []
    for step in range(16):  # 100 points per step: sizes 100, 200, 400 (cap), then turnover every 400 points
        pc(rng.normal(size=(100, 3)).astype(np.float32) + 0.1 * step)
        trainings.append(pc.index.trainings)
    # trained at 100, 200 and 400 points (doublings), then after each 400 added (steps 8 and 12 and 16)
    assert trainings[:4] == [1, 2, 2, 3]
    assert trainings[7] == 4 and trainings[11] == 5 and trainings[15] == 6
    assert pc.index.index.ntotal == 400


def test_ivf_calibrates_the_probes_to_the_target_recall():
    rng = np.random.default_rng(6)
    pc = PolicyCoverage(8, k=5, capacity=20_000, exact_below=5_000, nprobe=64)
    exact = PolicyCoverage(8, k=5, capacity=20_000, exact_below=10**9)
    for _ in range(3):
        batch = rng.normal(size=(4000, 8)).astype(np.float32)
        got, want = pc(batch), exact(batch)
    idx = pc.index
    assert idx.backend == "ivf" and 1 <= idx.nprobe <= 64 and idx.calibration_recall >= 0.96
    assert idx.nprobe == 1 or idx.nprobe == 64 or idx.calibration_recall >= 0.96  # the fewest that reach it
    assert np.mean(np.isclose(got, want, rtol=1e-4)) > 0.9


@pytest.mark.parametrize("crowded", [False, True])
def test_ivf_retrains_early_when_new_states_crowd_a_few_lists(crowded):
    rng = np.random.default_rng(7)
    pc = PolicyCoverage(8, k=5, capacity=100_000, exact_below=2_000, nprobe=2)
    for _ in range(3):
        pc(rng.normal(size=(3000, 8)).astype(np.float32))
    trainings = pc.index.trainings
    # a tight cluster far from every centroid: all of it lands in one list that every query scans
    # (sizes chosen so that the history does not double: trained at 6000 points, 11000 at the end)
    new = 50 + 0.1 * rng.normal(size=(2000, 8)) if crowded else rng.normal(size=(2000, 8))
    pc(new.astype(np.float32))
    # the index update after this batch's search retrains only when the search over-scanned
    assert pc.index.trainings == trainings + crowded
    assert pc.index.index.ntotal == 11_000


def _streamed(pc, batch, chunk=700):
    pc.begin(len(batch))
    for i in range(0, len(batch), chunk):
        pc.feed(batch[i : i + chunk])
    return pc.finish()


def test_streamed_pc_equals_the_one_call_bonus_and_keeps_the_fifo():
    rng = np.random.default_rng(8)
    one = PolicyCoverage(8, k=5, capacity=12_000, exact_below=3_000, nprobe=64)
    streamed = PolicyCoverage(8, k=5, capacity=12_000, exact_below=3_000, nprobe=64)
    compared = 0
    for step in range(14):  # exact at first, then IVF; the FIFO fills at step 6 and turns over
        batch = (rng.normal(size=(2000, 8)) + 0.05 * step).astype(np.float32)
        want = one(batch)
        got = _streamed(streamed, batch)
        streamed.wait()
        np.testing.assert_array_equal(streamed.history.ordered(), one.history.ordered())
        assert streamed.history.total == one.history.total
        np.testing.assert_allclose(got, want, rtol=1e-5, atol=1e-6)  # chunking changes nothing
        compared += one.index.backend == "ivf"
        assert streamed.index.index is None or streamed.index.index.ntotal == streamed.history.size
    assert compared >= 8 and streamed.index.backend == "ivf" and streamed.index.trainings >= 3
    exact = particle_bonus(batch, streamed.history.view(), 5)  # approximate as calibrated: rank-faithful

    def rank(x):
        return np.argsort(np.argsort(x))

    assert np.corrcoef(rank(got), rank(exact))[0, 1] >= 0.99 and np.mean(np.isclose(got, exact, rtol=1e-4)) > 0.8


def test_streamed_pc_state_round_trip_waits_for_the_worker():
    rng = np.random.default_rng(9)
    pc = PolicyCoverage(4, k=3, capacity=5_000, exact_below=1_000)
    for _ in range(4):
        _streamed(pc, rng.normal(size=(1500, 4)).astype(np.float32))
    d = pc.state_dict()  # waits for the pending index update
    other = PolicyCoverage(4, k=3, capacity=5_000, exact_below=1_000)
    other.load_state_dict(d)
    batch = rng.normal(size=(1500, 4)).astype(np.float32)
    np.testing.assert_allclose(_streamed(other, batch), _streamed(pc, batch), rtol=1e-5)
    with pytest.raises(RuntimeError, match="without begin"):
        pc.finish()


@pytest.mark.parametrize("dim, lists", [(160, "float16"), (81, "float32")])  # 81: Ant's indexed dimensions
def test_grouped_list_scoring_equals_the_faiss_ivf_search(monkeypatch, dim, lists):
    import imap_rl.algo.bonuses.knn as knn

    rng = np.random.default_rng(10)
    pc = PolicyCoverage(dim, k=5, capacity=6_000, exact_below=1_000, nprobe=8, lists=lists)
    pc(rng.normal(size=(6_000, dim)).astype(np.float32))
    q = rng.normal(size=(1500, dim)).astype(np.float32)
    nprobe, nlist = pc.index.index.nprobe, pc.index.index.nlist
    assert dim >= knn.GROUPED_FROM_DIM and 1500 * nprobe >= knn.GROUPED_QUERIES_PER_LIST * nlist  # grouped path
    d_grouped, i_grouped, _, _ = pc.index.search_chunk(q, 6)
    monkeypatch.setattr(knn, "GROUPED_FROM_DIM", 10**9)
    d_faiss, i_faiss, _, _ = pc.index.search_chunk(q, 6)
    assert np.mean(i_grouped == i_faiss) > 0.999  # the same probed lists, every point scored
    np.testing.assert_allclose(d_grouped, d_faiss, rtol=1e-4)


def test_ivf_leaves_constant_dimensions_out_and_retrains_when_one_varies():
    """Dims constant in the history (Ant's never-touching bodies) are left out of the index with the
    same answers as an index without them; a batch that varies in one is answered with it."""
    rng = np.random.default_rng(11)
    const = [1, 4, 6]
    full = PolicyCoverage(8, k=5, capacity=12_000, exact_below=3_000, nprobe=64)
    reduced = PolicyCoverage(5, k=5, capacity=12_000, exact_below=3_000, nprobe=64)
    for step in range(8):
        batch = (rng.normal(size=(2000, 8)) + 0.05 * step).astype(np.float32)
        batch[:, const] = [0.0, 0.0, 1.5]
        got = _streamed(full, batch) if step % 2 else full(batch)
        want = reduced(np.delete(batch, const, axis=1))
        np.testing.assert_allclose(got, want, rtol=1e-5, atol=1e-6)
    full.wait()
    assert full.index.backend == "ivf" and full.index.index.d == 5 and list(full.index.dropped) == const
    trainings = full.index.trainings
    for streamed in (True, False):  # one point leaves a constant: retrained with that dimension, same answers
        batch = rng.normal(size=(2000, 8)).astype(np.float32)
        batch[:, const] = [0.0, 0.0, 1.5]
        batch[7, 4] = 0.5 if streamed else -0.25
        got = _streamed(full, batch) if streamed else full(batch)
        full.wait()
        assert full.index.index.d == 6 and list(full.index.dropped) == [1, 6]
        assert full.index.index.ntotal == full.history.size
        exact = particle_bonus(batch, full.history.view(), 5)
        assert np.corrcoef(got, exact)[0, 1] > 0.99 and np.isclose(got[7], exact[7], rtol=1e-4)
    assert full.index.trainings == trainings + 1
    # queries off the constants (the offset path of a plain search) get their full distances
    q = rng.normal(size=(50, 8)).astype(np.float32)
    full.index.index.nprobe = full.index.index.nlist
    np.testing.assert_allclose(
        full.index.search(q, full.history.view(), 6), knn_distances(q, full.history.view(), 6), rtol=1e-4
    )


@pytest.mark.parametrize("lists, code_size", [("float16", 2 * 8), ("float32", 4 * 8)])
def test_ivf_lists_answer_with_exact_float32_distances(lists, code_size):
    rng = np.random.default_rng(12)
    pc = PolicyCoverage(8, k=5, capacity=6_000, exact_below=1_000, lists=lists)
    pc(rng.normal(size=(5_000, 8)).astype(np.float32))
    pc.wait()
    ivf = pc.index.index
    assert pc.index.backend == "ivf" and ivf.code_size == code_size
    ivf.nprobe = ivf.nlist  # every list probed: the search is exhaustive
    batch = rng.normal(size=(1_000, 8)).astype(np.float32)
    got = pc(batch)
    ref = pc.history.ordered()
    want = brute_force_bonus(batch, ref, np.arange(len(ref) - 1000, len(ref)), 5)
    np.testing.assert_allclose(got, want, rtol=1e-5)  # float16 distances would be off by ~1e-3


def test_unknown_list_storage_is_refused():
    with pytest.raises(ValueError, match="float32, float16"):
        PolicyCoverage(8, lists="int8")
