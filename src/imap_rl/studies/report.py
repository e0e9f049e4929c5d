"""``imap-rl report``: the paper-style table, learning curves, bar charts and one HTML page.

Input: study folders (``imap-rl sweep --dir``) and/or attack run directories. Output, in ``--out``
(the names are fixed so that other tools can read them)::

    table.md  table.csv  table.json  table.tex   victim rows × attack columns
    curves-<group>.png                           victim return (sparse tasks: success; games: ASR) vs adversary steps
    bars-<group>.png                             the table as bars with their intervals
    videos/<victim>.gif                          one episode under the row's strongest attack
    index.html                                   all of it in one page that shows the files above (keep them together)

A *group* is one task × threat × ε × norm: runs that differ in any of these are never put in one
table; each group gets its own clearly labelled table (and ``table.json`` names them per row).
Each cell is the mean over seeds (the replication unit) of the victim's mean evaluation return
(games: ASR), with a percentile-bootstrap 95 % interval over seeds (scipy, 10,000 resamples,
fixed seed; one seed: the interval is that seed's value). The strongest attack of a row is bold.
"""

from __future__ import annotations

import csv
import html
import io
import json
import math
from collections import defaultdict
from collections.abc import Iterable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from ..errors import ImapError
from ..io import atomic_write_bytes, atomic_write_json
from ..rundir import RUN_FORMAT, RunDir, slug
from . import comparison
from .comparison import BLACK_BOX_BASELINES, IMAP_METHODS, stronger_sign, tie_level

#: Column order of the table (attacks not listed come after, alphabetically).
ATTACK_ORDER = ("none", "random", "zoo", "sa-rl", "ap-marl", "sc", "pc", "r", "d")
BOOTSTRAP_RESAMPLES = 10_000
FILES = ("table.md", "table.csv", "table.json", "table.tex", "index.html")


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
    def attack(self) -> str:
        from ..algo.config import attack_label

        label = attack_label(self.config["method"], self.config["schedule"])
        return f"{label} [{self.variant}]" if self.variant else label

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
    from ..envs.tasks import resolve_task

    try:
        return resolve_task(task).is_game
    except ImapError:
        return False


def _score_of(task: str) -> str:
    from ..envs.tasks import score_of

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


def find_runs(paths: Iterable[Path]) -> tuple[list[Run], list[Path]]:
    """Finished runs under ``paths`` (study folders, run directories, or folders of run directories)
    and the unfinished ones (no evaluation.json) found on the way."""
    finished: list[Run] = []
    unfinished: list[Path] = []
    seen: set[Path] = set()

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
        finished.append(Run(run_path, header["config"], evaluation))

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


#: Settings that name a table's group, row or column, or that change timing only (the same results).
_NOT_A_VARIANT = {
    "task",
    "victim",
    "method",
    "schedule",
    "steps",
    "seed",
    "eps",
    "norm",
    "threat",
    "workers",
    "sim_threads",
    "sim_backend",
    "critic_process",
    "torch_threads",
    "checkpoint_every",
    "snapshot_every",
    "eval_envs",
    "bonus.pc_background",
    "bonus.pc_lists",
}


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
    from ..algo.config import AttackConfig

    flats = []
    for r in runs:
        try:  # the defaults of today for fields an older run did not record, as a resume reads them
            flat = _flat(AttackConfig.from_dict(r.config).to_dict())
        except (TypeError, ValueError):
            flat = _flat(r.config)
        flats.append({k: v for k, v in flat.items() if k not in _irrelevant(flat)})
    keys = sorted({k for f in flats for k in f} - _NOT_A_VARIANT)
    varying = [k for k in keys if len({repr(f[k]) for f in flats if k in f}) > 1]
    for r, f in zip(runs, flats):
        r.variant = ", ".join(f"{k.split('.')[-1]}={f[k]}" for k in varying if k in f)


