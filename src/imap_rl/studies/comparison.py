"""A published table beside ours (``imap-rl report --reference FILE``).

For every task × victim × budget of our table that the reference also has: each attack's victim score,
absolute and as a fraction of the victim's clean score, ours and the reference's (clean returns differ
between the reference's simulator and ours, so the fractions are what compare); the strongest attack of
each side; whether ours reaches the reference's strongest; and IMAP's strongest regulariser against the
black-box baseline of the row (SA-RL; AP-MARL in games) with our seed intervals (``win``: its interval
lies wholly on the stronger side of the baseline's, ``loss``: wholly on the weaker, else ``tie``; also
``tie`` when the two means are closer than 1 % of the clean score, and while either side has one seed:
one seed has no interval, so it shows nothing beyond seed noise).

Stronger means a lower victim return or success rate, and a higher ASR (games; an ASR is compared as it
is, not as a fraction of the clean one). The summary counts verdicts and targets over all rows and per
victim family (the victim's name up to its ``/``: ``zoo:ATLA-PPO``), and ranks the attacks by how far each
falls short of its row's strongest (:func:`attack_choice`): the measured answer to "which attack first".

A reference file is JSON::

    {"format": "imap-rl/reference-table", "version": 1, "source": "who measured it, where",
     "steps": 5000000, "metric": "return",
     "rows": [{"task": "hopper", "victim": "zoo:PPO/hopper", "attack": "none", "mean": 3167, "std": 542}, ...]}

``"metric"`` is what the numbers are (``return``, ``success``, ``asr``): only our rows of that metric are
compared. A row's ``"victim": "*"`` stands for every victim of its task (the paper's own victims were never
published; each of ours takes their place).
"""

from __future__ import annotations

import html
import json
import math
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from ..errors import ImapError

#: IMAP's regularisers (an attack ``pc+br`` counts as IMAP-PC with BR).
IMAP_METHODS = ("sc", "pc", "r", "d")
#: The untrained rows of a table: no attack, random ε-noise, a game's zoo opponent.
BASELINES = ("none", "random", "zoo")
#: The black-box baseline IMAP is set against, the first present in a row: SA-RL (single agent), AP-MARL (games).
BLACK_BOX_BASELINES = ("sa-rl", "ap-marl")
#: A reference row's victim that stands for every victim of its task (a paper's own, unpublished victims).
ANY_VICTIM = "*"
#: What a reference's metric is called in the comparison's text.
_SCORE = {"return": "return", "success": "success rate", "asr": "ASR"}
#: Means closer than this fraction of the victim's clean return are level (``tie``), intervals aside.
TIE_FRACTION = 0.01


@dataclass(frozen=True)
class Reference:
    source: str
    steps: int | None
    metric: str
    rows: dict[tuple[str, str, str], tuple[float, float | None]]
    """(task, victim, attack) -> (mean, std)."""


def load_reference(path: Path | str) -> Reference:
    """Read and check a reference table; every defect is one :class:`ImapError` naming the file."""
    path = Path(path)
    where = f"--reference {path}"
    if not path.is_file():
        raise ImapError(f"{where}: no such file")
    try:
        doc = json.loads(path.read_text(encoding="utf-8"))
    except (OSError, UnicodeDecodeError, ValueError) as exc:
        raise ImapError(f"{where} is not readable JSON ({exc})") from exc
    if not isinstance(doc, dict) or doc.get("format") != "imap-rl/reference-table":
        raise ImapError(f'{where} is not a reference table (its "format" must be "imap-rl/reference-table")')
    rows_in = doc.get("rows")
    if not isinstance(rows_in, list) or not rows_in:
        raise ImapError(f'{where}: "rows" must be a non-empty list')
    rows: dict[tuple[str, str, str], tuple[float, float | None]] = {}
    for i, r in enumerate(rows_in):
        if not isinstance(r, dict) or not all(isinstance(r.get(k), str) for k in ("task", "victim", "attack")):
            raise ImapError(f'{where}: row {i} needs string "task", "victim" and "attack"')
        mean, std = r.get("mean"), r.get("std")
        if isinstance(mean, bool) or not isinstance(mean, int | float) or not math.isfinite(mean):
            raise ImapError(f'{where}: row {i} ("{r["victim"]}", "{r["attack"]}") needs a finite "mean"')
        if std is not None and (isinstance(std, bool) or not isinstance(std, int | float) or not math.isfinite(std)):
            raise ImapError(f'{where}: row {i} has a "std" that is not a finite number')
        key = (r["task"], r["victim"], r["attack"])
        if key in rows:
            raise ImapError(f"{where}: row {i} repeats {key}")
        rows[key] = (float(mean), None if std is None else float(std))
    steps = doc.get("steps")
    if steps is not None and (isinstance(steps, bool) or not isinstance(steps, int) or steps <= 0):
        raise ImapError(f'{where}: "steps" must be a positive integer')
    metric = doc.get("metric", "return")
    if metric not in _SCORE:
        raise ImapError(f'{where}: "metric" must be one of {", ".join(_SCORE)}, got {metric!r}')
    return Reference(str(doc.get("source", path.name)), steps, metric, rows)


