"""Cost and accuracy of the PC bonus's kNN search against the history size (issue 4).

For histories of 1e4, 1e5, 1e6 and 3e6 states (dims 11, 17, 111) and 8192 queries (one
batch, which is itself the newest part of the history, as in training) it reports the
time of one bonus computation with the automatic backend of
:class:`imap_rl.bonuses.PolicyCoverage` (exact below 1e5 points, faiss IVF above), the
index (re)build time, recall@10 against the exact neighbours and the Spearman ρ between
approximate and exact bonuses.

States are synthetic trajectories (random walks with per-episode offsets, standardised),
which have the clustered structure of real visited states.

    python benchmarks/knn.py
    python benchmarks/knn.py --sizes 10000 100000 --dims 11 17
"""
from __future__ import annotations

import argparse
import time

import numpy as np
import torch

from imap_rl.bonuses.buffer import StateBuffer
from imap_rl.bonuses.knn import GrowingIndex, bonus_from_distances, knn_distances

QUERIES = 8192


def trajectories(n: int, dim: int, rng: np.random.Generator, episode: int = 500) -> np.ndarray:
    steps = rng.normal(size=(n, dim)).astype(np.float32) * 0.1
    x = np.cumsum(steps.reshape(-1, episode, dim), axis=1).reshape(n, dim)
    x += np.repeat(rng.normal(size=(n // episode, dim)).astype(np.float32), episode, axis=0)
    return (x - x.mean(0)) / x.std(0)


def spearman(a: np.ndarray, b: np.ndarray) -> float:
    ra, rb = np.argsort(np.argsort(a)), np.argsort(np.argsort(b))
    return float(np.corrcoef(ra, rb)[0, 1])


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--sizes", nargs="+", type=int, default=[10_000, 100_000, 1_000_000, 3_000_000])
    p.add_argument("--dims", nargs="+", type=int, default=[11, 17, 111])
    p.add_argument("--k", type=int, default=10)
    args = p.parse_args()
    torch.set_num_threads(1)
    rng = np.random.default_rng(0)
    print(f"{'size':>9} {'dim':>4} {'backend':>7} {'bonus s':>8} {'build s':>8} {'exact s':>8} {'recall@10':>9} {'rho':>7}")
    for dim in args.dims:
        for size in args.sizes:
            pts = trajectories(size, dim, rng)
            buf = StateBuffer(size, dim)
            buf.add(pts)
            queries = pts[-QUERIES:]
            index = GrowingIndex(dim)
            t0 = time.perf_counter()
            index.sync(buf, queries)
            build = time.perf_counter() - t0
            t0 = time.perf_counter()
            d_approx = index.search(queries, buf.view(), args.k + 1)
            t_bonus = time.perf_counter() - t0
            t0 = time.perf_counter()
            d_exact = knn_distances(queries, buf.view(), args.k + 1)
            t_exact = time.perf_counter() - t0
            # recall@k of the neighbour distances (ties make index comparison brittle): share of the exact
            # k-th-neighbour ball recovered
            kth = d_exact[:, -1:] * (1 + 1e-5)
            recall = float(np.mean((d_approx[:, 1:] <= kth).sum(1) / args.k))
            rho = spearman(bonus_from_distances(d_approx), bonus_from_distances(d_exact))
            print(f"{size:>9} {dim:>4} {index.backend:>7} {t_bonus:8.3f} {build:8.2f} {t_exact:8.2f} {recall:9.4f} {rho:7.4f}",
                  flush=True)


if __name__ == "__main__":
    main()