def _irrelevant(flat: dict[str, Any]) -> set[str]:
    """Settings a run's method and schedule never read (SA-RL has no intrinsic stream, …)."""
    out: set[str] = set()
    if flat.get("method") in ("sa-rl", "ap-marl"):
        out |= {k for k in flat if k.startswith("bonus.")} | {"advantage_units", "eta", "br_objective"}
    if flat.get("schedule") != "br":
        out |= {"eta", "br_objective"}
    if flat.get("method") not in ("sc", "pc"):
        out |= {"bonus.scored_state", "bonus.k", "bonus.xi"}
    if flat.get("method") != "sc":
        out.add("bonus.sc_recent")
    if flat.get("method") != "pc":
        out.add("bonus.pc_capacity")
    return out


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
    mean: float = field(init=False)
    ci_low: float = field(init=False)
    ci_high: float = field(init=False)

    def __post_init__(self) -> None:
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
                    group, victim=victim, attack=attack, steps=steps, metric=_metric(group), values=vals, run_dirs=dirs
                )
            )
    for row in rows:
        row.clean = clean.get(((row.task, row.threat, row.eps, row.norm), row.victim))
    return rows


def _metric(group: tuple[Any, ...]) -> str:
    """What a group's numbers are: ``asr`` (games), ``success`` (the victim's, sparse tasks) or ``return``."""
    return "asr" if group[1] == "opponent" else _score_of(group[0])


def _percent(group: tuple[Any, ...]) -> bool:
    """Whether a group's numbers are rates, shown in %."""
    return _metric(group) != "return"


def _attack_key(name: str) -> tuple[int, str]:
    base, _, schedule = name.split(" [")[0].partition("+")
    i = ATTACK_ORDER.index(base) if base in ATTACK_ORDER else len(ATTACK_ORDER)
    return (i * 2 + (1 if schedule else 0), name)


def group_title(group: tuple[Any, ...]) -> str:
    task, threat, eps, norm = group
    if threat == "opponent":
        return f"{task} · opponent threat · ASR (%)"
    score = "victim success (%)" if _metric(group) == "success" else "victim return"
    return f"{task} · {threat} threat · ε = {eps:g} ({norm}) · {score}"


def _groups(rows: list[Row]) -> dict[tuple[Any, ...], list[Row]]:
    out: dict[tuple[Any, ...], list[Row]] = defaultdict(list)
    for r in rows:
        out[(r.task, r.threat, r.eps, r.norm)].append(r)
    return dict(sorted(out.items(), key=lambda kv: (kv[0][0], kv[0][1], kv[0][2] or 0, kv[0][3])))


def _row(group: tuple[Any, ...], **kw: Any) -> Row:
    task, threat, eps, norm = group  # a run's group: what its numbers may be compared within
    return Row(task, threat, eps, norm, **kw)


def _budgets(rows: list[Row]) -> list[int]:
    return sorted({r.steps for r in rows if r.steps is not None})


def _table(rows: list[Row]) -> tuple[list[str], list[tuple[str, int | None, dict[str, Row]]]]:
    """Columns (attacks) and lines (victim, budget, {attack: row}) of one group."""
    columns = sorted({r.attack for r in rows}, key=_attack_key)
    victims = sorted({r.victim for r in rows})
    budgets: list[int | None] = [*_budgets(rows)] or [None]
    lines: list[tuple[str, int | None, dict[str, Row]]] = []
    for v in victims:
        base = {r.attack: r for r in rows if r.victim == v and r.steps is None}
        for b in budgets:
            trained = {r.attack: r for r in rows if r.victim == v and r.steps == b}
            if trained or b is None:
                lines.append((v, b, {**base, **trained}))
    return columns, lines


def _best(cells: dict[str, Row], metric: str) -> str | None:
    """The row's strongest attack; None when no attack moved the victim from where ``none`` leaves it (a row
    where every attack ties with no attack has nothing to bold)."""
    attacks = {k: r for k, r in cells.items() if k != "none"}
    if not attacks:
        return None
    sign = stronger_sign(metric)
    best = min(attacks, key=lambda k: sign * attacks[k].mean)
    if "none" in cells and sign * attacks[best].mean >= sign * cells["none"].mean:
        return None
    return best


def _fmt(row: Row, pct: bool) -> str:
    scale = 100.0 if pct else 1.0
    m, lo, hi = row.mean * scale, row.ci_low * scale, row.ci_high * scale
    digits = 1 if pct or abs(m) < 100 else 0
    if len(row.values) < 2:
        return f"{m:.{digits}f} (n=1)"
    return f"{m:.{digits}f} [{lo:.{digits}f}, {hi:.{digits}f}]"


