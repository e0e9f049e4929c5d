"""The four adversarial intrinsic regularisers of IMAP, as per-transition bonuses.

:class:`IntrinsicBonus` turns one collected batch into intrinsic rewards for the chosen
method; ``sa-rl`` (and ``ap-marl`` in games) have none. In games the coverage bonuses mix
the adversary's and the victim's states: ``(1-ξ)·b(adversary) + ξ·b(victim)``.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import torch

from .coverage import PolicyCoverage, StateCoverage
from .divergence import Divergence
from .knn import knn_distances, particle_bonus
from .risk import risk_bonus

METHODS: tuple[str, ...] = ("sa-rl", "sc", "pc", "r", "d")
SCORED_STATES: tuple[str, ...] = ("current", "next")
"""Choices of ``BonusConfig.scored_state``."""


@dataclass
class BonusConfig:
    """Settings of the intrinsic regularisers."""

    k: int = 10
    """Neighbours of the kNN particle estimator."""
    sc_recent: int = 10_000
    """SC: FIFO of the most recent states, the current batch included (the authors' cache of 10^4)."""
    pc_capacity: int = 1_000_000
    """PC: history cap (reference choices 1e4 … 3e6)."""
    xi: float = 0.5
    """Games: weight of the victim's state in SC/PC (ξ; 0 = adversary only)."""
    pc_background: bool = True
    """PC: search each batch's states against the history in a background thread while they are
    collected, and update the index during the PPO update (same bonuses; faster)."""
    scored_state: str = "current"
    """SC/PC: which state of a transition the kNN estimator scores and stores: ``current``, s_t, where
    the adversary acted, normalised as the policy saw it (the authors' code; terminal states are
    never scored), or ``next``, s_{t+1} (terminal states included; this project's rule before
    docs/imap-as-implemented.md)."""
    pc_lists: str = "float32"
    """PC: how the history's IVF index stores its points, float32 or float16 (half the memory; the
    neighbours are re-scored in float32, so the bonuses are the same; which is faster depends on
    the CPU: docs/performance.md)."""


    def validate(self) -> None:
        from ..errors import check_field_types, check_range

        check_range("--k", self.k, 1, integer=True)
        check_range("--sc-recent", self.sc_recent, 1, integer=True)
        check_range("--pc-capacity", self.pc_capacity, 1, integer=True)
        check_range("--xi", self.xi, 0, 1)
        check_field_types(self)


@dataclass
class BonusBatch:
    """The inputs a bonus may read, flattened over (T·n) transitions, normalised observations."""

    obs: torch.Tensor  # s_t of the adversary (where it acted)
    states: np.ndarray | None  # the adversary's states SC/PC score (BonusConfig.scored_state; None when PC was fed)
    victim_states: np.ndarray | None  # the victim's view of the same states (games' SC/PC)
    victim_next: np.ndarray | None  # victim's view of s_{t+1} (R)
    victim_start: np.ndarray  # victim's view of its episode's first state
    mean: torch.Tensor | None  # behaviour policy at s_t (computed only for D)
    log_std: torch.Tensor | None


class IntrinsicBonus:
    """The bonus of one method; ``divergence`` is exposed for the trainer's minibatch hook."""

    def __init__(self, method: str, obs_dim: int, victim_obs_dim: int, act_dim: int, cfg: BonusConfig, *,
                 multi_agent: bool, hidden: tuple[int, ...], lr: float, max_grad_norm: float):
        if method not in METHODS + ("ap-marl",):
            raise ValueError(f"unknown method {method!r}")
        self.method, self.cfg = method, cfg
        self.xi = cfg.xi if multi_agent else 0.0
        self.coverage: list[tuple[float, str, StateCoverage | PolicyCoverage]] = []
        if method in ("sc", "pc"):
            make = (lambda d: StateCoverage(d, cfg.k, cfg.sc_recent)) if method == "sc" else \
                (lambda d: PolicyCoverage(d, cfg.k, cfg.pc_capacity, lists=cfg.pc_lists))
            if self.xi < 1:
                self.coverage.append((1 - self.xi, "adversary", make(obs_dim)))
            if self.xi > 0:
                self.coverage.append((self.xi, "victim", make(victim_obs_dim)))
        self.divergence = Divergence(obs_dim, act_dim, hidden, lr, max_grad_norm) if method == "d" else None
        self._streaming = False

    @property
    def active(self) -> bool:
        return self.method not in ("sa-rl", "ap-marl")

    # PC streaming (the trainer feeds each step's states while it collects; see coverage.py)
    @property
    def streams(self) -> bool:
        """Whether this batch's PC states should be fed while collecting (large histories only)."""
        return self.method == "pc" and self.cfg.pc_background and \
            all(est.worth_streaming for _, _, est in self.coverage)  # type: ignore[union-attr]

    def begin(self, n: int) -> None:
        for _, _, est in self.coverage:
            est.begin(n)  # type: ignore[union-attr]
        self._streaming = True

    def feed(self, states: np.ndarray, victim_states: np.ndarray | None) -> None:
        for _, source, est in self.coverage:
            est.feed(states if source == "adversary" else victim_states)  # type: ignore[union-attr]

    @property
    def feeds_victim(self) -> bool:
        return any(source == "victim" for _, source, _ in self.coverage)

    def __call__(self, b: BonusBatch) -> np.ndarray:
        """The bonuses of a batch; after :meth:`begin` and :meth:`feed` (PC), of the fed states
        (``b``'s coverage inputs are then not read)."""
        if self._streaming:
            self._streaming = False
            out = None
            for w, _, est in self.coverage:
                part = est.finish()  # type: ignore[union-attr]
                out = w * part.astype(np.float64) if out is None else out + w * part
            return out
        n = len(b.obs)
        if self.method in ("sc", "pc"):
            out = np.zeros(n)
            for w, source, est in self.coverage:
                out += w * est(b.states if source == "adversary" else b.victim_states)
            return out
        if self.method == "r":
            return risk_bonus(b.victim_next, b.victim_start)
        if self.divergence is not None:
            return self.divergence.bonus(b.obs, b.mean, b.log_std).astype(np.float64)
        return np.zeros(n)

    def state_dict(self) -> dict[str, object]:
        d: dict[str, object] = {f"coverage.{i}": est.state_dict() for i, (_, _, est) in enumerate(self.coverage)}
        if self.divergence is not None:
            d["divergence"] = self.divergence.state_dict()
        return d

    def load_state_dict(self, d: dict[str, object]) -> None:
        for i, (_, _, est) in enumerate(self.coverage):
            est.load_state_dict(d[f"coverage.{i}"])  # type: ignore[arg-type]
        if self.divergence is not None:
            self.divergence.load_state_dict(d["divergence"])  # type: ignore[arg-type]


__all__ = ["METHODS", "SCORED_STATES", "BonusBatch", "BonusConfig", "Divergence", "IntrinsicBonus", "PolicyCoverage",
           "StateCoverage", "knn_distances", "particle_bonus", "risk_bonus"]
