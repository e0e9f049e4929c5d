"""Settings of the intrinsic regularisers."""

from __future__ import annotations

from dataclasses import dataclass

from ..settings import setting

METHODS: tuple[str, ...] = ("sa-rl", "sc", "pc", "r", "d")
SCORED_STATES: tuple[str, ...] = ("current", "next")
"""Choices of ``BonusConfig.scored_state``."""


@dataclass
class BonusConfig:
    """Settings of the intrinsic regularisers."""

    k: int = setting(10, methods=("sc", "pc"))
    """Neighbours of the kNN particle estimator."""
    sc_recent: int = setting(10_000, methods=("sc",))
    """SC: FIFO of the most recent states, the current batch included (the authors' cache of 10^4)."""
    pc_capacity: int = setting(1_000_000, methods=("pc",))
    """PC: history cap (reference choices 1e4 … 3e6)."""
    xi: float = setting(0.5, methods=("sc", "pc"))
    """Games: weight of the victim's state in SC/PC (ξ; 0 = adversary only)."""
    pc_background: bool = setting(True, role="timing", methods=("pc",))
    """PC: search each batch's states against the history in a background thread while they are
    collected, and update the index during the PPO update (same bonuses; faster)."""
    scored_state: str = setting("current", methods=("sc", "pc"))
    """SC/PC: which state of a transition the kNN estimator scores and stores: ``current``, s_t, where
    the adversary acted, normalised as the policy saw it (the authors' code; terminal states are
    never scored), or ``next``, s_{t+1} (terminal states included; this project's rule before
    docs/imap-as-implemented.md)."""
    pc_lists: str = setting("float32", role="timing", methods=("pc",))
    """PC: how the history's IVF index stores its points, float32 or float16 (half the memory; the
    neighbours are re-scored in float32, so the bonuses are the same; which is faster depends on
    the CPU: docs/performance.md)."""

    def validate(self) -> None:
        from ...errors import check_field_types, check_range

        check_range("--k", self.k, 1, integer=True)
        check_range("--sc-recent", self.sc_recent, 1, integer=True)
        check_range("--pc-capacity", self.pc_capacity, 1, integer=True)
        check_range("--xi", self.xi, 0, 1)
        check_field_types(self)
