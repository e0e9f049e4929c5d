"""Risk (R) bonus: lure the victim back to where its episode started.

``b = -||Π(s_{t+1}) - s_0||_2`` with Π the victim's view of the state and s_0 the first
victim observation of the episode (paper §IV-B3: s_0 ∈ W, the natural adversarial state).
"""
from __future__ import annotations

import numpy as np


def risk_bonus(victim_next: np.ndarray, victim_start: np.ndarray) -> np.ndarray:
    return -np.linalg.norm(np.asarray(victim_next, np.float64) - victim_start, axis=-1)
