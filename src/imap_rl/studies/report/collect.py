"""Reading a report's input: the finished runs under study folders or run directories, checked; what each
group is scored by; the settings that tell variants of one attack apart."""

from __future__ import annotations

import json
import math
from collections.abc import Iterable
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from ...errors import ImapError
from ...rundir import RUN_FORMAT

if TYPE_CHECKING:
    from ...algo.config import AttackSpec


@dataclass
class Run:
    """One finished attack run, as the report reads it."""

    path: Path
    config: dict[str, Any]
    evaluation: dict[str, Any]

    @property
    def group(self) -> tuple[str, str, float | None, str]:
        c = self.config
        game = _is_game(c["task"])
        return (c["task"], "opponent" if game else c["threat"], self.eps, "-" if game else c["norm"])

    @property
    def eps(self) -> float | None:
        e = self.evaluation.get("eps")
        return None if e is None else float(e)

    @property
    def victim(self) -> str:
        """The victim spec; a run of a task's default victim names the spec its evaluation used."""
        used = self.evaluation.get("config", {}).get("victim")
        return self.config.get("victim") or used or f"default ({self.config['task']})"

    variant: str = ""
    """The settings in which this run differs from others of the report (beyond the row and column)."""

    @property
    def spec(self) -> AttackSpec:
        from ...algo.config import AttackSpec

        if "search" in self.evaluation:  # a worst-case search: its winner's settings are the search's to choose
            return AttackSpec("search")
        return AttackSpec(self.config["method"], self.config["schedule"], self.variant)

    @property
    def attack(self) -> str:
        return self.spec.label

    @property
    def metric(self) -> str:
        return _metric(self.group)

    def value(self, name: str) -> float | None:
        r = self.evaluation.get("results", {}).get(name)
        if r is None:
            return None
        s = r["summary"]
        return float(s["mean"] if self.metric == "return" else s[self.metric])


def _is_game(task: str) -> bool:
    from ...envs.tasks import resolve_task

    try:
        return resolve_task(task).is_game
    except ImapError:
        return False


def _score_of(task: str) -> str:
    from ...envs.tasks import score_of

    try:
        return score_of(task)
    except ImapError:  # a run of a task this version does not know
        return "return"


def _check_run(run_path: Path, config: Any, evaluation: Any) -> None:
    """What the report reads of a run is there and of the right kind, or one :class:`ImapError` naming the file."""

    def number(x: Any) -> bool:
        return isinstance(x, int | float) and not isinstance(x, bool) and math.isfinite(x)

    where = run_path / "config.json"
    if not isinstance(config, dict):
        raise ImapError(f'{where}: its "config" is not a table')
    fields = {
        "task": (str, "a string"),
        "method": (str, "a string"),
        "seed": (int, "an integer"),
        "steps": (int, "an integer"),
    }
    for key, (kind, what) in fields.items():
        if not isinstance(config.get(key), kind) or isinstance(config.get(key), bool):
            raise ImapError(f'{where}: "{key}" is missing or not {what}')
    if not isinstance(config.get("schedule"), str | None) or not isinstance(config.get("victim"), str | None):
        raise ImapError(f'{where}: "schedule" and "victim" must be strings or null')
    where = run_path / "evaluation.json"
    if not isinstance(evaluation, dict) or not isinstance(evaluation.get("results"), dict):
        raise ImapError(f'{where} is not an evaluation (no "results" table)')
    if not (evaluation.get("eps") is None or number(evaluation["eps"])) or not isinstance(
        evaluation.get("config", {}), dict
    ):
        raise ImapError(f'{where}: "eps" must be a number and "config" a table')
    for name, result in evaluation["results"].items():
        summary = result.get("summary") if isinstance(result, dict) else None
        if not isinstance(summary, dict) or not all(
            number(summary.get(k)) for k in ("mean", "success", "asr") if k == "mean" or k in summary
        ):
            raise ImapError(f"{where}: result {name!r} has no summary of finite numbers")
        _check_summary(where, name, result, summary)


MAX_RETURN = 1e12
"""The largest per-episode return a record may hold (10^7 steps of a reward of 10^5)."""


def _check_summary(where: Path, name: str, result: dict[str, Any], summary: dict[str, Any]) -> None:
    """A record is trusted only if its summary is what its episodes say: the mean (and the success or attack
    success rate) recomputed from the per-episode data, which must be there and finite."""
    returns = result.get("returns")
    if (
        not isinstance(returns, list)
        or not returns
        or not all(isinstance(x, int | float) and not isinstance(x, bool) and math.isfinite(x) for x in returns)
    ):
        raise ImapError(f"{where}: result {name!r} has no per-episode returns of finite numbers")
    if max(abs(x) for x in returns) > MAX_RETURN:  # finite, but no episode returns that; their mean would overflow
        raise ImapError(f"{where}: result {name!r} has per-episode returns beyond ±{MAX_RETURN:g}; refusing it")
    checks = [("mean", float(np.mean(returns))), ("episodes", len(returns))]
    for rate, outcomes in (("success", "victim_won"), ("asr", "adversary_won")):
        if rate in summary:
            won = result.get(outcomes)
            if not isinstance(won, list) or len(won) != len(returns) or not all(isinstance(w, bool) for w in won):
                raise ImapError(f"{where}: result {name!r} has a {rate} rate but no per-episode outcomes")
            checks.append((rate, sum(won) / len(won)))
    for key, value in checks:
        if not math.isclose(float(summary.get(key, math.nan)), value, rel_tol=1e-9, abs_tol=1e-9):
            raise ImapError(
                f"{where}: result {name!r}: its summary {key} {summary.get(key)!r} is not what its {len(returns)} "
                f"episodes give ({value:.10g}); refusing a tampered or damaged record"
            )