def _steps_text(b: int | None) -> str:
    if b is None:
        return ""
    return f"{b / 1e6:g}M" if b >= 100_000 else f"{b / 1e3:g}k"


def _overlap(a: Row, b: Row) -> bool:
    return a.ci_low <= b.ci_high and b.ci_low <= a.ci_high


def follow_ups(rows: list[Row], runs: list[Run]) -> list[dict[str, Any]]:
    """The next cells of the table protocol, per row whose baseline and four regularisers are all in: its
    strongest IMAP regulariser with BR (``br``) and, where the row's two strongest attacks have overlapping
    seed intervals, another seed of each that has fewer than three (``third_seed``, with ``next_seed`` the
    first seed number that none of them has used: seeds 0 and 1 in, it is 2).

    Two attacks whose means are closer than the comparison's tie level (1 % of the clean score) are level
    whatever their seeds: they get no third seed, and BR is not asked for again of a regulariser level with
    one whose BR cells are in. So a third seed that reorders level attacks does not start a chase."""
    seed_of = {str(r.path): int(r.config["seed"]) for r in runs}
    out: list[dict[str, Any]] = []
    for group, grows in _groups(rows).items():
        metric = grows[0].metric
        sign = stronger_sign(metric)
        for victim, budget, cells in _table(grows)[1]:
            trained = {a: r for a, r in cells.items() if r.steps is not None and "[" not in a}
            plain = {a for a in trained if "+" not in a}
            if budget is None or not set(IMAP_METHODS) <= plain or not plain & set(BLACK_BOX_BASELINES):
                continue
            tie = tie_level(cells["none"].mean if "none" in cells else None, metric)
            imap_best = min(IMAP_METHODS, key=lambda a: sign * trained[a].mean)
            first, second = sorted(trained, key=lambda a: sign * trained[a].mean)[:2]
            a, b = trained[first], trained[second]
            undecided = _overlap(a, b) and abs(a.mean - b.mean) >= tie
            third = [x for x in (first, second) if undecided and len(trained[x].values) < 3]
            best = trained[imap_best]
            level = [x for x in IMAP_METHODS if _overlap(trained[x], best) or abs(trained[x].mean - best.mean) < tie]
            br = None if any(f"{x}+br" in trained for x in level) else f"{imap_best}+br"
            if br is None and not third:
                continue
            used = {seed_of[d] for x in third for d in trained[x].run_dirs if d in seed_of}
            out.append(
                {
                    "task": group[0],
                    "victim": victim,
                    "steps": budget,
                    "br": br,
                    "third_seed": third,
                    "next_seed": min(set(range(len(used) + 1)) - used),
                }
            )
    return out


def render_follow_ups(items: list[dict[str, Any]]) -> list[str]:
    """``items`` (:func:`follow_ups`) as ``[[study.extra]]`` tables to paste into the study's spec."""
    if not items:
        return []
    out = [
        "## Follow-ups",
        "",
        "The protocol's next cells for the rows whose baseline and four regularisers are in: the strongest",
        "regulariser with BR, and another seed of the two strongest attacks where their intervals overlap.",
        "As `[[study.extra]]` tables for the study's spec:",
        "",
        "```toml",
    ]
    for it in items:
        victim = "" if it["victim"].startswith("default (") else f'victims = ["{it["victim"]}"]\n'
        head = f'[[study.extra]]\ntasks = ["{it["task"]}"]\n{victim}steps = [{it["steps"]}]\n'
        if it["br"]:
            out.append(f'{head}attacks = ["{it["br"]}"]\n')
        if it["third_seed"]:
            attacks = ", ".join(f'"{a}"' for a in it["third_seed"])
            out.append(f"{head}attacks = [{attacks}]\nseeds = [{it['next_seed']}]\n")
    return out + ["```", ""]


