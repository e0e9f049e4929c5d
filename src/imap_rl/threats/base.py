"""What every threat model gives the trainer: a vectorised environment seen by the adversary.

The trainer only knows :class:`ThreatEnv`; the observation and action perturbations
(single agent) and the adversarial opponent (two-player games) all implement it, so one
PPO trainer and one evaluation loop serve every threat model.
"""
from __future__ import annotations

from dataclasses import dataclass, field
from typing import Protocol

import numpy as np


@dataclass
class EpisodeRecord:
    """One finished episode, from the victim's point of view."""

    victim_return: float
    """Sum of the victim's own environment reward (monitoring only; the adversary never sees it)."""
    length: int
    adversary_return: float
    """Sum of the adversary's extrinsic reward."""
    success: bool | None = None
    """Victim success where the task defines it (adversary wins = not success in games)."""


@dataclass
class StepBatch:
    obs: np.ndarray
    """(n, obs_dim) adversary observations to act on next (after auto-reset where done)."""
    next_obs: np.ndarray
    """(n, obs_dim) true next observations s_{t+1}, before any reset (bonuses, bootstrapping)."""
    victim_next_obs: np.ndarray
    """(n, victim_obs_dim) the victim's own view of s_{t+1} (risk bonus, multi-agent bonuses)."""
    victim_start_obs: np.ndarray
    """(n, victim_obs_dim) the victim's view of the first state of the episode this step belongs to."""
    reward: np.ndarray
    """(n,) adversary extrinsic reward (black-box surrogate unless white-box was asked for)."""
    terminated: np.ndarray
    truncated: np.ndarray
    episodes: list[EpisodeRecord] = field(default_factory=list)


class ThreatEnv(Protocol):
    num_envs: int
    obs_dim: int
    act_dim: int
    victim_obs_dim: int

    def reset(self, seed: int) -> np.ndarray:
        """Start all environments; env j is seeded with ``seed + j``. Returns adversary observations."""

    def step(self, actions: np.ndarray) -> StepBatch:
        """Apply adversary actions in [-1, 1]^act_dim; finished episodes restart automatically."""

    def close(self) -> None: ...
