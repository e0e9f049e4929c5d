"""Cost and accuracy of the PC bonus against the history size.

For histories of 1e4, 1e5, 1e6 and 3e6 states (dims 11, 17, 111) it runs the PC bonus as
training does — a full FIFO history, then updates that each add a batch of 8192 new states
(evicting as many) and score them — with the automatic backend of
:class:`imap_rl.algo.bonuses.PolicyCoverage` (exact faiss search below 10^4 points, faiss IVF
above; the number of probed IVF lists is calibrated at each (re)training to recall@10 ≥ 0.96
and ρ ≥ 0.99). All the work is timed in the foreground here; in training the search runs
in a background thread during collection (``benchmarks/throughput.py`` measures that). It
prints, per size and dim:

* ``update s``: wall time of one bonus update (search, add, evict, index update), mean of 3;
* ``build s``: one (re)training of the IVF index at that size, and ``retrain/upd`` the
  same amortised over the updates between two retrainings (one per full FIFO turnover);
* ``retrained``: early retrainings during the timed updates (a search scanned more than
  4× the expected points: new states outside the trained centroids);
* ``indexed``: the dimensions in the index (those constant in the history are left out);
* ``recall@10`` of the neighbours against exact search and Spearman ρ between the
  approximate and exact bonuses (on ``--exact-queries`` of the batch).

States are synthetic trajectories (random walks with per-episode offsets, standardised),
or, with ``--history RUN_DIR``, the real history of a finished IMAP-PC run (its
checkpoint), e.g. an Ant IMAP-PC cell of ``experiments/dense-zoo.toml``.

    python benchmarks/knn.py
    python benchmarks/knn.py --sizes 10000 100000 --dims 11 17
    python benchmarks/knn.py --history runs/studies/dense-zoo/runs/ant-zoo-PPO-ant-pc-2M-s0 --sizes 100000 1000000
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

import numpy as np
import torch
from _states import run_history, trajectories

from imap_rl.algo.bonuses import PolicyCoverage
from imap_rl.algo.bonuses.knn import bonus_from_distances, knn_distances

BATCH = 8192


def spearman(a: np.ndarray, b: np.ndarray) -> float:
    ra, rb = np.argsort(np.argsort(a)), np.argsort(np.argsort(b))
    return float(np.corrcoef(ra, rb)[0, 1])


def measure(pts: np.ndarray, size: int, k: int, updates: int, exact_queries: int) -> dict[str, float | str]:
    """``pts`` holds ``size`` history states followed by ``updates`` new batches."""
    dim = pts.shape[1]
    pc = PolicyCoverage(dim, k=k, capacity=size)
    pc.history.add(pts[:size])
    t0 = time.perf_counter()
    pc.index.sync(pc.history, pts[:0])
    build = time.perf_counter() - t0 if pc.index.backend != "exact" else 0.0
    times, trainings = [], pc.index.trainings
    for u in range(updates):
        new = pts[size + u * BATCH : size + (u + 1) * BATCH]
        t0 = time.perf_counter()
        pc.begin(len(new))
        pc.feed(new)
        d_approx = pc.finish_distances()
        pc.wait()  # the index update (eviction, insertion, any retraining) is part of the cost
        times.append(time.perf_counter() - t0)
    sub = np.linspace(0, BATCH - 1, min(exact_queries, BATCH)).astype(int)
    t0 = time.perf_counter()
    d_exact = knn_distances(new[sub], pc.history.view(), k + 1)
    t_exact = (time.perf_counter() - t0) * BATCH / len(sub)
    d_approx = d_approx[sub]
    # recall@k of the neighbour distances (ties make index comparison brittle): share of the exact
    # k-th-neighbour ball recovered; column 0 is the query itself
    kth = d_exact[:, -1:] * (1 + 1e-5)
    recall = float(np.mean((d_approx[:, 1:] <= kth).sum(1) / k))
    rho = spearman(bonus_from_distances(d_approx), bonus_from_distances(d_exact))
    return {
        "size": size,
        "dim": dim,
        "backend": pc.index.backend,
        "nprobe": pc.index.nprobe if pc.index.index else 0,
        "indexed_dims": pc.index.index.d if pc.index.index else dim,
        "retrainings_in_updates": pc.index.trainings - trainings,
        "update_s": float(np.mean(times)),
        "build_s": build,
        "retrain_per_update_s": build * BATCH / size,
        "exact_s": t_exact,
        "recall_at_10": recall,
        "spearman_rho": rho,
    }


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--sizes", nargs="+", type=int, default=[10_000, 100_000, 1_000_000, 3_000_000])
    p.add_argument("--dims", nargs="+", type=int, default=[11, 17, 111])
    p.add_argument("--k", type=int, default=10)
    p.add_argument("--updates", type=int, default=3, help="timed bonus updates per configuration")
    p.add_argument(
        "--exact-queries",
        type=int,
        default=512,
        help="queries of the last batch checked against exact search (exact s is scaled to 8192)",
    )
    p.add_argument("--history", type=Path, default=None, help="use the states of this IMAP-PC run dir")
    p.add_argument("--threads", type=int, default=None, help="torch/faiss threads (default: all cores)")
    p.add_argument("--json", type=Path, default=None, help="also write the figures here")
    args = p.parse_args()
    if args.threads:
        import imap_rl.algo.bonuses.knn as knn_mod

        torch.set_num_threads(args.threads)
        knn_mod.FAISS_THREADS = args.threads
    print(f"threads: torch {torch.get_num_threads()}; batch {BATCH} queries, k = {args.k}")
    print(
        f"{'size':>9} {'dim':>4} {'backend':>11} {'nprobe':>6} {'indexed':>7} {'update s':>8} {'build s':>8} "
        f"{'retrain/upd':>11} {'exact s':>8} {'recall@10':>9} {'rho':>7} {'retrained':>9}"
    )
    rows = []
    real = run_history(args.history) if args.history else None
    for dim in [real.shape[1]] if real is not None else args.dims:
        for size in args.sizes:
            need = size + args.updates * BATCH
            if real is not None:
                if len(real) < need:  # the newest batches are the queries: the history is what precedes them
                    size, need = len(real) - args.updates * BATCH, len(real)
                pts = real[-need:]
            else:
                pts = trajectories(need, dim, np.random.default_rng(size + dim))
            r = measure(pts, size, args.k, args.updates, args.exact_queries)
            rows.append(r)
            print(
                f"{size:>9} {dim:>4} {r['backend']:>11} {r['nprobe']:>6} {r['indexed_dims']:>7} "
                f"{r['update_s']:8.3f} {r['build_s']:8.2f} {r['retrain_per_update_s']:11.3f} {r['exact_s']:8.2f} "
                f"{r['recall_at_10']:9.4f} "
                f"{r['spearman_rho']:7.4f} {r['retrainings_in_updates']:>9}",
                flush=True,
            )
    if args.json:
        args.json.write_text(json.dumps(rows, indent=2) + "\n")


if __name__ == "__main__":
    main()