def render_markdown(rows: list[Row], unfinished: list[Path], follow: list[dict[str, Any]] | None = None) -> str:
    out = [
        "# Attack report",
        "",
        "Mean over seeds of the victim's mean evaluation return (sparse tasks: success rate; games: ASR), "
        "with a percentile-bootstrap "
        "95 % interval over seeds in brackets; **bold**: the strongest attack of the row (none where no attack "
        "moves the victim). "
        "`none` is the victim with no attack.",
        "",
    ]
    for group, grows in _groups(rows).items():
        columns, lines = _table(grows)
        pct = _percent(group)
        out += [
            f"## {group_title(group)}",
            "",
            "| victim | budget | " + " | ".join(columns) + " |",
            "|---|---|" + "---|" * len(columns),
        ]
        for victim, b, cells in lines:
            best = _best(cells, grows[0].metric)
            vals = [
                (f"**{_fmt(cells[c], pct)}**" if c == best else _fmt(cells[c], pct)) if c in cells else "–"
                for c in columns
            ]
            out.append(f"| {victim} | {_steps_text(b)} | " + " | ".join(vals) + " |")
        out.append("")
    out += render_follow_ups(follow or [])
    if unfinished:
        out += ["Unfinished runs (not in the table):", ""] + [f"- `{p}`" for p in unfinished] + [""]
    return "\n".join(out)


def render_latex(rows: list[Row]) -> str:
    def esc(s: str) -> str:
        return (
            s.replace("\\", r"\textbackslash{}")
            .replace("_", r"\_")
            .replace("%", r"\%")
            .replace("&", r"\&")
            .replace("#", r"\#")
            .replace("$", r"\$")
            .replace("{", r"\{")
            .replace("}", r"\}")
        )

    out = ["% imap-rl report: mean over seeds [bootstrap 95 % CI]; bold: strongest attack of the row"]
    for group, grows in _groups(rows).items():
        columns, lines = _table(grows)
        pct = _percent(group)
        out += [
            f"% {group_title(group)}",
            r"\begin{tabular}{ll" + "r" * len(columns) + "}",
            r"\hline",
            "victim & budget & " + " & ".join(esc(c) for c in columns) + r" \\",
            r"\hline",
        ]
        for victim, b, cells in lines:
            best = _best(cells, grows[0].metric)
            vals = [
                (rf"\textbf{{{esc(_fmt(cells[c], pct))}}}" if c == best else esc(_fmt(cells[c], pct)))
                if c in cells
                else "--"
                for c in columns
            ]
            out.append(f"{esc(victim)} & {_steps_text(b)} & " + " & ".join(vals) + r" \\")
        out += [r"\hline", r"\end{tabular}", ""]
    return "\n".join(out)


def render_csv(rows: list[Row]) -> str:
    buf = io.StringIO()
    w = csv.writer(buf)
    cols = (
        "task",
        "threat",
        "eps",
        "norm",
        "victim",
        "attack",
        "steps",
        "seeds",
        "mean",
        "ci_low",
        "ci_high",
        "clean",
        "metric",
    )
    w.writerow(cols)
    for r in rows:
        d = r.as_json()
        w.writerow(["" if d[c] is None else d[c] for c in cols])
    return buf.getvalue()


# ---------------------------------------------------------------- figures


def _curves(runs: list[Run]) -> dict[tuple[Any, ...], dict[str, dict[str, list[tuple[np.ndarray, np.ndarray]]]]]:
    """group → victim → attack → [(steps, y) per seed] from the runs' metrics.csv."""
    out: dict[Any, Any] = defaultdict(lambda: defaultdict(lambda: defaultdict(list)))
    for r in runs:
        m = RunDir(r.path).read_metrics()
        if not m:
            continue
        x = np.array([row["step"] for row in m])
        if r.metric != "return":  # a rate: the adversary's successes, or (sparse tasks) the victim's
            y = np.array([row.get("asr", math.nan) for row in m])
            y = 1.0 - y if r.metric == "success" else y
            y = (
                np.array(
                    [
                        np.nanmean(y[max(0, i - 9) : i + 1])
                        if np.isfinite(y[max(0, i - 9) : i + 1]).any()
                        else math.nan
                        for i in range(len(y))
                    ]
                )
                * 100
            )
        else:
            y = np.array([row.get("victim_return_recent", math.nan) for row in m])
        out[r.group][r.victim][r.attack].append((x, y))
    return out


