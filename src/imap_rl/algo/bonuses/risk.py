"""Risk (R) bonus: lure the victim back to where its episode started.

``b = -||Π(s_{t+1}) - s_0||_2`` with Π the victim's view of the state and s_0 the first
victim observation of the episode (paper §IV-B3: s_0 ∈ W, the natural adversarial state).
"""

from __future__ import annotations

from typing import TYPE_CHECKING, Any

import numpy as np

from .base import Bonus, Normalisers

if TYPE_CHECKING:
    from ..rollout import Rollout


def risk_bonus(victim_next: np.ndarray, victim_start: np.ndarray) -> np.ndarray:
    return -np.linalg.norm(np.asarray(victim_next, np.float64) - victim_start, axis=-1)


class RiskBonus(Bonus):
    """IMAP-R as the trainer's :class:`~.base.Bonus` (the victim's views normalised as the victim's
    observation statistics stand after the batch)."""

    active = True

    def rewards(self, batch: Rollout, norms: Normalisers, policy: Any) -> np.ndarray:
        return risk_bonus(norms.victim_view(batch.flat("vnext")), norms.victim_view(batch.flat("vstart")))
