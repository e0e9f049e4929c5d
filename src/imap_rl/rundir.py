"""The run directory of an attack: every file an attack writes, and how it is read back.

::

    RUN_DIR/
      config.json           format marker, full AttackConfig, victim, library versions
      metrics.csv           one row per PPO update (see trainer.METRIC_FIELDS); a committed record
                            keeps it to 6 significant digits, gzip-compressed, as metrics.csv.gz
      tb/                   the same metrics as TensorBoard events
      checkpoint.pt         the latest resumable state (atomic; weights_only-loadable)
      snapshots/            adversary-<step>.pt every `snapshot_every` updates
      adversary.pt          the final adversary
      evaluation.json       the victim under no attack, random noise and the adversary

Every file is replaced atomically (temporary file + rename), so a run killed at any
moment leaves either the previous or the new version, never a torn one. ``metrics.csv``
is appended row by row; on resume it is cut back to the rows of the checkpoint.
"""

from __future__ import annotations

import csv
import gzip
import io
import json
import os
import time
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path
from typing import Any

import numpy as np
import torch

from .errors import ImapError
from .io import atomic_write_bytes, atomic_write_json

RUN_FORMAT = "imap-rl/attack-run"
CHECKPOINT_FORMAT = "imap-rl/checkpoint"
VERSION = 1


