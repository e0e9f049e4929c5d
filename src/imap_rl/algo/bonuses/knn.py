"""k-nearest-neighbour particle estimator of state entropy (k = 10, docs/design.md).

``b(x) = log(1 + mean_{j=1..k} ||x - y_(j)||_2)`` over a reference set Y with the query
itself excluded. Queries are always members of Y here, so self-exclusion is "search
k + 1 neighbours, drop the nearest" (a member's nearest point is itself, at distance 0),
which works for every backend.

Backends (chosen by size in :class:`GrowingIndex`, figures in docs/performance.md):
exact search (faiss ``IndexFlatL2``, or chunked torch where faiss is missing) while the
history is small, a faiss IVF index (approximate; its probes calibrated to recall@10 ≥ 0.96) once it is large.
"""

from __future__ import annotations

import contextlib
import math
import os
import threading
from collections.abc import Iterator
from concurrent.futures import ThreadPoolExecutor
from typing import Any

import numpy as np
import torch

from .buffer import StateBuffer

# faiss's bundled OpenBLAS runs one thread while imap-rl computes (imap_rl.blas, threadpoolctl)
faiss: Any  # typed as Any: faiss's SWIG stubs do not describe its numpy wrappers
try:
    import faiss
except ImportError:  # pragma: no cover - faiss-cpu is a dependency; torch is the fallback
    faiss = None

#: OpenMP threads for faiss searches (the machine's cores); torch is set back afterwards.
FAISS_THREADS = int(os.environ.get("IMAP_RL_FAISS_THREADS", os.cpu_count() or 1))
#: OpenMP threads of the background kNN worker (it runs beside the simulation and the PPO update).
BACKGROUND_THREADS = int(os.environ.get("IMAP_RL_BACKGROUND_THREADS", 1))

_worker: ThreadPoolExecutor | None = None
_worker_lock = threading.Lock()


def background() -> ThreadPoolExecutor:
    """The process's single kNN worker thread: jobs run one at a time, in submission order
    (so faiss's global search counters and each index see one job at a time)."""
    global _worker
    with _worker_lock:
        if _worker is None:
            init = (lambda: faiss.omp_set_num_threads(BACKGROUND_THREADS)) if faiss is not None else None
            _worker = ThreadPoolExecutor(1, thread_name_prefix="imap-rl-knn", initializer=init)
        return _worker


@contextlib.contextmanager
def faiss_threads() -> Iterator[None]:
    # faiss and torch share one OpenMP runtime: setting faiss's thread count silently changes
    # torch's too, which slows the small-network updates (docs/performance.md). The
    # OpenMP thread count is per calling thread: the background worker keeps its own
    # (set once when it starts) and must not touch torch's, which is process-wide for MKL.
    if threading.current_thread() is not threading.main_thread():
        yield
        return
    torch_threads = torch.get_num_threads()
    faiss.omp_set_num_threads(FAISS_THREADS)
    try:
        yield
    finally:
        torch.set_num_threads(torch_threads)


def torch_knn_distances(
    queries: np.ndarray, reference: np.ndarray, k: int, *, query_chunk: int = 1024, ref_chunk: int = 16_384
) -> np.ndarray:
    """Exact distances to the ``k`` nearest rows of ``reference`` (ascending), chunked both ways."""
    q = torch.from_numpy(np.ascontiguousarray(queries, np.float32))
    r_all = torch.from_numpy(np.ascontiguousarray(reference, np.float32))
    k = min(k, r_all.shape[0])
    out = torch.empty(q.shape[0], k)
    r_sq_all = (r_all * r_all).sum(1)
    for i in range(0, q.shape[0], query_chunk):
        qc = q[i : i + query_chunk]
        q_sq = (qc * qc).sum(1, keepdim=True)
        best = torch.empty(qc.shape[0], 0)
        for j in range(0, r_all.shape[0], ref_chunk):
            d2 = (q_sq + r_sq_all[j : j + ref_chunk] - 2.0 * qc @ r_all[j : j + ref_chunk].T).clamp_min_(0.0)
            best = torch.cat([best, d2], 1).topk(min(k, best.shape[1] + d2.shape[1]), dim=1, largest=False).values
        out[i : i + query_chunk] = best.sqrt()
    return out.numpy()