def _fraction(value: float | None, clean: float | None, metric: str) -> float | None:
    if value is None or clean is None or clean == 0 or metric == "asr":
        return None  # an ASR is read as it is: a fraction of the clean one means nothing
    return value / clean


def stronger_sign(metric: str) -> int:
    """+1 where a lower victim score is a stronger attack (return, success), −1 where higher is (ASR)."""
    return -1 if metric == "asr" else 1


def _strongest(scores: dict[str, float], metric: str) -> str | None:
    return min(scores, key=lambda a: stronger_sign(metric) * scores[a]) if scores else None


def _family(victim: str) -> str:
    """``zoo:ATLA-PPO/hopper`` -> ``zoo:ATLA-PPO``; a name without ``/`` is its own family."""
    return victim.rsplit("/", 1)[0]


def tie_level(clean: float | None, metric: str) -> float:
    """How close two means are level whatever their seeds: :data:`TIE_FRACTION` of the clean score (of 1, an ASR)."""
    return TIE_FRACTION * (1.0 if metric == "asr" or clean is None else abs(clean))


def _verdict(imap: Any, base: Any, clean: float | None, metric: str) -> str:
    """IMAP's strongest against the baseline: ``win``/``loss`` where the seed intervals are apart, else ``tie``."""
    level = tie_level(clean, metric)
    if abs(imap.mean - base.mean) < level:
        return "tie"  # apart by less than 1 % of the clean score: level whatever the intervals
    if min(len(imap.values), len(base.values)) < 2:
        return "tie"  # one seed's interval is a point: no seed noise measured, so nothing shown beyond it
    lo, hi = (imap.ci_low, imap.ci_high) if metric != "asr" else (-imap.ci_high, -imap.ci_low)
    blo, bhi = (base.ci_low, base.ci_high) if metric != "asr" else (-base.ci_high, -base.ci_low)
    return "win" if hi < blo else "loss" if lo > bhi else "tie"


def compare(rows: list[Any], ref: Reference) -> dict[str, Any]:
    """The comparison of our report rows (:class:`imap_rl.studies.report.Row`) with ``ref`` (JSON-ready)."""
    metric = ref.metric
    sign = stronger_sign(metric)
    lines = []
    rows = [r for r in rows if r.metric == metric]  # a return is never set beside a success rate
    keys = sorted({(r.task, r.victim, r.steps) for r in rows if r.steps is not None})
    for task, victim, steps in keys:
        paper = {a: v for (t, vic, a), v in ref.rows.items() if t == task and vic in (victim, ANY_VICTIM)}
        if not paper:
            continue
        ours = {r.attack: r for r in rows if r.task == task and r.victim == victim and r.steps in (steps, None)}
        clean = ours["none"].mean if "none" in ours else None
        paper_clean = paper["none"][0] if "none" in paper else None
        attacks: dict[str, Any] = {}
        for a in sorted(set(ours) | set(paper), key=attack_order):
            row, p = ours.get(a), paper.get(a)
            attacks[a] = {
                "mean": row.mean if row else None,
                "ci_low": row.ci_low if row else None,
                "ci_high": row.ci_high if row else None,
                "seeds": len(row.values) if row else 0,
                "fraction": _fraction(row.mean if row else None, clean, metric),
                "paper_mean": p[0] if p else None,
                "paper_std": p[1] if p else None,
                "paper_fraction": _fraction(p[0] if p else None, paper_clean, metric),
            }
        trained = {a: r for a, r in ours.items() if a not in BASELINES}
        paper_trained = {a: v[0] for a, v in paper.items() if a not in BASELINES}
        best = _strongest({a: r.mean for a, r in trained.items()}, metric)
        paper_best = _strongest(paper_trained, metric)
        imap = {a: r for a, r in trained.items() if r.spec.method in IMAP_METHODS}
        imap_best = _strongest({a: r.mean for a, r in imap.items()}, metric)
        baseline = next((b for b in BLACK_BOX_BASELINES if b in trained), None)
        verdict = None
        if imap_best is not None and baseline is not None:
            verdict = _verdict(imap[imap_best], trained[baseline], clean, metric)
        if metric == "asr":  # compared as they are
            best_score = trained[best].mean if best else None
            paper_best_score = paper_trained[paper_best] if paper_best else None
        else:
            best_score = _fraction(trained[best].mean, clean, metric) if best else None
            paper_best_score = _fraction(paper_trained[paper_best], paper_clean, metric) if paper_best else None
        lines.append(
            {
                "task": task,
                "victim": victim,
                "family": _family(victim),
                "steps": steps,
                "clean": clean,
                "paper_clean": paper_clean,
                "attacks": attacks,
                "best": best,
                "best_fraction": best_score if metric != "asr" else None,
                "paper_best": paper_best,
                "paper_best_fraction": paper_best_score if metric != "asr" else None,
                "target_met": None
                if best_score is None or paper_best_score is None
                else sign * best_score <= sign * paper_best_score,
                "imap_best": imap_best,
                "baseline": baseline,
                "imap_vs_baseline": verdict,
            }
        )
    return {
        "format": "imap-rl/comparison",
        "version": 2,
        "source": ref.source,
        "metric": metric,
        "reference_steps": ref.steps,
        "lines": lines,
        "summary": _summary(lines),
        "by_family": {
            f: _summary([ln for ln in lines if ln["family"] == f]) for f in sorted({ln["family"] for ln in lines})
        },
        "attack_choice": attack_choice(lines, metric),
    }


