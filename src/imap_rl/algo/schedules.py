"""Temperature schedules τ_k of the intrinsic stream (docs/design.md, "Temperature schedules").

``const`` τ = 1; ``linear`` τ = 1 - progress; ``exp`` τ = 0.001^progress; and **BR**
(bias reduction, paper §IV-D): a Lagrange multiplier on "this batch's extrinsic return
must beat the target", ``λ ← max(λ - η·(J_k - J_target), 0)``, ``τ = 1 / (1 + λ)``,
``J_target = 1.2·J_{k-1}`` if ``J_{k-1} > 0`` else ``J_{k-1} / 1.2``
(success tasks and games, whose J ≤ 1: capped at 1).

τ_k is set before the k-th update's PPO epochs from that update's own batch, as the
authors' code does: BR's first batch already moves λ (its J_{k-1} is taken to be J_0 itself
on dense tasks, 0 on success tasks), and the time schedules read the progress made before
the update (τ_0 = 1 for all of them).
"""

from __future__ import annotations

from dataclasses import dataclass

SCHEDULES: tuple[str, ...] = ("const", "linear", "exp", "br")


@dataclass
class Schedule:
    kind: str = "const"
    eta: float = 10.0
    """BR step size η (paper: insensitive over 1, 5, 10, 50)."""
    success_task: bool = False
    lam: float = 0.0
    prev_j: float | None = None
    tau: float = 1.0

    def __post_init__(self) -> None:
        if self.kind not in SCHEDULES:
            raise ValueError(f"unknown schedule {self.kind!r}")

    def target(self, j_prev: float) -> float:
        # demand a 20 % improvement; success rates and game outcomes cannot exceed 1
        t = 1.2 * j_prev if j_prev > 0 else j_prev / 1.2
        return min(t, 1.0) if self.success_task else t

    def update(self, progress: float, j: float) -> float:
        """τ of this update, given the progress in [0, 1] before it and its batch's J_k."""
        if self.kind == "const":
            self.tau = 1.0
        elif self.kind == "linear":
            self.tau = max(1.0 - progress, 0.0)
        elif self.kind == "exp":
            self.tau = 0.001**progress
        else:
            prev = self.prev_j if self.prev_j is not None else (0.0 if self.success_task else j)
            self.lam = max(self.lam - self.eta * (j - self.target(prev)), 0.0)
            self.prev_j = j
            self.tau = 1.0 / (1.0 + self.lam)
        return self.tau

    def state_dict(self) -> dict[str, float | None]:
        return {"lam": self.lam, "prev_j": self.prev_j, "tau": self.tau}

    def load_state_dict(self, d: dict[str, float | None]) -> None:
        self.lam, self.prev_j, self.tau = float(d["lam"] or 0.0), d["prev_j"], float(d["tau"] or 1.0)
