"""A study's records: the small files of finished cells worth committing (and an unfinished cell's checkpoint,
to resume elsewhere), copied out of study folders and back into a study by its ``reuse``."""

from __future__ import annotations

import os
import shutil
import tempfile
from pathlib import Path

from ..errors import ImapError
from ..io import atomic_write_bytes, refuse_symlink
from ..rundir import METRICS_GZ, compressed_metrics
from .spec import Cell


def _reuse_cell(cell: Cell, folders: tuple[Path, ...], run_dir: Path) -> bool:
    """Copy a run of exactly this cell (same name, same settings) from ``folders`` into ``run_dir``: a finished
    record (:data:`RECORD_FILES`) if there is one, else an unfinished cell's checkpoint (:data:`RESUME_FILES`),
    which the sweep then resumes. True if one was copied; a cell already started here is left alone."""
    if (run_dir / "config.json").exists():
        return False
    for files, finished in ((RECORD_FILES, True), (RESUME_FILES, False)):
        for folder in folders:
            for candidate in (folder / "runs" / cell.name, folder / cell.name):
                if _is_copy_of(candidate, cell, files, finished):
                    _copy_whole(candidate, files, run_dir)
                    return True
    return False


def _is_copy_of(candidate: Path, cell: Cell, files: tuple[str, ...], finished: bool) -> bool:
    import json

    from ..algo.config import AttackConfig

    if not all((candidate / f).is_file() if not finished else _has(candidate, f) for f in files):
        return False
    _no_links(candidate, files)  # a reused record is copied into the study: never a link's target
    if not finished and (candidate / "evaluation.json").exists():
        return False
    try:
        have = AttackConfig.from_dict(json.loads((candidate / "config.json").read_text())["config"]).to_dict()
    except (OSError, ValueError, KeyError, TypeError):
        return False
    return have == cell.config.to_dict()


def _copy_whole(source: Path, files: tuple[str, ...], run_dir: Path) -> None:
    if run_dir.exists():  # an empty folder (a cell that never started): replaced whole
        if any(run_dir.iterdir()):
            return
        run_dir.rmdir()
    tmp = Path(tempfile.mkdtemp(dir=run_dir.parent, prefix=f".{run_dir.name}.", suffix=".tmp"))
    try:
        for name in files:
            if name == "metrics.csv" and not (source / name).is_file():  # a record's compressed metrics
                name = METRICS_GZ
            shutil.copyfile(source / name, tmp / name)
        os.rename(tmp, run_dir)  # all or nothing: a half-copied run never looks like a cell
    finally:
        shutil.rmtree(tmp, ignore_errors=True)


#: The small files of a finished run that are worth keeping in a repository (no checkpoint, no TensorBoard);
#: a record keeps the metrics gzip-compressed (``metrics.csv.gz``, see :func:`rundir.compressed_metrics`).
RECORD_FILES = ("config.json", "metrics.csv", "evaluation.json", "adversary.pt")
OPTIONAL_RECORD_FILES = ("search.json",)
"""Kept with a record where the run has them: a worst-case search's trials (:mod:`.search`)."""
#: What an unfinished cell needs to resume elsewhere (its adversary snapshots, if it takes any, stay behind).
RESUME_FILES = ("config.json", "metrics.csv", "checkpoint.pt", "checkpoint.json")


def _no_links(run: Path, files: tuple[str, ...]) -> None:
    """An ImapError if the run directory or one of its ``files`` is a symbolic link (a record copies files into a
    folder meant to be committed: never the target of a link)."""
    refuse_symlink(run, "run directory")
    for name in (*files, METRICS_GZ):
        refuse_symlink(run / name, "record file")


def _has(run: Path, name: str) -> bool:
    """``run`` holds file ``name`` (the metrics as a run writes them or as a record keeps them)."""
    return (run / name).is_file() or name == "metrics.csv" and (run / METRICS_GZ).is_file()


def copy_records(sources: list[Path], dest: Path, *, unfinished: bool = False) -> list[Path]:
    """Copy the finished runs under ``sources`` (study folders or run directories) into ``dest/<run name>/``
    as records: config, metrics, evaluation and the final adversary. A record replays its evaluation
    (``imap-rl evaluate --adversary``) and feeds ``imap-rl report``; an existing record is left as it is.

    With ``unfinished``, also the last checkpoint of each unfinished run that has one (:data:`RESUME_FILES`,
    replacing an older copy), so that a study's ``reuse`` resumes it on another machine; when the run later
    finishes, its record replaces the checkpoint."""
    import json

    from .report import find_runs

    if Path(dest).exists() and not Path(dest).is_dir():
        raise ImapError(f"--out {dest} is a file, not a folder")
    runs, open_runs = find_runs(sources)
    for run in runs:  # every source checked before anything is written
        _no_links(run.path, RECORD_FILES + OPTIONAL_RECORD_FILES)
    written = []
    for run in runs:
        target = Path(dest) / run.path.name
        if (target / "evaluation.json").exists():
            continue
        missing = [f for f in RECORD_FILES if not _has(run.path, f)]
        if missing:
            raise ImapError(f"{run.path} lacks {', '.join(missing)}; not a finished run")
        for name in RECORD_FILES:
            if name == "metrics.csv":
                atomic_write_bytes(target / METRICS_GZ, compressed_metrics(run.path))
            else:
                atomic_write_bytes(target / name, (run.path / name).read_bytes())
        for name in OPTIONAL_RECORD_FILES:
            if (run.path / name).is_file():
                atomic_write_bytes(target / name, (run.path / name).read_bytes())
        # a checkpoint copied earlier is not needed now, nor the uncompressed metrics it came with
        for name in sorted(set(RESUME_FILES) - set(RECORD_FILES) | {"metrics.csv"}):
            (target / name).unlink(missing_ok=True)
        written.append(target)
    if not unfinished:
        return written

    def update(d: Path) -> int:
        try:
            return int(json.loads((d / "checkpoint.json").read_text())["update"])
        except (OSError, ValueError, KeyError, TypeError):
            return -1

    for path in open_runs:
        target = Path(dest) / path.name
        if not all((path / f).is_file() for f in RESUME_FILES) or (target / "evaluation.json").exists():
            continue
        _no_links(path, RESUME_FILES)
        if update(target) >= update(path):
            continue
        for name in RESUME_FILES:  # checkpoint.json last: a copy counts once it is there
            if name != "checkpoint.json":
                atomic_write_bytes(target / name, (path / name).read_bytes())
        atomic_write_bytes(target / "checkpoint.json", (path / "checkpoint.json").read_bytes())
        written.append(target)
    return written