def _band(series: list[tuple[np.ndarray, np.ndarray]], seed: int = 0) -> tuple[np.ndarray, ...]:
    series = [(x[np.isfinite(y)], y[np.isfinite(y)]) for x, y in series]
    series = [(x, y) for x, y in series if len(x)] or [(np.zeros(1), np.zeros(1))]
    end = min(s[0][-1] for s in series)
    grid = np.linspace(max(s[0][0] for s in series), end, 60)
    ys = np.stack([np.interp(grid, x, y) for x, y in series])
    mean = np.nanmean(ys, 0)
    if len(series) < 2:
        return grid, mean, mean, mean
    rng = np.random.default_rng(seed)
    idx = rng.integers(0, len(series), size=(2000, len(series)))
    boots = np.nanmean(ys[idx], axis=1)
    return grid, mean, np.nanpercentile(boots, 2.5, 0), np.nanpercentile(boots, 97.5, 0)


def _png(fig: Any) -> bytes:
    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=110, bbox_inches="tight")
    return buf.getvalue()


def plot_group(group: tuple[Any, ...], grows: list[Row], curves: dict[str, Any]) -> tuple[bytes, bytes]:
    """(learning curves PNG, bar chart PNG) of one group."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    pct = _percent(group)
    ylabel = {"asr": "ASR (%)", "success": "victim success (%)"}.get(_metric(group), "victim return")
    victims = sorted({r.victim for r in grows})
    colours = plt.get_cmap("tab10")
    attacks = sorted({r.attack for r in grows}, key=_attack_key)
    colour = {a: colours(i % 10) for i, a in enumerate(attacks)}

    fig, axes = plt.subplots(1, len(victims), figsize=(4.6 * len(victims), 3.4), squeeze=False)
    for ax, v in zip(axes[0], victims):
        for attack, series in sorted(curves.get(v, {}).items(), key=lambda kv: _attack_key(kv[0])):
            grid, mean, lo, hi = _band(series)
            ax.plot(grid / 1e6, mean, color=colour.get(attack), label=f"{attack} ({len(series)} seeds)")
            ax.fill_between(grid / 1e6, lo, hi, color=colour.get(attack), alpha=0.2, linewidth=0)
        clean = next((r.mean for r in grows if r.victim == v and r.attack == "none"), None)
        if clean is not None:
            ax.axhline(clean * (100 if pct else 1), color="grey", linestyle="--", linewidth=1, label="no attack")
        ax.set_title(v, fontsize=9)
        ax.set_xlabel("adversary steps (M)")
        ax.set_ylabel(ylabel + (" (training, recent)" if not pct else " (training)"))
        ax.legend(fontsize=7)
    fig.suptitle(group_title(group), fontsize=10)
    curves_png = _png(fig)
    plt.close(fig)

    _, lines = _table(grows)
    fig, ax = plt.subplots(figsize=(max(5.0, 1.0 + 0.9 * len(lines) * len(attacks) / 3), 3.6))
    width = 0.8 / max(1, len(attacks))
    for i, attack in enumerate(attacks):
        xs, ms, errs = [], [], []
        for j, (_, _, cells) in enumerate(lines):
            if attack in cells:
                r, s = cells[attack], 100 if pct else 1
                xs.append(j + i * width)
                ms.append(r.mean * s)
                errs.append([[(r.mean - r.ci_low) * s], [(r.ci_high - r.mean) * s]])
        if xs:
            err = np.concatenate([np.array(e) for e in errs], axis=1)
            ax.bar(xs, ms, width, yerr=err, color=colour[attack], label=attack, capsize=2)
    ax.set_xticks([j + 0.4 - width / 2 for j in range(len(lines))])
    ax.set_xticklabels([f"{v}\n{_steps_text(b)}" for v, b, _ in lines], fontsize=7)
    ax.set_ylabel(ylabel)
    ax.set_title(group_title(group), fontsize=10)
    ax.legend(fontsize=7, ncol=min(4, len(attacks)))
    bars_png = _png(fig)
    plt.close(fig)
    return curves_png, bars_png


def render_video(run: Run, max_steps: int = 240) -> bytes:
    """A GIF of episode 0 of ``run``'s victim under its trained adversary (offscreen MuJoCo)."""
    import imageio.v2 as imageio

    from ..algo.adversary import load_adversary
    from ..algo.config import AttackConfig
    from ..envs.threats import make_threat
    from .video import record_episode

    cfg = AttackConfig.from_dict(run.config)
    adv = load_adversary(run.path / "adversary.pt")
    threat = make_threat(
        cfg.task,
        cfg.victim,
        1,
        threat=cfg.threat,
        eps=cfg.eps,
        norm=cfg.norm,  # type: ignore[arg-type]  # one of NORMS: checked by AttackConfig.validate
        render_mode="rgb_array",
    )
    try:
        frames, _ = record_episode(threat, lambda obs, rngs: adv.act(obs), 0, max_steps)
    finally:
        threat.close()
    small: list[Any] = [f[::2, ::2] for f in frames[::3]]  # half size, every third frame: a light page
    buf = io.BytesIO()
    imageio.mimsave(buf, small, format="GIF", duration=1000 / 10, loop=0)
    return buf.getvalue()


