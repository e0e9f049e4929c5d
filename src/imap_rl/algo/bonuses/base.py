"""The one interface through which the trainer uses an intrinsic regulariser.

Algorithm 1 calls a :class:`Bonus` at four points, whatever the method:

1. ``start_batch`` before collecting a batch, with the observation normalisers as they stand;
2. ``observe`` after every collected step (PC searches the history while the simulation runs);
3. ``rewards`` once the batch is collected: one intrinsic reward per transition;
4. ``before_update`` / ``after_minibatch`` around the PPO update (D fits its mimic on every
   minibatch the policy is updated on).

``state_dict`` / ``load_state_dict`` hold what a checkpoint needs. :class:`Bonus` itself is the
method without an intrinsic stream (SA-RL, AP-MARL): every call does nothing.
"""

from __future__ import annotations

import copy
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any

import numpy as np
import torch

if TYPE_CHECKING:
    from ..ppo import GaussianPolicy, RunningMeanStd
    from ..rollout import Rollout


@dataclass
class Normalisers:
    """The observation statistics a bonus normalises its states with (live objects: they move as the
    trainer updates them; :meth:`frozen` copies them as they stand)."""

    adversary: RunningMeanStd
    victim: RunningMeanStd
    clip: float

    def adversary_view(self, x: np.ndarray) -> np.ndarray:
        return self.adversary.normalize(x, self.clip)

    def victim_view(self, x: np.ndarray) -> np.ndarray:
        return self.victim.normalize(x, self.clip)

    def frozen(self) -> Normalisers:
        # RunningMeanStd.update rebinds its arrays, so shallow copies keep today's statistics
        return Normalisers(copy.copy(self.adversary), copy.copy(self.victim), self.clip)


@dataclass
class CollectedStep:
    """One step of collection, over the n environments, as a bonus may observe it."""

    obs: np.ndarray
    """s_t as the policy saw it (normalised)."""
    victim_now: np.ndarray
    """The victim's view of s_t, raw."""
    next_obs: np.ndarray
    """s_{t+1}, raw."""
    victim_next: np.ndarray
    """The victim's view of s_{t+1}, raw."""


class Bonus:
    """No intrinsic reward (SA-RL, AP-MARL); the base of every regulariser."""

    active: bool = False
    """Whether the method has an intrinsic stream (its own critic and a τ-weighted advantage)."""

    def start_batch(self, steps: int, update: int, norms: Normalisers) -> None:
        """A batch of ``steps`` transitions is about to be collected for update number ``update``."""

    def observe(self, step: CollectedStep) -> None:
        """One collected step (called T times per batch)."""

    def rewards(self, batch: Rollout, norms: Normalisers, policy: GaussianPolicy) -> np.ndarray:
        """The batch's intrinsic rewards, shape (T·n,) in the batch's flattened order."""
        return np.zeros(batch.r.size)

    def before_update(self, obs: torch.Tensor, policy: GaussianPolicy) -> None:
        """The PPO update on the batch's observations ``obs`` (T·n, obs_dim) is about to start."""

    def after_minibatch(self, idx: torch.Tensor) -> float | None:
        """The policy has just been updated on the minibatch ``idx``; a loss to log, if any."""
        return None

    def state_dict(self) -> dict[str, Any]:
        return {}

    def load_state_dict(self, d: dict[str, Any]) -> None:
        pass
