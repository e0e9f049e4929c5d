"""``imap-rl sweep``, ``report`` and ``records``: many attacks at once."""

from __future__ import annotations

from pathlib import Path

import typer
from rich.table import Table

from .. import offscreen  # noqa: F401 — before anything imports mujoco
from ..errors import ImapError
from .app import _StudyProgress, app, console, resume_hint, same_command, say, user_errors


@app.command()
@user_errors
def sweep(
    spec: Path = typer.Argument(
        ...,
        help="Study spec (TOML): [study] name, tasks, victims, attacks, seeds, steps; "
        "[options] shared AttackConfig fields.",
    ),
    dir: Path = typer.Option(
        ...,
        "--dir",
        help="Study folder: every cell is an attack run directory in "
        "DIR/runs/<cell>; rerun the same command to resume.",
    ),
    backend: str = typer.Option(
        "ray", help="ray (embedded on this machine, or --address of a cluster) or local (a process pool)."
    ),
    address: str | None = typer.Option(
        None, help="Ray cluster address HOST:PORT (default: start Ray on this machine)."
    ),
    cpus_per_cell: float = typer.Option(
        1.0, help="CPUs each cell asks for (Ray resources; local: cells side by side = CPUs / this)."
    ),
    parallel: int | None = typer.Option(None, help="Cells side by side (default: CPUs / --cpus-per-cell)."),
    only: list[str] = typer.Option(
        [],
        "--only",
        help="Run only the cells whose names match this shell pattern (repeatable), e.g. "
        "--only 'point-umaze-*' for one row; --dry-run lists the names.",
    ),
    dry_run: bool = typer.Option(False, "--dry-run", help="Check the spec and list its cells; run nothing."),
) -> None:
    """Run a robustness study: every task × victim × attack × seed × budget of SPEC as one attack run each."""
    from ..studies.spec import StudySpec
    from ..studies.study import run_study, select_cells

    study = StudySpec.from_toml(spec)
    if dry_run:
        cells = select_cells(study.cells(), tuple(only))
        for c in cells:
            console.print(c.name, highlight=False)
        console.print(f"{len(cells)} cells")
        return
    show = _StudyProgress()
    resume_hint(same_command())  # finished cells are kept, running ones resume from their checkpoints
    try:
        result = run_study(
            study,
            dir,
            backend=backend,
            address=address,
            cpus_per_cell=cpus_per_cell,
            parallel=parallel,
            progress=show,
            only=tuple(only),
        )
    finally:
        show.close()
    table = Table(title=f"study {study.name} · {dir}")
    for col in ("cell", "status", "minutes", "error"):
        table.add_column(col, overflow="fold")
    for o in result.outcomes:
        colour = {"failed": "red", "done": "green"}.get(o.status, "")
        table.add_row(
            o.name,
            f"[{colour}]{o.status}[/]" if colour else o.status,
            f"{o.seconds / 60:.1f}" if o.seconds else "",
            o.error or "",
        )
    console.print(table)
    if result.failed:
        raise ImapError(
            f"{len(result.failed)} of {len(result.outcomes)} cells failed (listed above); the others "
            "are kept: fix the cause and run the same command again"
        )


@app.command()
@user_errors
def report(
    paths: list[Path] = typer.Argument(
        ..., help="Study folders (imap-rl sweep --dir), attack run directories, or folders of them."
    ),
    out: Path = typer.Option(
        ..., help="Report folder: table.md/.csv/.json/.tex, curves-*.png, bars-*.png, videos/, index.html."
    ),
    videos: bool = typer.Option(
        True, "--videos/--no-videos", help="Render one episode per victim under its strongest attack (GIF)."
    ),
    reference: Path | None = typer.Option(
        None,
        help="A published table (JSON, imap_rl.studies.comparison) to set beside ours: writes comparison.md/.json "
        "and a section of index.html (e.g. experiments/dense-zoo/paper.json).",
    ),
) -> None:
    """The paper-style table (victim rows × attack columns, mean over seeds with bootstrap 95 % intervals), curves and
    one HTML page."""
    from ..studies.report import report as make_report

    rep = make_report(paths, out, videos=videos, reference=reference)
    console.print((out / "table.md").read_text(), highlight=False, markup=False)
    if reference is not None:
        console.print((out / "comparison.md").read_text(), highlight=False, markup=False)
    if rep.unfinished:
        say(f"{len(rep.unfinished)} unfinished runs left out (listed in table.md)", err=True)
    say(f"wrote {len(rep.files)} files to {out} (open {out / 'index.html'})")


@app.command()
@user_errors
def records(
    paths: list[Path] = typer.Argument(..., help="Study folders or attack run directories."),
    out: Path = typer.Option(..., help="Folder to copy the records into (one folder per run)."),
    unfinished: bool = typer.Option(
        False,
        "--unfinished",
        help="Also copy each unfinished run's last checkpoint, so that a study's reuse resumes it on another "
        "machine (commit these at most once per stretch of work; its record replaces it when it finishes).",
    ),
) -> None:
    """Copy finished runs' small records (config, metrics, evaluation, adversary; no checkpoints) to commit them."""
    from ..studies.records import copy_records

    written = copy_records(paths, out, unfinished=unfinished)
    size = sum(f.stat().st_size for d in written for f in d.iterdir())
    say(f"copied {len(written)} records ({size / 1e6:.1f} MB) into {out}")