class RunDir:
    def __init__(self, path: Path, config: dict[str, Any] | None = None):
        self.path = Path(path)
        self.config = config
        """The settings of ``config.json`` as this process read or wrote them: each checkpoint records them, and a
        resume whose ``config.json`` says otherwise is refused (:meth:`load_checkpoint`)."""

    config_path = property(lambda self: self.path / "config.json")
    metrics_path = property(lambda self: self.path / "metrics.csv")
    metrics_gz_path = property(lambda self: self.path / METRICS_GZ)
    """A record's metrics (:func:`compressed_metrics`): read where the run's own ``metrics.csv`` is absent."""
    checkpoint_path = property(lambda self: self.path / "checkpoint.pt")
    checkpoint_info_path = property(lambda self: self.path / "checkpoint.json")
    """Written beside every checkpoint: a resume then knows a checkpoint existed."""
    adversary_path = property(lambda self: self.path / "adversary.pt")
    evaluation_path = property(lambda self: self.path / "evaluation.json")
    tb_path = property(lambda self: self.path / "tb")
    snapshots_path = property(lambda self: self.path / "snapshots")

    @classmethod
    def create(cls, path: Path, header: dict[str, Any]) -> RunDir:
        path = Path(path)
        if path.exists() and (not path.is_dir() or any(p.name != ".lock" for p in path.iterdir())):
            raise ImapError(
                f"run directory {path} already exists and is not empty; use --resume {path} "
                "to continue it or choose another --run-dir"
            )
        run = cls(path, header.get("config"))
        atomic_write_json(run.config_path, {"format": RUN_FORMAT, "version": VERSION, **header})
        return run

    @classmethod
    def open(cls, path: Path) -> tuple[RunDir, dict[str, Any]]:
        run = cls(Path(path))
        if not run.path.is_dir():
            raise ImapError(f"--resume: {run.path} is not a directory")
        try:
            header = json.loads(run.config_path.read_text())
        except FileNotFoundError:
            raise ImapError(f"--resume: {run.path} is not an imap-rl run (no config.json)") from None
        except (OSError, json.JSONDecodeError) as exc:
            raise ImapError(f"--resume: cannot read {run.config_path}: {exc}") from exc
        if not isinstance(header, dict) or header.get("format") != RUN_FORMAT:
            raise ImapError(f"--resume: {run.path} is not an imap-rl attack run (config.json has another format)")
        if header.get("version", 0) > VERSION:
            raise ImapError(f"--resume: run format version {header['version']} is newer than this imap-rl ({VERSION})")
        run.config = header.get("config")
        return run, header

    def check_settings(self, recorded: Any, what: str) -> None:
        """Refuse to go on when ``recorded`` (the settings a checkpoint or evaluation was made with) is not
        ``config.json``'s: an edited config would mix settings within one run."""
        if recorded is None or self.config is None or recorded == self.config:
            return
        changed = sorted(k for k in set(recorded) | set(self.config) if recorded.get(k) != self.config.get(k))
        detail = ", ".join(f"{k}: {recorded.get(k)!r} → {self.config.get(k)!r}" for k in changed[:4])
        raise ImapError(
            f"--resume: {self.config_path} was changed after {what} ({detail}); restore it — a run keeps its "
            "settings (start a new run for others)"
        )

    lock_path = property(lambda self: self.path / ".lock")

    @contextmanager
    def lock(self) -> Iterator[None]:
        """Hold the run directory for this process: a second process (another ``attack --resume``, a
        second sweep) fails at once, naming the holder. The lock is the kernel's (``flock``), so
        it is released when the holder ends, however it ends."""
        from .io import exclusive_lock

        self.path.mkdir(parents=True, exist_ok=True)
        with exclusive_lock(self.lock_path, f"run directory {self.path}"):
            self._remove_stale_staging()
            yield

    def _remove_stale_staging(self) -> None:
        """Delete the staging files (``.NAME.*.tmp``, :func:`imap_rl.io.atomic_write_bytes`) a killed writer left:
        the lock is held, so no writer is alive to finish them (a checkpoint's can be hundreds of MB)."""
        for folder in (self.path, self.path / "snapshots"):
            for stale in folder.glob(".*.tmp") if folder.is_dir() else ():
                stale.unlink(missing_ok=True)

    def is_locked(self) -> bool:
        """Whether a process holds this run directory now (see :meth:`lock`)."""
        import fcntl

        try:
            fd = os.open(self.lock_path, os.O_RDONLY)
        except OSError:
            return False
        try:
            fcntl.flock(fd, fcntl.LOCK_SH | fcntl.LOCK_NB)
            return False
        except BlockingIOError:
            return True
        finally:
            os.close(fd)

    # ------------------------------------------------------------- checkpoint
    def save_checkpoint(self, state: dict[str, Any]) -> None:
        buf = io.BytesIO()
        payload = {"format": CHECKPOINT_FORMAT, "version": VERSION, "state": _tensors(state)}
        if self.config is not None:  # the settings it was made with, checked on resume
            payload["config"] = json.dumps(self.config, sort_keys=True)
        torch.save(payload, buf)
        atomic_write_bytes(self.checkpoint_path, buf.getvalue())
        # beside it, what a resume must find: a checkpoint that vanishes is then reported, not restarted from zero
        atomic_write_json(
            self.checkpoint_info_path, {"update": int(state.get("update", 0)), "step": int(state.get("step", 0))}
        )

    def load_checkpoint(self) -> dict[str, Any] | None:
        if not self.checkpoint_path.exists():
            return None
        try:
            d = torch.load(self.checkpoint_path, map_location="cpu", weights_only=True)
        except Exception as exc:  # torch raises several types for corrupt files
            first = (str(exc).splitlines() or [type(exc).__name__])[0].split(". ")[0]
            raise ImapError(
                f"--resume: checkpoint {self.checkpoint_path} is unreadable (damaged, or not a checkpoint): {first}"
            ) from exc
        if not isinstance(d, dict) or d.get("format") != CHECKPOINT_FORMAT or not isinstance(d.get("state"), dict):
            raise ImapError(f"--resume: {self.checkpoint_path} is not an imap-rl checkpoint")
        if isinstance(d.get("config"), str):
            self.check_settings(json.loads(d["config"]), f"its checkpoint {self.checkpoint_path.name} was written")
        return d["state"]

    # ---------------------------------------------------------------- metrics
    def append_metrics(self, row: dict[str, Any], fields: tuple[str, ...]) -> None:
        new = not self.metrics_path.exists()
        with self.metrics_path.open("a", newline="") as f:
            w = csv.DictWriter(f, fieldnames=fields)
            if new:
                w.writeheader()
            w.writerow({k: row.get(k) for k in fields})
            f.flush()

    def truncate_metrics(self, last_update: int, fields: tuple[str, ...]) -> None:
        """Keep the rows up to ``last_update``; a torn last line from a kill is dropped, and a
        file written with other columns (an older imap-rl) is rewritten with ``fields``."""
        if not self.metrics_path.exists():
            return
        rows = []
        try:
            with self.metrics_path.open(newline="") as f:
                reader = csv.DictReader(f)
                if reader.fieldnames is not None and "update" not in reader.fieldnames:
                    raise ImapError(
                        f"{self.metrics_path} is damaged (its header has no 'update' column); "
                        "restore it, or move the run aside to start afresh"
                    )
                for r in reader:
                    torn = None in r or None in r.values()  # too many or too few cells
                    try:
                        if torn or int(r["update"]) > last_update:
                            break
                    except (TypeError, ValueError):
                        break
                    rows.append(r)
        except (UnicodeDecodeError, csv.Error) as exc:
            raise ImapError(f"{self.metrics_path} is damaged ({exc}); restore it, or move the run aside") from exc
        if [int(r["update"]) for r in rows] != list(range(1, len(rows) + 1)) or len(rows) < last_update:
            raise ImapError(
                f"{self.metrics_path} does not hold updates 1…{last_update} once each (the checkpoint's); "
                "rows were lost or changed: restore it, or move the run aside to start afresh"
            )
        buf = io.StringIO()
        w = csv.DictWriter(buf, fieldnames=fields)
        w.writeheader()
        w.writerows({k: r.get(k, "") for k in fields} for r in rows)
        atomic_write_bytes(self.metrics_path, buf.getvalue().encode())

    def read_metrics(self) -> list[dict[str, float]]:
        path = self.metrics_path if self.metrics_path.exists() else self.metrics_gz_path
        if not path.exists():
            return []
        try:
            text = gzip.decompress(path.read_bytes()).decode() if path.suffix == ".gz" else path.read_text()
            return [
                {k: float(v) if v not in ("", None) else float("nan") for k, v in r.items() if k is not None}
                for r in csv.DictReader(io.StringIO(text, newline=""))
            ]
        except (ValueError, TypeError, UnicodeDecodeError, csv.Error, OSError, EOFError) as exc:
            raise ImapError(f"{path} is damaged: {exc}") from exc


