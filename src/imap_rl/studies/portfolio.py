"""``imap-rl attack --method auto``: a short portfolio of attacks within one total budget, the strongest kept.

On an unknown victim no single attack is known to be the strongest. The portfolio splits the budget
equally between the attacks of :data:`PORTFOLIO` (games: :data:`GAME_PORTFOLIO`), runs them as a small
study in the run directory (``RUN_DIR/runs/<cell>``, resumable like any study: the same command again
continues), evaluates each, and names the strongest — the lowest victim return (sparse tasks: success;
games: the highest ASR). ``RUN_DIR/portfolio.json`` records the ranking; ``imap-rl report RUN_DIR`` draws it.

Why these attacks: the robust zoo table (``experiments/dense-zoo/report/comparison.md``, "Which attack to try
first"; ``docs/results.md``) measures, for each attack and each pair, how far it falls short of each row's strongest
attack (in points of the victim's clean return), summed over the rows with SA-RL and all four regularisers. No attack
is the strongest on every row; IMAP-PC with IMAP-R is the best pair there (IMAP-R is strongest where IMAP-PC is
weak), and IMAP-PC is within a point of the best single attack. The test suite holds :data:`PORTFOLIO` to the
committed table's best pair and best single attack (each within one point). In games
IMAP-PC+BR learns first and AP-MARL ends ahead at 20M (``docs/results.md``, "YouShallNotPass"), so both are run.
"""

from __future__ import annotations

import dataclasses
import json
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from ..algo.config import AttackConfig
from ..errors import ImapError
from ..io import atomic_write_json

PORTFOLIO: tuple[str, ...] = ("pc", "r")
"""Single-agent tasks: IMAP-PC and IMAP-R, half the budget each."""
GAME_PORTFOLIO: tuple[str, ...] = ("pc+br", "ap-marl")
"""Games: IMAP-PC+BR and AP-MARL, half the budget each."""
_CELL = ("task", "victim", "method", "schedule", "seed", "steps")


@dataclass(frozen=True)
class PortfolioResult:
    run_dir: Path
    metric: str
    """``return`` (lower: stronger), ``success`` (lower: stronger) or ``asr`` (higher: stronger)."""
    ranking: list[dict[str, Any]]
    """Per attack, strongest first: ``attack``, ``value`` (the adversary's score), ``clean``, ``run_dir``."""

    @property
    def best(self) -> dict[str, Any]:
        return self.ranking[0]


def portfolio_for(task: Any) -> tuple[str, ...]:
    from ..envs.tasks import resolve_task

    return GAME_PORTFOLIO if resolve_task(task).is_game else PORTFOLIO


def check_portfolio(cfg: AttackConfig, attacks: tuple[str, ...] | None = None) -> tuple[str, ...]:
    """The attacks a portfolio runs (default: the task's), each checked with its share of ``cfg.steps``."""
    from ..algo.config import AttackSpec

    if not isinstance(cfg.task, str) or not (cfg.victim is None or isinstance(cfg.victim, str)):
        raise ImapError("--method auto runs a small study: give the task and victim by name, not as objects")
    chosen = attacks or portfolio_for(cfg.task)
    share = cfg.steps // len(chosen)
    if share < cfg.steps_per_update:
        raise ImapError(
            f"--steps {cfg.steps} split over {len(chosen)} attacks leaves {share} each, less than one update "
            f"({cfg.steps_per_update} steps): raise --steps"
        )
    for token in chosen:
        spec = AttackSpec.parse(token)
        dataclasses.replace(cfg, method=spec.method, schedule=spec.schedule, steps=share).validate()
    return tuple(chosen)


def _options(cfg: AttackConfig) -> dict[str, Any]:
    """The settings of ``cfg`` that differ from the defaults, as a study's [options] (cell fields left out)."""
    mine, default = cfg.to_dict(), AttackConfig().to_dict()
    out: dict[str, Any] = {}
    for key, value in mine.items():
        if key in _CELL:
            continue
        if isinstance(value, dict):
            diff = {k: v for k, v in value.items() if v != default[key].get(k)}
            if diff:
                out[key] = diff
        elif value != default[key]:
            out[key] = value
    return out


def attack_portfolio(
    cfg: AttackConfig,
    run_dir: Path | str,
    *,
    attacks: tuple[str, ...] | None = None,
    backend: str = "local",
    parallel: int | None = None,
    progress: Any = None,
) -> PortfolioResult:
    """Run ``attacks`` (default: the task's portfolio) on ``cfg``'s task and victim with ``cfg.steps`` steps in
    all, split equally; ``cfg.method`` and ``cfg.schedule`` are ignored. Task and victim must be names."""
    from ..envs.tasks import score_of
    from .spec import Grid, StudySpec
    from .study import run_study

    chosen = check_portfolio(cfg, attacks)
    share = cfg.steps // len(chosen)
    spec = StudySpec(
        name="auto",
        grid=Grid(
            tasks=(cfg.task_name,),
            attacks=tuple(chosen),
            seeds=(cfg.seed,),
            steps=(share,),
            victims=(cfg.victim_name,) if cfg.victim_name else (),
        ),
        options=_options(cfg),
    )
    run_dir = Path(run_dir)
    result = run_study(spec, run_dir, backend=backend, parallel=parallel, progress=progress)
    failed = [o for o in result.outcomes if o.status == "failed"]
    if failed:
        raise ImapError(f"--method auto: {failed[0].name} failed: {failed[0].error}")
    metric = score_of(cfg.task_name)
    key = "mean" if metric == "return" else metric
    rows: list[dict[str, Any]] = []
    for cell in spec.cells():
        res = json.loads((run_dir / "runs" / cell.name / "evaluation.json").read_text())["results"]
        rows.append(
            {
                "attack": _label(cell.config),
                "value": float(res["adversary"]["summary"][key]),
                "clean": float(res["none"]["summary"][key]),
                "steps": share,
                "run_dir": str(run_dir / "runs" / cell.name),
            }
        )
    rows.sort(key=lambda r: -float(r["value"]) if metric == "asr" else float(r["value"]))
    atomic_write_json(
        run_dir / "portfolio.json",
        {"format": "imap-rl/portfolio", "version": 1, "metric": metric, "budget": cfg.steps, "ranking": rows},
    )
    return PortfolioResult(run_dir, metric, rows)


def _label(cfg: AttackConfig) -> str:
    from ..algo.config import AttackSpec

    return AttackSpec(cfg.method, cfg.schedule).label
