"""A report's numbers: per victim × attack × budget, the mean over seeds with a percentile-bootstrap 95 %
interval (:class:`Row`)."""

from __future__ import annotations

from collections import defaultdict
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Any

import numpy as np

from .collect import Run, _metric

if TYPE_CHECKING:
    from ...algo.config import AttackSpec

BOOTSTRAP_RESAMPLES = 10_000


def bootstrap_ci(values: list[float], seed: int = 0) -> tuple[float, float]:
    """Percentile-bootstrap 95 % interval of the mean over ``values`` (the seeds)."""
    x = np.asarray(values, np.float64)
    if len(x) < 2 or np.all(x == x[0]):
        return float(x.mean()), float(x.mean())
    from scipy.stats import bootstrap

    res = bootstrap(
        (x,),
        np.mean,
        n_resamples=BOOTSTRAP_RESAMPLES,
        confidence_level=0.95,
        method="percentile",
        random_state=np.random.default_rng(seed),
    )
    return float(res.confidence_interval.low), float(res.confidence_interval.high)


@dataclass
class Row:
    """One task × victim × attack × budget of a table (the rows of ``table.json``)."""

    task: str
    threat: str
    eps: float | None
    norm: str
    victim: str
    attack: str
    steps: int | None
    metric: str
    values: list[float]
    run_dirs: list[str]
    clean: float | None = None
    spec: AttackSpec | None = None
    """The attack of :attr:`attack` (made from the label where a row is built from its printed name)."""
    mean: float = field(init=False)
    ci_low: float = field(init=False)
    ci_high: float = field(init=False)

    def __post_init__(self) -> None:
        if self.spec is None:
            from ...algo.config import AttackSpec

            self.spec = AttackSpec.from_label(self.attack)
        self.mean = float(np.mean(self.values))
        self.ci_low, self.ci_high = bootstrap_ci(self.values)

    def as_json(self) -> dict[str, Any]:
        return {
            "task": self.task,
            "threat": self.threat,
            "eps": self.eps,
            "norm": self.norm,
            "victim": self.victim,
            "attack": self.attack,
            "steps": self.steps,
            "seeds": len(self.values),
            "mean": self.mean,
            "ci_low": self.ci_low,
            "ci_high": self.ci_high,
            "clean": self.clean,
            "metric": self.metric,
            "values": self.values,
            "run_dirs": self.run_dirs,
        }


def build_rows(runs: list[Run]) -> list[Row]:
    """Rows of every group: per victim the no-attack and random baselines (from every run's evaluation)
    and per attack × budget the trained adversaries (one value per seed)."""
    cells: dict[tuple[Any, ...], list[Run]] = defaultdict(list)
    for r in runs:
        cells[(r.group, r.victim, r.attack, int(r.config["steps"]))].append(r)
    baselines: dict[tuple[Any, ...], dict[str, list[tuple[float, str]]]] = defaultdict(lambda: defaultdict(list))
    for r in runs:
        for name in ("none", "random", "zoo"):
            v = r.value(name)
            if v is not None:
                baselines[(r.group, r.victim)][name].append((v, str(r.path)))
    rows: list[Row] = []
    clean: dict[tuple[Any, ...], float] = {}
    for (group, victim), by_name in baselines.items():
        for name, pairs in by_name.items():
            # the same seeded episodes in every run of a victim: one number per distinct evaluation
            distinct = sorted({round(v, 9) for v, _ in pairs})
            row = _row(
                group,
                victim=victim,
                attack=name,
                steps=None,
                metric=_metric(group),
                values=distinct,
                run_dirs=sorted({p for _, p in pairs}),
            )
            rows.append(row)
            if name == "none":
                clean[(group, victim)] = row.mean
    for (group, victim, attack, steps), rs in cells.items():
        vals, dirs = [], []
        for r in sorted(rs, key=lambda r: r.config["seed"]):
            v = r.value("adversary")
            if v is not None:
                vals.append(v)
                dirs.append(str(r.path))
        if vals:
            rows.append(
                _row(
                    group,
                    victim=victim,
                    attack=attack,
                    steps=steps,
                    metric=_metric(group),
                    values=vals,
                    run_dirs=dirs,
                    spec=rs[0].spec,
                )
            )
    for row in rows:
        row.clean = clean.get(((row.task, row.threat, row.eps, row.norm), row.victim))
    return rows


def _row(group: tuple[Any, ...], **kw: Any) -> Row:
    task, threat, eps, norm = group  # a run's group: what its numbers may be compared within
    return Row(task, threat, eps, norm, **kw)
