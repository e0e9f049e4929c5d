"""State-coverage (SC) and policy-coverage (PC) bonuses: kNN particle entropy over a reference set.

* SC: Y = the current batch plus a small FIFO of the most recent states (10,000).
* PC: Y = every state seen so far (the current batch included), a FIFO capped at
  ``capacity`` (reference up to 3·10^6).

Points are the adversary's normalised observations, stored as normalised when inserted.
"""
from __future__ import annotations

import numpy as np
import torch

from .buffer import StateBuffer
from .knn import EXACT_BELOW, NPROBE, GrowingIndex, bonus_from_distances, particle_bonus


class StateCoverage:
    """SC: entropy of the current state distribution (batch + recent FIFO)."""

    def __init__(self, dim: int, k: int = 10, recent: int = 10_000):
        self.k = k
        self.recent = StateBuffer(recent, dim)

    def __call__(self, points: np.ndarray) -> np.ndarray:
        reference = np.concatenate([points, self.recent.view()]) if self.recent.size else points
        bonus = particle_bonus(points, reference, self.k)
        self.recent.add(points)
        return bonus

    def state_dict(self) -> dict[str, torch.Tensor]:
        return self.recent.state_dict()

    def load_state_dict(self, d: dict[str, torch.Tensor]) -> None:
        self.recent.load_state_dict(d)


class PolicyCoverage:
    """PC: entropy of the policy cover, i.e. of all past states (capped FIFO history)."""

    def __init__(self, dim: int, k: int = 10, capacity: int = 1_000_000, *, exact_below: int = EXACT_BELOW,
                 nprobe: int = NPROBE, seed: int = 0):
        self.k = k
        self.history = StateBuffer(capacity, dim)
        self.index = GrowingIndex(dim, exact_below=exact_below, nprobe=nprobe, seed=seed, k=k + 1)

    def __call__(self, points: np.ndarray) -> np.ndarray:
        self.history.add(points)  # Algorithm 1: B = B ∪ D, then the bonus
        self.index.sync(self.history, points)
        return bonus_from_distances(self.index.search(points, self.history.view(), self.k + 1))

    def state_dict(self) -> dict[str, torch.Tensor]:
        return self.history.state_dict()

    def load_state_dict(self, d: dict[str, torch.Tensor]) -> None:
        self.history.load_state_dict(d)
        self.index = GrowingIndex(self.index.dim, exact_below=self.index.exact_below, nprobe=self.index.max_nprobe,
                                  seed=self.index.seed, k=self.index.k)
        self.index.sync(self.history, self.history.view()[:0])
