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

The package: :mod:`.collect` reads the runs, :mod:`.stats` makes the numbers, :mod:`.table` shapes them (and
names the follow-ups), :mod:`.render` and :mod:`.figures` write them.
"""

from __future__ import annotations

import json
from collections import defaultdict
from collections.abc import Iterable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from ...errors import ImapError
from ...io import atomic_write_bytes, atomic_write_json
from ...rundir import slug
from .. import comparison
from .collect import Run, find_runs, label_variants
from .figures import _curves, plot_group, render_video
from .render import render_csv, render_follow_ups, render_html, render_latex, render_markdown
from .stats import BOOTSTRAP_RESAMPLES, Row, bootstrap_ci, build_rows
from .table import ATTACK_ORDER, _best, _groups, _steps_text, _table, follow_ups, group_title

__all__ = [
    "ATTACK_ORDER",
    "BOOTSTRAP_RESAMPLES",
    "FILES",
    "Report",
    "Row",
    "Run",
    "bootstrap_ci",
    "build_rows",
    "find_runs",
    "follow_ups",
    "group_title",
    "label_variants",
    "plot_group",
    "render_csv",
    "render_follow_ups",
    "render_html",
    "render_latex",
    "render_markdown",
    "render_video",
    "report",
]


FILES = ("table.md", "table.csv", "table.json", "table.tex", "index.html")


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
