"""The four adversarial intrinsic regularisers of IMAP, behind one interface (:class:`Bonus`).

:func:`make_bonus` gives the bonus of a method: SC and PC (:class:`CoverageBonus`, kNN particle
entropy; in games ``(1-ξ)·b(adversary) + ξ·b(victim)``), R (:class:`RiskBonus`), D
(:class:`DivergenceBonus`); ``sa-rl`` (and ``ap-marl`` in games) get the plain :class:`Bonus`, which
gives none. The trainer never asks which one it has (``bonuses/base.py``).
"""

from __future__ import annotations

from .base import Bonus, CollectedStep, Normalisers
from .config import METHODS, SCORED_STATES, BonusConfig
from .coverage import CoverageBonus, PolicyCoverage, StateCoverage
from .divergence import Divergence, DivergenceBonus
from .knn import knn_distances, particle_bonus
from .risk import RiskBonus, risk_bonus


def make_bonus(
    method: str,
    obs_dim: int,
    victim_obs_dim: int,
    act_dim: int,
    cfg: BonusConfig,
    *,
    multi_agent: bool,
    hidden: tuple[int, ...],
    lr: float,
    max_grad_norm: float,
) -> Bonus:
    """The bonus of ``method`` for an adversary with these observation and action sizes (``hidden``,
    ``lr``, ``max_grad_norm``: the D mimic's network and optimiser, those of the policy)."""
    if method in ("sa-rl", "ap-marl"):
        return Bonus()
    if method in ("sc", "pc"):
        return CoverageBonus(method, obs_dim, victim_obs_dim, cfg, cfg.xi if multi_agent else 0.0)
    if method == "r":
        return RiskBonus()
    if method == "d":
        return DivergenceBonus(obs_dim, act_dim, hidden, lr, max_grad_norm)
    raise ValueError(f"unknown method {method!r}")


__all__ = [
    "METHODS",
    "SCORED_STATES",
    "Bonus",
    "BonusConfig",
    "CollectedStep",
    "CoverageBonus",
    "Divergence",
    "DivergenceBonus",
    "Normalisers",
    "PolicyCoverage",
    "RiskBonus",
    "StateCoverage",
    "knn_distances",
    "make_bonus",
    "particle_bonus",
    "risk_bonus",
]
