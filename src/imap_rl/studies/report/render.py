"""The report's text files: Markdown, LaTeX, CSV, and the HTML page that shows them all."""

from __future__ import annotations

import csv
import html
import io
import json
from pathlib import Path
from typing import Any

from .collect import Run, _percent
from .stats import Row
from .table import _best, _fmt, _groups, _steps_text, _table, group_title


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
