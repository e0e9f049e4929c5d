"""The batch Algorithm 1 collects: T steps from each of n environments."""

from __future__ import annotations

from dataclasses import dataclass, fields

import numpy as np

from ..envs.threats import EpisodeRecord


@dataclass
class Rollout:
    """One batch of T steps from each of n environments (arrays shaped (T, n, ...))."""

    obs: np.ndarray
    """s_t as the policy saw it (normalised with the statistics of that step)."""
    act: np.ndarray
    """The adversary's sampled actions (before clipping to [-1, 1])."""
    logp: np.ndarray
    """Their log-probabilities under the behaviour policy."""
    r: np.ndarray
    """Extrinsic reward."""
    term: np.ndarray
    trunc: np.ndarray
    next: np.ndarray
    """s_{t+1}, raw (the true next state, also where the episode ended)."""
    vnext: np.ndarray
    """The victim's view of s_{t+1}, raw."""
    vstart: np.ndarray
    """The victim's view of the first state of the step's episode, raw (the risk bonus)."""
    vnow: np.ndarray
    """The victim's view of s_t, raw."""
    episodes: list[EpisodeRecord]
    """The episodes that ended in the batch."""

    @property
    def done(self) -> np.ndarray:
        return self.term | self.trunc

    def flat(self, name: str) -> np.ndarray:
        """Array ``name`` flattened over the batch's T·n transitions: shape (T·n, ...)."""
        a = getattr(self, name)
        return a.reshape(a.shape[0] * a.shape[1], -1)


#: The per-step arrays of a Rollout (what collection stacks).
STEP_ARRAYS: tuple[str, ...] = tuple(f.name for f in fields(Rollout) if f.name != "episodes")