METRICS_GZ = "metrics.csv.gz"


RECORD_DIGITS = 6
"""Significant digits a record keeps of each non-integer metric (integers, such as steps, stay exact)."""


def _thin(value: str) -> str:
    try:
        x = float(value)
    except ValueError:
        return value
    if not np.isfinite(x) or (x.is_integer() and abs(x) < 2**53):
        return value
    return f"{x:.{RECORD_DIGITS}g}"


def compressed_metrics(run: Path) -> bytes:
    """``run``'s metrics as a record keeps them: ``metrics.csv`` with every non-integer value to
    :data:`RECORD_DIGITS` significant digits, gzip-compressed without a time stamp (the same rows give the same
    bytes); or the run's ``metrics.csv.gz`` as it is."""
    run = Path(run)
    if not (run / "metrics.csv").is_file():
        return (run / METRICS_GZ).read_bytes()
    buf = io.StringIO()
    writer = csv.writer(buf, lineterminator="\n")
    with (run / "metrics.csv").open(newline="") as f:
        for i, row in enumerate(csv.reader(f)):
            writer.writerow(row if i == 0 else [_thin(v) for v in row])
    return gzip.compress(buf.getvalue().encode(), compresslevel=9, mtime=0)


def slug(text: str) -> str:
    """A file-name-safe form of a task or victim spec."""
    import re

    return re.sub(r"[^A-Za-z0-9.-]+", "-", text).strip("-")[:60]


def default_run_path(task: str, victim: str | None, method: str, schedule: str, seed: int) -> Path:
    stamp = time.strftime("%Y%m%d-%H%M%S")
    return Path("runs") / "attack" / f"{stamp}-{task}-{slug(victim or 'default')}-{method}-{schedule}-s{seed}"


def _tensors(obj: Any) -> Any:
    """``obj`` with every numpy array (and numpy scalar) as a torch tensor (or Python number), so that the
    checkpoint loads with ``weights_only=True``; readers take either back with ``np.asarray``."""
    if isinstance(obj, np.ndarray):
        return torch.from_numpy(np.ascontiguousarray(obj))
    if isinstance(obj, np.generic):
        return obj.item()
    if isinstance(obj, dict):
        return {k: _tensors(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return type(obj)(_tensors(v) for v in obj)
    return obj