def _summary(lines: list[dict[str, Any]]) -> dict[str, Any]:
    verdicts = [ln["imap_vs_baseline"] for ln in lines]
    targets = [ln["target_met"] for ln in lines if ln["target_met"] is not None]
    return {
        "rows": len(lines),
        "imap_vs_baseline": {k: verdicts.count(k) for k in ("win", "tie", "loss")},
        "target_met": sum(targets),
        "target_rows": len(targets),
    }


def attack_choice(lines: list[dict[str, Any]], metric: str = "return") -> dict[str, Any] | None:
    """Which attack (and which pair) to try first on an unknown victim, measured on the rows of ``lines``.

    Only the rows that have every plain attack (the baseline and the four regularisers, no variants) count.
    An attack's *shortfall* on a row is how far its score sits from the row's strongest of those attacks, in
    points of the clean score (ASR: in points of ASR); a pair's is the smaller of its two. Returned: the rows
    counted, each attack's and each pair's summed and largest shortfall, smallest sum first; ``None`` when no
    row has them all.
    """
    counted = []
    for ln in lines:
        plain = [
            a for a in ln["attacks"] if a not in BASELINES and "+" not in a and ln["attacks"][a]["mean"] is not None
        ]
        if not set(IMAP_METHODS) <= set(plain) or ln["baseline"] not in plain:
            continue
        key = "mean" if metric == "asr" else "fraction"
        if any(ln["attacks"][a][key] is None for a in plain):
            continue
        score = {a: stronger_sign(metric) * 100 * ln["attacks"][a][key] for a in plain}
        top = min(score.values())
        counted.append((ln, {a: v - top for a, v in score.items()}))
    if not counted:
        return None
    names = sorted({a for _, short in counted for a in short}, key=attack_order)
    names = [a for a in names if all(a in short for _, short in counted)]

    def tally(group: tuple[str, ...]) -> dict[str, Any]:
        per_row = [min(short[a] for a in group) for _, short in counted]
        return {"attacks": list(group), "sum": sum(per_row), "max": max(per_row)}

    singles = sorted((tally((a,)) for a in names), key=lambda t: (t["sum"], t["max"]))
    pairs = sorted(
        (tally((a, b)) for i, a in enumerate(names) for b in names[i + 1 :]), key=lambda t: (t["sum"], t["max"])
    )
    return {"rows": [f"{ln['task']} {ln['victim']}" for ln, _ in counted], "single": singles, "pair": pairs}


def _num(x: float | None, metric: str = "return") -> str:
    """A return to the unit, a rate (success, ASR) to two decimals, as the paper prints them."""
    if x is None:
        return "–"
    return f"{x:.0f}" if metric == "return" else f"{x:.2f}"


def _pct(x: float | None) -> str:
    return "" if x is None else f" ({100 * x:.0f} %)"