# ------------------------------------------------------------------- page


def render_html(
    rows: list[Row],
    images: dict[tuple[Any, ...], tuple[str, str]],
    videos: dict[tuple[Any, ...], list[tuple[str, str, str]]],
    runs: list[Run],
    unfinished: list[Path],
    extra: str = "",
) -> str:
    """The report page; ``images`` and ``videos`` name files beside it (relative paths: the page stays light and
    the folder moves as one); ``extra``: an HTML section placed after the tables (the reference comparison)."""
    versions = sorted({json.dumps(r.evaluation.get("versions", {}), sort_keys=True) for r in runs})
    parts = [
        "<!doctype html><html lang='en'><head><meta charset='utf-8'><title>imap-rl attack report</title>",
        "<style>body{font-family:system-ui,sans-serif;margin:2em;max-width:1400px}"
        "table{border-collapse:collapse;margin:1em 0}td,th{border:1px solid #bbb;padding:4px 8px;"
        "text-align:right;font-size:13px}th{background:#eee}td:first-child,td:nth-child(2){text-align:left}"
        "img{max-width:100%;border:1px solid #ddd;margin:0.5em 0}.best{font-weight:bold;background:#fde2e2}"
        "figure{display:inline-block;margin:0.5em}figcaption{font-size:12px}</style></head><body>",
        "<h1>imap-rl attack report</h1>",
        "<p>Mean over seeds of the victim's mean evaluation return (sparse tasks: success rate, %; games: ASR, %), "
        "with a percentile-bootstrap "
        "95&nbsp;% interval over seeds in brackets. Highlighted: the strongest attack of the row. "
        "<code>none</code> is the victim with no attack.</p>",
    ]
    for group, grows in _groups(rows).items():
        columns, lines = _table(grows)
        pct = _percent(group)
        parts.append(
            f"<h2>{html.escape(group_title(group))}</h2><table class='results'><tr><th>victim</th>"
            f"<th>budget</th>" + "".join(f"<th>{html.escape(c)}</th>" for c in columns) + "</tr>"
        )
        for victim, b, cells in lines:
            best = _best(cells, grows[0].metric)
            tds = "".join(
                f"<td class='best'>{html.escape(_fmt(cells[c], pct))}</td>"
                if c == best
                else f"<td>{html.escape(_fmt(cells[c], pct)) if c in cells else '–'}</td>"
                for c in columns
            )
            parts.append(f"<tr><td>{html.escape(victim)}</td><td>{_steps_text(b)}</td>{tds}</tr>")
        parts.append("</table>")
        if group in images:
            curves_png, bars_png = images[group]
            parts.append(f"<img alt='learning curves' src='{html.escape(curves_png)}'>")
            parts.append(f"<img alt='bar chart' src='{html.escape(bars_png)}'>")
        for victim, attack, gif in videos.get(group, []):
            parts.append(
                f"<figure><img alt='video of {html.escape(victim)}' src='{html.escape(gif)}' loading='lazy'>"
                f"<figcaption>{html.escape(victim)} under {html.escape(attack)} (episode 0)</figcaption>"
                "</figure>"
            )
    if extra:
        parts.append(extra)
    if unfinished:
        parts.append(
            "<h3>Unfinished runs (not in the tables)</h3><ul>"
            + "".join(f"<li><code>{html.escape(str(p))}</code></li>" for p in unfinished)
            + "</ul>"
        )
    parts.append(
        "<h3>Conditions</h3><ul>"
        + "".join(f"<li><code>{html.escape(v)}</code></li>" for v in versions)
        + f"</ul><p>{len(runs)} finished runs.</p>"
    )
    # lets a headless browser (and a test) see that every image decoded
    parts.append(
        "<script>window.addEventListener('load',function(){var im=document.images,n=0;"
        "for(var i=0;i<im.length;i++){if(im[i].complete&&im[i].naturalWidth>0)n++;}"
        "document.body.setAttribute('data-images-loaded',n+'/'+im.length);});</script>"
    )
    parts.append("</body></html>")
    return "\n".join(parts)