def _summaries(evaluation: dict[str, Any]) -> dict[str, Any]:
    return {k: r.get("summary") for k, r in evaluation["results"].items()}


def find_runs(paths: Iterable[Path]) -> tuple[list[Run], list[Path]]:
    """Finished runs under ``paths`` (study folders, run directories, or folders of run directories)
    and the unfinished ones (no evaluation.json) found on the way; the same cell found twice (same settings,
    seed included: a study folder and its records copy) counts once."""
    finished: list[Run] = []
    unfinished: list[Path] = []
    seen: set[Path] = set()
    cells: dict[str, Run] = {}

    def visit(run_path: Path) -> None:
        real = run_path.resolve()
        if real in seen:
            return
        seen.add(real)
        try:
            header = json.loads((run_path / "config.json").read_text())
        except (OSError, ValueError) as exc:
            raise ImapError(f"{run_path / 'config.json'} is unreadable: {exc}") from exc
        if not isinstance(header, dict) or header.get("format") != RUN_FORMAT or "config" not in header:
            raise ImapError(f"{run_path} is not an imap-rl attack run")
        ev_path = run_path / "evaluation.json"
        if not ev_path.exists():
            unfinished.append(run_path)
            return
        try:
            evaluation = json.loads(ev_path.read_text())
        except (OSError, ValueError) as exc:
            raise ImapError(f"{ev_path} is unreadable: {exc}") from exc
        _check_run(run_path, header["config"], evaluation)
        key = json.dumps(header["config"], sort_keys=True)
        if key in cells:  # the same cell twice (a study folder and its records copy): counted once
            first = cells[key]
            if _summaries(first.evaluation) != _summaries(evaluation):
                raise ImapError(
                    f"{run_path} and {first.path} are the same cell with different evaluations; report one of them"
                )
            return
        cells[key] = Run(run_path, header["config"], evaluation)
        finished.append(cells[key])

    for p in paths:
        p = Path(p)
        if not p.exists():
            raise ImapError(f"{p} does not exist")
        if (p / "config.json").is_file():
            visit(p)
            continue
        inner = p / "runs" if (p / "study.json").is_file() or (p / "runs").is_dir() else p
        found = sorted(d for d in inner.iterdir() if (d / "config.json").is_file()) if inner.is_dir() else []
        if not found:
            raise ImapError(f"{p} holds no attack runs (expected a study folder, a run directory, or a folder of them)")
        for d in found:
            visit(d)
    return finished, unfinished


def _flat(config: dict[str, Any], prefix: str = "") -> dict[str, Any]:
    out: dict[str, Any] = {}
    for k, v in config.items():
        if isinstance(v, dict):
            out.update(_flat(v, f"{prefix}{k}."))
        else:
            out[f"{prefix}{k}"] = tuple(v) if isinstance(v, list) else v
    return out


def label_variants(runs: list[Run]) -> None:
    """Runs that differ in a setting other than their row, column and seed are never averaged together:
    every setting that varies across the report is added to the attack's label, e.g. ``pc
    [advantage_units=per-stream]``. Settings that only change speed are ignored."""
    from ...algo.config import AttackConfig

    runs = [r for r in runs if "search" not in r.evaluation]  # a search's settings are its own
    flats = []
    for r in runs:
        try:  # the defaults of today for fields an older run did not record, as a resume reads them
            flat = _flat(AttackConfig.from_dict(r.config).to_dict())
        except (TypeError, ValueError):
            flat = _flat(r.config)
        flats.append({k: v for k, v in flat.items() if k not in _irrelevant(flat)})
    keys = sorted({k for f in flats for k in f} - _not_a_variant())
    varying = [k for k in keys if len({repr(f[k]) for f in flats if k in f}) > 1]
    for r, f in zip(runs, flats):
        r.variant = ", ".join(f"{k.split('.')[-1]}={f[k]}" for k in varying if k in f)


def _not_a_variant() -> set[str]:
    """Settings that name a table's group, row or column, or that change timing only (the same results)."""
    from ...algo.config import AttackConfig
    from ...algo.settings import settings_of

    return {k for k, s in settings_of(AttackConfig).items() if s.role != "identity"}


def _irrelevant(flat: dict[str, Any]) -> set[str]:
    """Settings a run's method and schedule never read (SA-RL has no intrinsic stream, …)."""
    from ...algo.config import AttackConfig
    from ...algo.settings import settings_of

    method, schedule = flat.get("method"), flat.get("schedule")
    return {k for k, s in settings_of(AttackConfig).items() if not s.read_by(str(method), str(schedule))}


def _metric(group: tuple[Any, ...]) -> str:
    """What a group's numbers are: ``asr`` (games), ``success`` (the victim's, sparse tasks) or ``return``."""
    return "asr" if group[1] == "opponent" else _score_of(group[0])


def _percent(group: tuple[Any, ...]) -> bool:
    """Whether a group's numbers are rates, shown in %."""
    return _metric(group) != "return"