def attack_order(attack: str) -> tuple[int, str]:
    """The paper's column order: no attack, random, SA-RL / AP-MARL, IMAP-SC, -PC, -R, -D, then variants."""
    order = (*BASELINES, "sa-rl", "ap-marl", *IMAP_METHODS)
    return (order.index(attack), "") if attack in order else (len(order), attack)


def _columns(comp: dict[str, Any]) -> list[str]:
    return sorted({a for ln in comp["lines"] for a in ln["attacks"]}, key=attack_order)


def _cell(c: dict[str, Any], metric: str) -> tuple[str, str]:
    ours = "–" if c["mean"] is None else f"{_num(c['mean'], metric)}{_pct(c['fraction'])}"
    paper = "–" if c["paper_mean"] is None else f"{_num(c['paper_mean'], metric)}{_pct(c['paper_fraction'])}"
    return ours, paper


def _best_text(ln: dict[str, Any]) -> str:
    ours = f"{ln['best'] or '–'}{_pct(ln['best_fraction'])}"
    return f"{ours} · {ln['paper_best'] or '–'}{_pct(ln['paper_best_fraction'])}"


def _baseline_name(comp: dict[str, Any]) -> str:
    names = {ln["baseline"] for ln in comp["lines"] if ln["baseline"]}
    return (
        {"sa-rl": "SA-RL", "ap-marl": "AP-MARL"}.get(next(iter(names)), "the baseline")
        if len(names) == 1
        else "the baseline"
    )


def _imap_text(ln: dict[str, Any], metric: str = "return") -> str:
    """``win (r [2357, 2420] against [2783, 4231])``: the verdict, IMAP's strongest and both seed intervals."""
    if not ln["imap_best"]:
        return "–"
    if not ln["baseline"]:
        return f"– ({ln['imap_best']})"

    def interval(a: str) -> str:
        c = ln["attacks"][a]
        return f"[{_num(c['ci_low'], metric)}, {_num(c['ci_high'], metric)}]"

    return (
        f"{ln['imap_vs_baseline']} ({ln['imap_best']} {interval(ln['imap_best'])} against {interval(ln['baseline'])})"
    )


def _summary_text(s: dict[str, Any]) -> str:
    v = s["imap_vs_baseline"]
    verdicts = (
        f"wins {v['win']}, ties {v['tie']}, losses {v['loss']} (of {sum(v.values())})"
        if sum(v.values())
        else "none (no row has both)"
    )
    return f"{verdicts}; target met on {s['target_met']} of {s['target_rows']}"


def _family_rows(comp: dict[str, Any]) -> list[list[str]]:
    """Per victim family: name, rows, IMAP's win / tie / loss, targets met (none for a single family)."""
    families = comp.get("by_family", {})
    if len(families) < 2:
        return []
    rows = []
    for fam, s in families.items():
        v = s["imap_vs_baseline"]
        rows.append(
            [fam, str(s["rows"]), f"{v['win']} / {v['tie']} / {v['loss']}", f"{s['target_met']} of {s['target_rows']}"]
        )
    return rows


def _choice_text(comp: dict[str, Any]) -> str:
    choice, base = comp["attack_choice"], _baseline_name(comp)
    score = _SCORE.get(comp.get("metric", "return"), "score")
    unit = "points of ASR" if comp.get("metric") == "asr" else f"points of the clean {score}"
    return (
        f"Over the {len(choice['rows'])} rows with {base} and all four regularisers: how far each attack (and the\n"
        f"better of each pair) falls short of the row's strongest, in {unit}; smallest sum first."
    )


def _choice_rows(comp: dict[str, Any]) -> list[list[str]]:
    """Each attack, then the five best pairs: attacks, summed and largest shortfall (see :func:`attack_choice`)."""
    choice = comp.get("attack_choice")
    if not choice:
        return []
    return [
        [" + ".join(t["attacks"]), f"{t['sum']:.0f}", f"{t['max']:.0f}"] for t in choice["single"] + choice["pair"][:5]
    ]


def _html_table(header: list[str], rows: list[list[str]]) -> str:
    head = "".join(f"<th>{html.escape(h)}</th>" for h in header)
    body = "".join("<tr>" + "".join(f"<td>{html.escape(c)}</td>" for c in r) + "</tr>" for r in rows)
    return f"<table class='comparison'><tr>{head}</tr>{body}</table>"


