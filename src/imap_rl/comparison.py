"""A published table beside ours (``imap-rl report --reference FILE``).

For every task × victim × budget of our table that the reference also has: each attack's victim return,
absolute and as a fraction of the victim's clean return, ours and the reference's (clean returns differ
between the reference's simulator and ours, so the fractions are what compare); the strongest attack of
each side; whether ours reaches the reference's strongest fraction; and IMAP's strongest regulariser
against SA-RL with our seed intervals (``win``: its interval lies wholly below SA-RL's, ``loss``: wholly
above, else ``tie``; also ``tie`` when the two means are closer than 1 % of the clean return).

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

from .errors import ImapError

#: IMAP's regularisers (an attack ``pc+br`` counts as IMAP-PC with BR).
IMAP_METHODS = ("sc", "pc", "r", "d")
BASELINES = ("none", "random")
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


def _method(attack: str) -> str:
    return attack.split("+", 1)[0]


def _fraction(value: float | None, clean: float | None) -> float | None:
    if value is None or clean is None or clean == 0:
        return None
    return value / clean


def compare(rows: list[Any], ref: Reference) -> dict[str, Any]:
    """The comparison of our report rows (:class:`imap_rl.report.Row`) with ``ref`` (JSON-ready)."""
    lines = []
    rows = [r for r in rows if r.metric == ref.metric]  # a return is never set beside a success rate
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
                "fraction": _fraction(row.mean if row else None, clean),
                "paper_mean": p[0] if p else None,
                "paper_std": p[1] if p else None,
                "paper_fraction": _fraction(p[0] if p else None, paper_clean),
            }
        trained = {a: r for a, r in ours.items() if a not in BASELINES}
        paper_trained = {a: v[0] for a, v in paper.items() if a not in BASELINES}
        best = min(trained, key=lambda a: trained[a].mean) if trained else None
        paper_best = min(paper_trained, key=lambda a: paper_trained[a]) if paper_trained else None
        imap = {a: r for a, r in trained.items() if _method(a) in IMAP_METHODS}
        imap_best = min(imap, key=lambda a: imap[a].mean) if imap else None
        verdict = None
        if imap_best is not None and "sa-rl" in trained:
            i, s = imap[imap_best], trained["sa-rl"]
            if clean is not None and abs(i.mean - s.mean) < TIE_FRACTION * abs(clean):
                verdict = "tie"  # apart by less than 1 % of the clean return: level whatever the intervals
            else:
                verdict = "win" if i.ci_high < s.ci_low else "loss" if i.ci_low > s.ci_high else "tie"
        best_fraction = _fraction(trained[best].mean, clean) if best else None
        paper_best_fraction = _fraction(paper_trained[paper_best], paper_clean) if paper_best else None
        lines.append(
            {
                "task": task,
                "victim": victim,
                "steps": steps,
                "clean": clean,
                "paper_clean": paper_clean,
                "attacks": attacks,
                "best": best,
                "best_fraction": best_fraction,
                "paper_best": paper_best,
                "paper_best_fraction": paper_best_fraction,
                "target_met": None
                if best_fraction is None or paper_best_fraction is None
                else best_fraction <= paper_best_fraction,
                "imap_best": imap_best,
                "imap_vs_sa_rl": verdict,
            }
        )
    verdicts = [ln["imap_vs_sa_rl"] for ln in lines]
    targets = [ln["target_met"] for ln in lines if ln["target_met"] is not None]
    return {
        "format": "imap-rl/comparison",
        "version": 1,
        "source": ref.source,
        "metric": ref.metric,
        "reference_steps": ref.steps,
        "lines": lines,
        "summary": {
            "imap_vs_sa_rl": {k: verdicts.count(k) for k in ("win", "tie", "loss")},
            "target_met": sum(targets),
            "target_rows": len(targets),
        },
    }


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


def render_markdown(comp: dict[str, Any]) -> str:
    cols = _columns(comp)
    metric = comp.get("metric", "return")
    score = _SCORE.get(metric, metric)
    out = [
        "# Our table beside the reference",
        "",
        f"Reference: {comp['source']}",
        "",
        f"Each cell: ours · the reference's — the victim's mean {score} and, in brackets, its fraction of the",
        f"victim's clean (no-attack) {score} on that side. *best*: the strongest trained attack of the row",
        "(ours · the reference's); *target*: our best fraction at or below the reference's best; *IMAP vs SA-RL*:",
        "IMAP's strongest regulariser against SA-RL with our seed intervals (win: wholly below; tie: overlapping,",
        f"or means closer than 1 % of the clean {score}).",
        "",
    ]
    for task in sorted({ln["task"] for ln in comp["lines"]}):
        out += [f"## {task}", ""]
        out.append("| victim | budget | " + " | ".join(cols) + " | best | target | IMAP vs SA-RL |")
        out.append("|---" * (len(cols) + 5) + "|")
        for ln in (x for x in comp["lines"] if x["task"] == task):
            cells = [" · ".join(_cell(ln["attacks"][c], metric)) if c in ln["attacks"] else "–" for c in cols]
            best = _best_text(ln)
            target = {True: "met", False: "not met", None: "–"}[ln["target_met"]]
            imap = f"{ln['imap_vs_sa_rl'] or '–'} ({ln['imap_best']})" if ln["imap_best"] else "–"
            out.append(
                f"| {ln['victim']} | {ln['steps']:,} | " + " | ".join(cells) + f" | {best} | {target} | {imap} |"
            )
        out.append("")
    s = comp["summary"]
    v = s["imap_vs_sa_rl"]
    out += [
        f"IMAP's best against SA-RL over the {sum(v.values())} rows with both: wins {v['win']}, ties {v['tie']}, "
        f"losses {v['loss']}.",
        f"Target (our best fraction ≤ the reference's best): met on {s['target_met']} of {s['target_rows']} rows.",
        "",
    ]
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
            + "<th>best</th><th>IMAP vs SA-RL</th></tr>"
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
                f"<td>{html.escape(best)}</td><td>{html.escape(str(ln['imap_vs_sa_rl'] or '–'))}</td></tr>"
            )
        parts.append("</table>")
    return "\n".join(parts)
