"""A threat environment whose slots are split across worker processes (training only).

Each worker owns an ordinary threat over its share of the slots (simulation *and* victim
inference); the trainer's process keeps the adversary. One vector step costs one
round trip per worker, so with 32+ environments per worker the IPC is small next to the
simulation, and the second core — idle in a single process — steps half of the
environments. Environment j is reset with ``seed + j`` exactly as in one process.
"""

from __future__ import annotations

import multiprocessing as mp
from collections.abc import Callable
from types import SimpleNamespace
from typing import Any

import numpy as np

from .base import StepBatch

Factory = Callable[[int], Any]  # n_envs -> threat (must be picklable: a functools.partial of a top-level function)


def _worker(conn: Any, factory: Factory, n: int) -> None:
    threat = factory(n)
    conn.send(
        (
            threat.obs_dim,
            threat.act_dim,
            threat.victim_obs_dim,
            threat.task_kind,
            threat.victim.description,
        )
    )
    try:
        while True:
            cmd, arg = conn.recv()
            if cmd == "step":
                conn.send(threat.step(arg))
            elif cmd == "reset":
                conn.send(threat.reset(arg))
            else:
                break
    finally:
        threat.close()
        conn.close()


class ParallelThreat:
    def __init__(self, factory: Factory, n_envs: int, workers: int):
        if not 1 < workers <= n_envs:
            raise ValueError(f"workers must be in [2, n_envs], got {workers}")
        ctx = mp.get_context("spawn")  # never fork a process that holds torch/OpenMP state
        self.sizes = [len(a) for a in np.array_split(np.arange(n_envs), workers)]
        self.offsets = np.cumsum([0, *self.sizes[:-1]])
        self.conns, self.procs = [], []
        for n in self.sizes:
            parent, child = ctx.Pipe()
            proc = ctx.Process(target=_worker, args=(child, factory, n), daemon=True)
            proc.start()
            child.close()
            self.conns.append(parent)
            self.procs.append(proc)
        infos = [c.recv() for c in self.conns]
        self.obs_dim, self.act_dim, self.victim_obs_dim, self.task_kind, desc = infos[0]
        self.victim = SimpleNamespace(description=desc)
        self.num_envs = n_envs

    def reset(self, seed: int) -> np.ndarray:
        for c, off in zip(self.conns, self.offsets):
            c.send(("reset", seed + int(off)))
        return np.concatenate([c.recv() for c in self.conns])

    def step(self, actions: np.ndarray) -> StepBatch:
        for c, off, n in zip(self.conns, self.offsets, self.sizes):
            c.send(("step", actions[off : off + n]))
        parts: list[StepBatch] = [c.recv() for c in self.conns]
        cat = lambda name: np.concatenate([getattr(p, name) for p in parts])  # noqa: E731
        return StepBatch(
            obs=cat("obs"),
            next_obs=cat("next_obs"),
            victim_next_obs=cat("victim_next_obs"),
            victim_start_obs=cat("victim_start_obs"),
            reward=cat("reward"),
            terminated=cat("terminated"),
            truncated=cat("truncated"),
            episodes=[e for p in parts for e in p.episodes],
        )

    def close(self) -> None:
        for c in self.conns:
            try:
                c.send(("close", None))
            except (BrokenPipeError, OSError):
                pass
        for p in self.procs:
            p.join(timeout=10)
            if p.is_alive():
                p.kill()