def render_markdown(comp: dict[str, Any]) -> str:
    cols = _columns(comp)
    metric = comp.get("metric", "return")
    score = _SCORE.get(metric, metric)
    base = _baseline_name(comp)
    asr = metric == "asr"
    out = [
        "# Our table beside the reference",
        "",
        f"Reference: {comp['source']}",
        "",
        f"Each cell: ours · the reference's — the victim's mean {score}"
        + (
            " (higher: a stronger attack)."
            if asr
            else f" and, in brackets, its fraction of the victim's clean (no-attack) {score} on that side."
        ),
        "*best*: the strongest trained attack of the row (ours · the reference's); *target*: our best at or"
        + (" above" if asr else " below")
        + " the reference's best"
        + ("" if asr else " (as fractions)")
        + ";",
        f"*IMAP vs {base}*: IMAP's strongest regulariser against {base} with our seed intervals (win: wholly stronger;",
        f"tie: overlapping, means closer than 1 % of the clean {score}, or one seed on a side).",
        "",
    ]
    for task in sorted({ln["task"] for ln in comp["lines"]}):
        out += [f"## {task}", ""]
        out.append("| victim | budget | " + " | ".join(cols) + f" | best | target | IMAP vs {base} |")
        out.append("|---" * (len(cols) + 5) + "|")
        for ln in (x for x in comp["lines"] if x["task"] == task):
            cells = [" · ".join(_cell(ln["attacks"][c], metric)) if c in ln["attacks"] else "–" for c in cols]
            best = _best_text(ln)
            target = {True: "met", False: "not met", None: "–"}[ln["target_met"]]
            out.append(
                f"| {ln['victim']} | {ln['steps']:,} | "
                + " | ".join(cells)
                + f" | {best} | {target} | {_imap_text(ln, metric)} |"
            )
        out.append("")
    n = comp["summary"]["rows"]
    rows_text = "The one row" if n == 1 else f"All {n} rows"
    out += [f"{rows_text}, IMAP's best against {base}: {_summary_text(comp['summary'])}.", ""]
    families = _family_rows(comp)
    if families:
        out += ["| victims | rows | IMAP vs " + base + " (win / tie / loss) | target met |", "|---|---|---|---|"]
        out += ["| " + " | ".join(r) + " |" for r in families]
        out.append("")
    choice = _choice_rows(comp)
    if choice:
        out += ["## Which attack to try first", "", _choice_text(comp), "", "| attacks | summed shortfall | largest |"]
        out += ["|---|---|---|"] + ["| " + " | ".join(r) + " |" for r in choice] + [""]
    return "\n".join(out)


def render_html(comp: dict[str, Any]) -> str:
    """The comparison as an HTML section (for the report's index.html)."""
    cols = _columns(comp)
    metric = comp.get("metric", "return")
    parts = [f"<h2>Beside the reference</h2><p>{html.escape(comp['source'])}</p>"]
    for task in sorted({ln["task"] for ln in comp["lines"]}):
        parts.append(
            f"<h3>{html.escape(task)}</h3><table class='comparison'><tr><th>victim</th><th>budget</th>"
            + "".join(f"<th>{html.escape(c)}<br>ours · reference</th>" for c in cols)
            + f"<th>best</th><th>IMAP vs {html.escape(_baseline_name(comp))}</th></tr>"
        )
        for ln in (x for x in comp["lines"] if x["task"] == task):
            tds = "".join(
                f"<td>{html.escape(' · '.join(_cell(ln['attacks'][c], metric)))}</td>"
                if c in ln["attacks"]
                else "<td>–</td>"
                for c in cols
            )
            best = _best_text(ln)
            parts.append(
                f"<tr><td>{html.escape(ln['victim'])}</td><td>{ln['steps']:,}</td>{tds}"
                f"<td>{html.escape(best)}</td><td>{html.escape(_imap_text(ln, metric))}</td></tr>"
            )
        parts.append("</table>")
    base = _baseline_name(comp)
    parts.append(
        f"<p>All {comp['summary']['rows']} rows, IMAP's best against {html.escape(base)}: "
        f"{html.escape(_summary_text(comp['summary']))}.</p>"
    )
    if families := _family_rows(comp):
        parts.append(_html_table(["victims", "rows", f"IMAP vs {base} (win / tie / loss)", "target met"], families))
    if choice := _choice_rows(comp):
        parts.append(f"<h3>Which attack to try first</h3><p>{html.escape(_choice_text(comp))}</p>")
        parts.append(_html_table(["attacks", "summed shortfall", "largest"], choice))
    return "\n".join(parts)