def knn_distances(queries: np.ndarray, reference: np.ndarray, k: int) -> np.ndarray:
    """Exact distances to the ``k`` nearest rows of ``reference`` (faiss when available)."""
    if faiss is None:
        return torch_knn_distances(queries, reference, k)
    index = faiss.IndexFlatL2(reference.shape[1])
    with faiss_threads():
        index.add(np.ascontiguousarray(reference, np.float32))
        d2, _ = index.search(np.ascontiguousarray(queries, np.float32), min(k, len(reference)))
    return np.sqrt(np.maximum(d2, 0.0))


def bonus_from_distances(d: np.ndarray) -> np.ndarray:
    """Drop the self match (column 0) and apply ``log(1 + mean distance)``."""
    return np.log1p(d[:, 1:].mean(1))


def particle_bonus(queries: np.ndarray, reference: np.ndarray, k: int) -> np.ndarray:
    """The kNN particle bonus of each query, which must itself be a row of ``reference``."""
    return bonus_from_distances(knn_distances(queries, reference, k + 1))


#: History size from which :class:`GrowingIndex` switches from exact search to IVF.
EXACT_BELOW = 10_000
#: Most IVF lists probed per query; each (re)training picks the fewest of 1, 2, 4, … that
#: reach ``TARGET_RECALL`` on a sample of the newest points (low dimensions need few).
NPROBE = 32
TARGET_RECALL, TARGET_RHO, CALIBRATION_QUERIES = 0.96, 0.99, 256
#: Candidates per wanted neighbour that a search takes from the lists and scores exactly.
RERANK = 2
#: How the IVF lists store the points: float32 (``IndexIVFFlat``) or float16 (``QT_fp16`` scalar
#: quantizer, half the memory). Which scans faster depends on the CPU: on one host float16 took Ant's
#: search from 1.33 to 0.89 s; on another (AMD EPYC, AVX2) faiss's float16 scan ran at ~2 ns per
#: dimension and float32 was 2.7× faster (docs/performance.md). float32 is the default.
LISTS = ("float32", "float16")
#: Retrain early when a search scanned this many times the points of ``nprobe`` average lists.
MAX_SCAN_RATIO = 4.0
#: From this (indexed) dimension on, and when a list is probed by this many queries of a chunk
#: on average, background searches score each probed list against all its queries in one
#: matrix product (Ant's 81 indexed dims, the games' 380) instead of faiss's per-query scan,
#: which is memory-bound for long vectors. At 10^6 real states with float16 lists (docs/performance.md):
#: Ant 81 dims 2.0 s grouped vs 5.4 s faiss per update; Hopper 11 dims 1.8 vs 0.94 s
#: (with float32 lists, grouped from 64 dims: Ant 1.86 s; faiss's float32 scan at 81 dims not timed).
GROUPED_FROM_DIM, GROUPED_QUERIES_PER_LIST = 64, 16


def _ranks(x: np.ndarray) -> np.ndarray:
    return np.argsort(np.argsort(x)).astype(np.float64)


