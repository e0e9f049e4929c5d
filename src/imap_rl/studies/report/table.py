"""The table's shape: groups (task × threat × ε × norm), victim rows × attack columns, the strongest cell, and
the follow-up protocol (BR and a third seed where the strongest attacks overlap)."""

from __future__ import annotations

from collections import defaultdict
from typing import Any

from ...algo.config import AttackSpec
from ..comparison import BLACK_BOX_BASELINES, IMAP_METHODS, stronger_sign, tie_level
from .collect import Run, _metric
from .stats import Row

#: Column order of the table (attacks not listed come after, alphabetically).
ATTACK_ORDER = ("none", "random", "zoo", "sa-rl", "ap-marl", "sc", "pc", "r", "d")


def _attack_key(spec: AttackSpec) -> tuple[int, str]:
    i = ATTACK_ORDER.index(spec.method) if spec.method in ATTACK_ORDER else len(ATTACK_ORDER)
    return (i * 2 + (0 if spec.schedule == "const" else 1), spec.label)


def attack_columns(rows: list[Row]) -> list[str]:
    """The attacks of ``rows`` in the table's column order (baselines, SA-RL, the regularisers; each with its
    schedules and variants after it)."""
    specs = {r.attack: r.spec for r in rows}
    return sorted(specs, key=lambda a: _attack_key(specs[a]))  # type: ignore[arg-type]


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


def _budgets(rows: list[Row]) -> list[int]:
    return sorted({r.steps for r in rows if r.steps is not None})


def _table(rows: list[Row]) -> tuple[list[str], list[tuple[str, int | None, dict[str, Row]]]]:
    """Columns (attacks) and lines (victim, budget, {attack: row}) of one group."""
    columns = attack_columns(rows)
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
            trained = {a: r for a, r in cells.items() if r.steps is not None and r.spec and not r.spec.variant}
            plain = {a for a, r in trained.items() if r.spec and r.spec.schedule == "const"}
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
            br = None if any(AttackSpec(x, "br").label in trained for x in level) else AttackSpec(imap_best, "br").label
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