@dataclass
class Report:
    """What :func:`report` wrote."""

    out_dir: Path
    rows: list[Row]
    files: list[Path]
    unfinished: list[Path]


def report(
    paths: Iterable[Path | str],
    out: Path | str,
    *,
    videos: bool = True,
    plots: bool = True,
    reference: Path | str | None = None,
) -> Report:
    """Read the finished runs under ``paths`` and write the report files into ``out`` (with ``reference``, a
    published table to set beside ours: :mod:`imap_rl.studies.comparison`)."""
    out = Path(out)
    if out.exists() and not out.is_dir():
        raise ImapError(f"--out {out} is a file, not a folder")
    ref = comparison.load_reference(reference) if reference is not None else None  # checked before any work
    runs, unfinished = find_runs([Path(p) for p in paths])
    if not runs:
        raise ImapError("no finished runs to report" + (f" ({len(unfinished)} unfinished)" if unfinished else ""))
    label_variants(runs)
    rows = build_rows(runs)
    follow = follow_ups(rows, runs)
    files: dict[str, bytes] = {
        "table.md": render_markdown(rows, unfinished, follow).encode(),
        "table.csv": render_csv(rows).encode(),
        "table.json": (
            json.dumps(
                {"format": "imap-rl/report", "version": 1, "rows": [r.as_json() for r in rows], "follow_ups": follow},
                indent=1,
                allow_nan=False,
            )
            + "\n"
        ).encode(),
        "table.tex": render_latex(rows).encode(),
    }
    images: dict[Any, tuple[str, str]] = {}
    clips: dict[Any, list[tuple[str, str, str]]] = defaultdict(list)
    groups = _groups(rows)
    if plots:
        curves = _curves(runs)
        for group, grows in groups.items():
            name = slug(f"{group[0]}-{group[1]}-{group[2] if group[2] is not None else ''}")
            images[group] = (f"curves-{name}.png", f"bars-{name}.png")
            files[images[group][0]], files[images[group][1]] = plot_group(group, grows, curves.get(group, {}))
    if videos:
        for group, grows in groups.items():
            _, lines = _table(grows)
            for victim, b, cells in lines:
                best = _best({k: r for k, r in cells.items() if r.steps is not None}, grows[0].metric)
                if best is None:
                    continue
                run = next(r for r in runs if str(r.path) == cells[best].run_dirs[0])
                gif = f"videos/{slug(group[0] + '-' + victim)}-{_steps_text(b)}.gif"
                files[gif] = render_video(run)
                clips[group].append((victim, f"{best} ({_steps_text(b)}, seed {run.config['seed']})", gif))
    extra = ""
    if ref is not None:
        comp = comparison.compare(rows, ref)
        files["comparison.md"] = comparison.render_markdown(comp).encode()
        files["comparison.json"] = (json.dumps(comp, indent=1, allow_nan=False) + "\n").encode()
        extra = comparison.render_html(comp)
    files["index.html"] = render_html(rows, images, clips, runs, unfinished, extra).encode()
    written = []
    for name, data in files.items():
        atomic_write_bytes(out / name, data)
        written.append(out / name)
    atomic_write_json(
        out / "sources.json", {"runs": [str(r.path) for r in runs], "unfinished": [str(p) for p in unfinished]}
    )
    return Report(out, rows, written, unfinished)