class GrowingIndex:
    """A FIFO point set with kNN search: exact while small, faiss IVF once large.

    The IVF index is (re)trained whenever as many points have been added since the last
    training as the index held then: while the history grows that is each doubling, once
    the FIFO is full it is each full turnover, so the coarse centroids follow the drifting
    state distribution (stale centroids make the lists unbalanced and the search slow).
    Between trainings new points are added with consecutive ids and evicted ids removed,
    so the index always mirrors the FIFO contents.

    Each (re)training also calibrates ``nprobe``: the fewest probed lists (1, 2, 4, …, at
    most ``nprobe``) whose recall@k and Spearman ρ of the bonuses reach ``TARGET_RECALL``
    and ``TARGET_RHO`` against exact search, for a sample of the newest eighth of the
    points, which the centroids are trained without (as the batches that arrive after a
    training are). Low-dimensional states need few probes, the games' 380-dim observations
    the most.

    New states in regions the centroids do not cover all land in a few lists, which every
    query near them must then scan; when a search scans more than ``MAX_SCAN_RATIO`` times
    the points of ``nprobe`` average lists (faiss counts them), the next sync retrains, at
    most once per eighth of the index added. (Routing high-dimensional points through a PCA
    subspace with exact re-ranking was measured and dropped: on YouShallNotPass states it
    lost recall for little speed, docs/performance.md.)

    The lists store the points as float32 or, with ``lists="float16"``, as float16
    (``IndexIVFScalarQuantizer``, ``QT_fp16``: half the memory; faster where the scan is bound
    by memory traffic, slower where faiss's float16 decoding is, see ``LISTS``). Each search asks
    the lists for ``RERANK`` times the wanted neighbours and scores those candidates exactly
    (float32, all dimensions) from the FIFO buffer the index mirrors, so with float16 lists the
    answers are the float32 IVF search's (on the real Hopper and Ant histories all of its
    neighbours were recovered).

    Dimensions that hold one value in every indexed point (Ant's contact forces of bodies that
    never touch anything: 30 of its 111) are left out of the index at each training: they add
    nothing to a distance between indexed points and the same amount to every distance from a
    query, so the candidates (and the probed lists) are the same, and the exact re-ranking
    scores all dimensions. Points that differ from the constants are never inserted into the
    reduced index: the sync that would insert them retrains it with those dimensions.
    """

    def __init__(
        self,
        dim: int,
        *,
        exact_below: int = EXACT_BELOW,
        nprobe: int = NPROBE,
        seed: int = 0,
        k: int = 11,
        lists: str = "float32",
    ):
        if lists not in LISTS:
            raise ValueError(f"unknown list storage {lists!r}; choose from {', '.join(LISTS)}")
        self.dim, self.exact_below, self.max_nprobe, self.seed, self.k = dim, exact_below, nprobe, seed, k
        self.lists = lists
        self._code_dtype = np.dtype(np.float16 if lists == "float16" else np.float32)
        self.nprobe = nprobe
        self.calibration_recall = self.calibration_rho = float("nan")
        self.scan_ratio = 1.0  # points scanned per query / (nprobe · mean list size), last search
        self.index: Any = None  # a faiss IndexIVF once trained
        self.trained_size = 0  # live points when the index was last trained …
        self.trained_total = 0  # … and points ever added by then
        self.trainings = 0
        self.removed_below = 0  # ids below this are already evicted from the index
        self.kept = np.arange(dim)  # the indexed dimensions; the others hold ``constants`` in every indexed point
        self.dropped, self.constants = np.arange(0), np.zeros(0, np.float32)
        self._buffer: StateBuffer | None = None  # the points the index mirrors (the re-ranking reads them)
        self._scanned = self._expected = 0.0  # scan counters of a chunked (streamed) search

    @property
    def backend(self) -> str:
        return "ivf" if self.index is not None else "exact"

    def nlist(self, n: int) -> int:
        # ~4·sqrt(n) lists, with at least 39 training points per list as faiss recommends
        return int(max(1, min(4 * math.sqrt(n), n // 39, 8192)))

    def sync(self, buffer: StateBuffer, new: np.ndarray, assign: np.ndarray | None = None) -> None:
        """Bring the index up to date after ``new`` (the newest points) were added to ``buffer``
        (``assign``: their lists under the current centroids, when already known)."""
        self._buffer = buffer
        if faiss is None or buffer.size < self.exact_below:
            self.index = None
            return
        added = buffer.total - self.trained_total
        # over-scanning retrains early, but at most once per eighth of the index added (a retraining costs
        # ~20 searches at 10^6 x 111 dims)
        stale = added >= self.trained_size or (self.scan_ratio > MAX_SCAN_RATIO and 8 * added >= self.trained_size)
        if self.index is None or stale or not self.holds(new):
            self._rebuild(buffer.ordered(), buffer.first_id)
            self.trained_total = buffer.total
            return
        with faiss_threads():
            self.evict_below(buffer.first_id)
            new = self._reduce(new)
            ids = np.arange(buffer.total - len(new), buffer.total, dtype=np.int64)
            if assign is None:
                self.index.add_with_ids(new, ids)
            else:
                assign = np.ascontiguousarray(assign, np.int64)  # named: swig_ptr keeps no reference
                self.index.add_core(len(new), faiss.swig_ptr(new), faiss.swig_ptr(ids), faiss.swig_ptr(assign))

    def holds(self, points: np.ndarray) -> bool:
        """Whether ``points`` take the constants of the dimensions left out of the index."""
        return bool((points[:, self.dropped] == self.constants).all()) if len(self.dropped) else True

    def _reduce(self, x: np.ndarray) -> np.ndarray:
        """The indexed dimensions of ``x`` (float32, contiguous)."""
        x = np.ascontiguousarray(x, np.float32)
        return np.ascontiguousarray(x[:, self.kept]) if len(self.dropped) else x

    def _rerank(self, queries: np.ndarray, ids: np.ndarray, k: int) -> tuple[np.ndarray, np.ndarray]:
        """Exact squared distances (all dimensions, float32) from the buffer of the candidates
        ``ids`` (-1: none) of each query, and the ``k`` nearest of them, ascending."""
        buf = self._buffer
        assert buf is not None  # set by sync() before any search
        rows = (buf.pos - (buf.total - ids)) % buf.capacity  # id -> slot of the ring buffer
        d2 = np.empty(ids.shape, np.float32)
        step = max(1, (1 << 22) // (ids.shape[1] * buf.dim))  # ~16 MB of gathered candidates at a time
        for i in range(0, len(ids), step):
            diff = buf.data[rows[i : i + step]] - queries[i : i + step, None, :]
            d2[i : i + step] = np.einsum("qcd,qcd->qc", diff, diff)
        d2[ids < 0] = np.inf
        top = np.argsort(d2, axis=1, kind="stable")[:, :k]
        d2, ids = np.take_along_axis(d2, top, 1), np.take_along_axis(ids, top, 1)
        ids[~np.isfinite(d2)] = -1
        return d2, ids

    def _rebuild(self, points: np.ndarray, first_id: int) -> None:
        n = len(points)
        nlist = self.nlist(n)
        varying = points.max(0) != points.min(0)
        varying[np.argmax(varying)] = True  # at least one dimension is indexed
        self.kept, self.dropped = np.flatnonzero(varying), np.flatnonzero(~varying)
        self.constants = np.ascontiguousarray(points[0, self.dropped], np.float32)
        reduced = self._reduce(points)
        rng = np.random.default_rng(self.seed + n)
        # 32 points per centroid and 10 k-means iterations: the centroids only route the
        # search (every probed list is scanned exactly), so a rough clustering suffices and
        # a retraining at 10^6 points stays a few seconds. The newest eighth is held out of the
        # sample: the calibration queries come from it, as later batches arrive after training.
        older = n - max(1, n // 8)
        sample = reduced[rng.choice(older, size=min(older, 32 * nlist), replace=False)]
        quantizer = faiss.IndexFlatL2(len(self.kept))
        if self.lists == "float16":
            index = faiss.IndexIVFScalarQuantizer(
                quantizer, len(self.kept), nlist, faiss.ScalarQuantizer.QT_fp16, faiss.METRIC_L2, False
            )
        else:
            index = faiss.IndexIVFFlat(quantizer, len(self.kept), nlist, faiss.METRIC_L2)
        index.cp.seed, index.cp.niter, index.cp.min_points_per_centroid = self.seed, 10, 16
        with faiss_threads():
            index.train(sample)
            index.add_with_ids(reduced, np.arange(first_id, first_id + n, dtype=np.int64))
        del reduced
        self.index, self.trained_size = index, n
        self.trainings += 1
        self.removed_below = first_id
        self._quantizer = quantizer  # keep the quantizer alive as long as the index
        self._calibrate(points, points[older:], rng)
        self.scan_ratio = 1.0  # the calibration's searches are no evidence of stale centroids

    def _calibrate(self, points: np.ndarray, recent: np.ndarray, rng: np.random.Generator) -> None:
        """The fewest probes (powers of two up to ``max_nprobe``) reaching TARGET_RECALL and
        TARGET_RHO for points the centroids were not trained on (``recent``, the newest ones)."""
        probe = np.ascontiguousarray(
            recent[rng.choice(len(recent), min(len(recent), CALIBRATION_QUERIES), replace=False)], np.float32
        )
        exact = knn_distances(probe, points, self.k)
        kth, b_exact = exact[:, -1:] * (1 + 1e-5), _ranks(bonus_from_distances(exact))
        nprobe = 1
        while True:
            self.index.nprobe = self.nprobe = min(nprobe, self.max_nprobe)
            d = self.search(probe, points, self.k)
            self.calibration_recall = float(np.mean((d[:, 1:] <= kth).sum(1) / (self.k - 1)))
            self.calibration_rho = float(np.corrcoef(_ranks(bonus_from_distances(d)), b_exact)[0, 1])
            good = self.calibration_recall >= TARGET_RECALL and self.calibration_rho >= TARGET_RHO
            if good or nprobe >= self.max_nprobe:
                return
            nprobe *= 2

    def state_dict(self) -> dict[str, np.ndarray] | None:
        """The IVF index as centroids and each list's ids in list order (the points themselves are the
        mirrored buffer's), with the calibration and retraining bookkeeping; ``None`` while exact."""
        if self.index is None:
            return None
        inv = self.index.invlists
        sizes = np.array([inv.list_size(j) for j in range(self.index.nlist)], np.int64)
        ids = np.concatenate(
            [
                faiss.rev_swig_ptr(inv.get_ids(j), int(n)).copy() if n else np.zeros(0, np.int64)
                for j, n in enumerate(sizes)
            ]
        )
        centroids = self._quantizer.reconstruct_n(0, self._quantizer.ntotal)
        return {
            "centroids": centroids,
            "sizes": sizes,
            "ids": ids,
            "kept": self.kept,
            "dropped": self.dropped,
            "constants": self.constants,
            "scalars": np.array(
                [self.nprobe, self.trained_size, self.trained_total, self.trainings, self.removed_below], np.int64
            ),
            "floats": np.array([self.calibration_recall, self.calibration_rho, self.scan_ratio]),
        }

    def load_state_dict(self, d: dict[str, np.ndarray] | None, buffer: StateBuffer) -> None:
        """Rebuild the index of :meth:`state_dict` over ``buffer`` (restored first): the same centroids and
        the same points in the same order in every list, so searches give the same answers."""
        if d is None or faiss is None:  # exact search (or no faiss here): nothing to restore
            self.index = None
            self.sync(buffer, buffer.view()[:0])
            return
        self._buffer = buffer
        self.kept, self.dropped = np.asarray(d["kept"], np.int64), np.asarray(d["dropped"], np.int64)
        self.constants = np.asarray(d["constants"], np.float32)
        centroids = np.ascontiguousarray(d["centroids"], np.float32)
        dim, nlist = len(self.kept), len(centroids)
        quantizer = faiss.IndexFlatL2(dim)
        quantizer.add(centroids)
        if self.lists == "float16":
            index = faiss.IndexIVFScalarQuantizer(
                quantizer, dim, nlist, faiss.ScalarQuantizer.QT_fp16, faiss.METRIC_L2, False
            )
        else:
            index = faiss.IndexIVFFlat(quantizer, dim, nlist, faiss.METRIC_L2)
        index.is_trained = True
        ids = np.ascontiguousarray(d["ids"], np.int64)
        assign = np.ascontiguousarray(np.repeat(np.arange(nlist, dtype=np.int64), np.asarray(d["sizes"])))
        rows = (buffer.pos - (buffer.total - ids)) % buffer.capacity
        points = self._reduce(buffer.data[rows])
        with faiss_threads():
            index.add_core(len(ids), faiss.swig_ptr(points), faiss.swig_ptr(ids), faiss.swig_ptr(assign))
        (self.nprobe, self.trained_size, self.trained_total, self.trainings, self.removed_below) = (
            int(x) for x in d["scalars"]
        )
        self.calibration_recall, self.calibration_rho, self.scan_ratio = (float(x) for x in d["floats"])
        index.nprobe = self.nprobe
        self.index, self._quantizer = index, quantizer

    def evict_below(self, first_id: int) -> None:
        """Remove the points with ids below ``first_id`` (evicted by the FIFO) from the IVF index."""
        if self.index is not None and first_id > self.removed_below:
            with faiss_threads():
                self.index.remove_ids(faiss.IDSelectorRange(0, first_id))
            self.removed_below = first_id

    def search_chunk(self, queries: np.ndarray, k: int) -> tuple[np.ndarray, ...] | None:
        """Squared distances and ids of the ``k`` nearest indexed points, and the queries' probed
        lists with their centroid distances (IVF only; ``None`` while exact). Missing neighbours
        (probed lists too small) have id -1. Scan counts add up over the chunks of a batch until
        :meth:`end_chunks`."""
        if self.index is None:
            return None
        full = np.ascontiguousarray(queries, np.float32)
        queries = self._reduce(full)
        with faiss_threads():
            coarse, probes = self._quantizer.search(queries, self.index.nprobe)
        per_list = len(queries) * self.index.nprobe / self.index.nlist  # queries probing each list, on average
        if self.index.d >= GROUPED_FROM_DIM and per_list >= GROUPED_QUERIES_PER_LIST:
            d2, ids, scanned = self._search_grouped(queries, RERANK * k, probes)
        else:
            stats = faiss.cvar.indexIVF_stats
            stats.reset()
            with faiss_threads():
                d2, ids = self.index.search_preassigned(queries, RERANK * k, probes, coarse)
            scanned = stats.ndis
        d2, ids = self._rerank(full, ids, k)
        self._scanned += scanned
        self._expected += len(queries) * self.index.nprobe * self.index.ntotal / self.index.nlist
        return d2, ids, probes, coarse

    def _search_grouped(self, queries: np.ndarray, k: int, probes: np.ndarray) -> tuple[np.ndarray, np.ndarray, int]:
        """The IVF search (same probed lists, every point of them scored), list by list: the queries
        probing a list are scored against it in one matrix product and merged into their running
        k best. For long vectors this reads each list once per chunk of queries instead of once
        per query (faiss's per-query scan is memory-bound there: ~5x slower at 380 dims)."""
        (nq, dim), nprobe = queries.shape, probes.shape[1]
        invlists = faiss.extract_index_ivf(self.index).invlists
        q = torch.from_numpy(queries)
        q_sq = (q * q).sum(1)
        best_d = torch.full((nq, k), float("inf"))
        best_i = torch.full((nq, k), -1, dtype=torch.int64)
        flat = probes.ravel()
        order = np.argsort(flat, kind="stable")
        lists, starts = np.unique(flat[order], return_index=True)
        scanned = 0
        for lst, lo, hi in zip(lists.tolist(), starts.tolist(), [*starts[1:].tolist(), len(order)]):
            n = invlists.list_size(lst) if lst >= 0 else 0
            if n == 0:
                continue
            rows = torch.from_numpy(order[lo:hi] // nprobe)  # each query probes a list at most once
            codes = faiss.rev_swig_ptr(invlists.get_codes(lst), n * dim * self._code_dtype.itemsize)
            x = torch.from_numpy(codes.view(self._code_dtype).reshape(n, dim).astype(np.float32))
            x_ids = torch.from_numpy(faiss.rev_swig_ptr(invlists.get_ids(lst), n).view(np.int64))
            d2 = (q_sq[rows, None] + (x * x).sum(1)[None, :] - 2.0 * (q[rows] @ x.T)).clamp_min_(0.0)
            cand_d = torch.cat([best_d[rows], d2], 1)
            cand_i = torch.cat([best_i[rows], x_ids.expand(len(rows), n)], 1)
            top_d, top = cand_d.topk(k, dim=1, largest=False, sorted=False)
            best_d[rows], best_i[rows] = top_d, cand_i.gather(1, top)
            scanned += n * len(rows)
        best_d, srt = best_d.sort(1)
        ids = best_i.gather(1, srt).numpy()
        dist = best_d.numpy()
        ids[~np.isfinite(dist)] = -1
        return dist, ids, scanned

    def search_within(
        self, points: np.ndarray, first_id: int, k: int, probes: np.ndarray, coarse: np.ndarray
    ) -> tuple[np.ndarray, np.ndarray] | None:
        """IVF search of ``points`` among themselves, routed by the index's own centroids
        (``probes``/``coarse``: their probed lists from :meth:`search_chunk`, the first one each
        point's own): merged with :meth:`search_chunk` over the indexed points, it is the search
        of an index holding both (each probed list scanned whole), without adding them first.
        ``None`` when the points vary in a dimension left out of the index (it must be retrained)."""
        if not self.holds(points):
            return None
        own = faiss.IndexIVFFlat(self._quantizer, self.index.d, self.index.nlist)
        own.nprobe = probes.shape[1]
        stats = faiss.cvar.indexIVF_stats
        points = self._reduce(points)
        ids = np.arange(first_id, first_id + len(points), dtype=np.int64)
        assign = np.ascontiguousarray(probes[:, 0], np.int64)  # named: swig_ptr keeps no reference
        with faiss_threads():
            own.add_core(len(points), faiss.swig_ptr(points), faiss.swig_ptr(ids), faiss.swig_ptr(assign))
            stats.reset()
            found = own.search_preassigned(points, k, probes, coarse)
        # scanned as part of the union: crowded lists among the new points count too
        self._scanned += stats.ndis
        self._expected += len(points) * own.nprobe * len(points) / own.nlist
        return found

    def end_chunks(self) -> None:
        """Close a chunked search: its scan ratio decides an early retraining at the next sync."""
        self.scan_ratio = self._scanned / max(self._expected, 1.0)
        self._scanned = self._expected = 0.0

    def search(self, queries: np.ndarray, points: np.ndarray, k: int) -> np.ndarray:
        """Distances to the ``k`` nearest live points (exact or IVF)."""
        if self.index is None:
            return knn_distances(queries, points, k)
        stats = faiss.cvar.indexIVF_stats
        stats.reset()
        queries = np.ascontiguousarray(queries, np.float32)
        with faiss_threads():
            _, ids = self.index.search(self._reduce(queries), RERANK * k)
        d2, ids = self._rerank(queries, ids, k)
        expected = len(queries) * self.index.nprobe * self.index.ntotal / self.index.nlist
        self.scan_ratio = stats.ndis / max(expected, 1.0)
        short = (ids < 0).any(1)  # probed lists held fewer than k points: answer those exactly
        if short.any():
            d2[short] = knn_distances(queries[short], points, k) ** 2
        return np.sqrt(np.maximum(d2, 0.0))
