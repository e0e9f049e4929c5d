"""Robustness studies: a grid of attacks (tasks × victims × attacks × seeds × budgets) run as cells.

A study is written as TOML (``imap-rl sweep SPEC.toml --dir STUDY_DIR``)::

    [study]
    name = "smoke"
    tasks = ["hopper"]
    victims = ["builtin:hopper", "zoo:PPO/{task}"]   # {task}: each task's name (a sparse task: its dense task's)
    attacks = ["sa-rl", "pc", "pc+br"]               # METHOD or METHOD+SCHEDULE
    seeds = [0, 1]
    steps = [50000]

    [[study.extra]]      # more cells in the same study: a grid of its own (seeds, steps: the study's if unset)
    tasks = ["hopper"]
    victims = ["zoo:SA-PPO/{task}"]
    attacks = ["d+br"]
    seeds = [2]

    [options]            # any AttackConfig field, shared by every cell
    envs = 16
    [options.ppo]        # PPOConfig fields
    minibatch = 512

Every cell is an ordinary attack run directory, ``STUDY_DIR/runs/<cell name>``, whose name
is a function of the cell alone (:func:`cell_name`). Running the same command again skips
finished cells (their ``evaluation.json``) and resumes unfinished ones from their last
checkpoint, so killing the driver or a worker loses at most the work since that checkpoint.
A cell that fails is reported with its error and does not stop the others.

Backends: ``ray`` (one Ray task per cell calling :func:`imap_rl.attack.attack`; an embedded
Ray on this machine, or an existing cluster by address) and ``local`` (a process pool).

The spec and its cells are :mod:`.spec`; records and ``reuse`` are :mod:`.records`; this module runs the cells.
"""

from __future__ import annotations

import fnmatch
import os
import time
import traceback
from collections.abc import Callable, Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from ..errors import ImapError
from ..io import atomic_write_bytes, atomic_write_json
from ..rundir import RunDir
from .records import _reuse_cell
from .spec import Cell, StudySpec

STUDY_FORMAT = "imap-rl/study"
BACKENDS: tuple[str, ...] = ("ray", "local")

# ------------------------------------------------------------------ running


@dataclass
class CellOutcome:
    """What became of one cell in one sweep."""

    name: str
    status: str
    """``done`` (finished now or before), ``failed`` or ``skipped`` (finished before this sweep)."""
    seconds: float = 0.0
    error: str | None = None


@dataclass
class StudyResult:
    """The outcome of :func:`run_study`."""

    study_dir: Path
    outcomes: list[CellOutcome]

    @property
    def failed(self) -> list[CellOutcome]:
        return [o for o in self.outcomes if o.status == "failed"]


def run_cell(name: str, config: dict[str, Any], run_dir: str) -> CellOutcome:
    """Run (or resume, or skip) one cell; never raises: a failure comes back with its message.

    This is the function a Ray task or a pool worker executes (a library call, not a shell-out)."""
    from ..algo.config import AttackConfig
    from ..attack import attack
    from ..progress import cell_logger

    t0 = time.perf_counter()
    path = Path(run_dir)
    try:
        if (path / "evaluation.json").exists():
            return CellOutcome(name, "skipped")
        on_start, on_update, eval_progress = cell_logger(path / "log.txt")  # one line per update
        logs = dict(on_start=on_start, on_update=on_update, eval_progress=eval_progress)
        if (path / "config.json").exists():
            attack(resume=path, **logs)
        else:
            attack(AttackConfig.from_dict(config), run_dir=path, **logs)
        return CellOutcome(name, "done", time.perf_counter() - t0)
    except ImapError as exc:
        return CellOutcome(name, "failed", time.perf_counter() - t0, str(exc))
    except BaseException as exc:  # noqa: BLE001 — a cell's crash is reported, the sweep goes on
        text = traceback.format_exc()
        try:
            atomic_write_bytes(path / "error.txt", text.encode())
        except OSError:
            pass
        return CellOutcome(
            name, "failed", time.perf_counter() - t0, f"{type(exc).__name__}: {exc} (traceback in {path / 'error.txt'})"
        )


ProgressFn = Callable[[dict[str, Any]], None]


def select_cells(cells: list[Cell], only: tuple[str, ...]) -> list[Cell]:
    """The cells whose names match one of the shell patterns ``only`` (all of them when it is empty)."""
    if not only:
        return cells
    chosen = [c for c in cells if any(fnmatch.fnmatchcase(c.name, p) for p in only)]
    if not chosen:
        raise ImapError(
            f"--only {' '.join(only)} matches none of the study's {len(cells)} cells "
            "(`imap-rl sweep SPEC --dry-run` lists their names)"
        )
    return chosen


def prepare_study(spec: StudySpec, study_dir: Path, only: tuple[str, ...] = ()) -> list[Cell]:
    """Check the study before any cell starts: the victims of the cells to run (all, or those matching
    ``only``) load and fit their tasks, the study folder is writable and holds no other study. Writes
    ``study.toml`` (a copy of the spec) and returns the cells to run."""
    from ..envs.threats import make_threat

    every = spec.cells()
    cells = select_cells(every, only)
    study_dir = Path(study_dir)
    if study_dir.exists() and not study_dir.is_dir():
        raise ImapError(f"--dir {study_dir} is a file, not a folder")
    marker = study_dir / "study.json"
    if marker.exists():
        import json

        try:
            old = json.loads(marker.read_text())
        except (OSError, ValueError) as exc:
            raise ImapError(f"{marker} is unreadable ({exc}); is {study_dir} a study folder?") from exc
        if old.get("name") != spec.name:
            raise ImapError(f"{study_dir} holds study '{old.get('name')}', not '{spec.name}'; choose another --dir")
    for cell in cells:  # a cell folder from an earlier sweep must hold the same attack
        _same_cell_config(cell, study_dir / "runs" / cell.name)
    for folder in spec.reuse:
        if not folder.is_dir():
            raise ImapError(f"study {spec.name}: reuse folder {folder} does not exist")
    seen: set[tuple[str, str | None]] = set()
    for cell in cells:
        key = (cell.config.task_name, cell.config.victim_name)
        if key not in seen:  # the victim loads and fits its task (one environment, closed at once)
            seen.add(key)
            try:
                make_threat(
                    cell.config.task,
                    cell.config.victim,
                    1,
                    threat=cell.config.threat,
                    eps=cell.config.eps,
                    norm=cell.config.norm,
                ).close()
            except ImapError as exc:
                raise ImapError(f"cell {cell.name}: {exc}") from None
    try:
        (study_dir / "runs").mkdir(parents=True, exist_ok=True)
        for cell in cells:
            _reuse_cell(cell, spec.reuse, study_dir / "runs" / cell.name)
        atomic_write_bytes(study_dir / "study.toml", spec.source.encode())
        atomic_write_json(
            marker, {"format": STUDY_FORMAT, "version": 1, "name": spec.name, "cells": [c.name for c in every]}
        )
    except OSError as exc:
        raise ImapError(f"cannot write the study folder {study_dir}: {exc}") from exc
    return cells


def _same_cell_config(cell: Cell, run_dir: Path) -> None:
    import json

    from ..algo.config import AttackConfig

    path = run_dir / "config.json"
    if not path.exists():
        return
    try:
        old = AttackConfig.from_dict(json.loads(path.read_text())["config"]).to_dict()
    except (OSError, ValueError, KeyError, TypeError) as exc:
        raise ImapError(f"cell {cell.name}: {path} is unreadable ({exc}); move the folder aside") from None
    new = cell.config.to_dict()
    diff = [k for k in new if old.get(k) != new[k]]
    if diff:
        k = diff[0]
        raise ImapError(
            f"cell {cell.name} exists in {run_dir.parent} with other settings ({k}: {old.get(k)!r} in the "
            f"folder, {new[k]!r} in the spec); use another --dir or move the cell aside"
        )


ADDRESS_TIMEOUT_S = 5.0
"""How long ``--address`` may take to accept a connection before the sweep gives up."""


def check_address(address: str) -> None:
    """An ImapError unless ``address`` (``HOST:PORT`` or ``ray://HOST:PORT``; ``auto`` is Ray's own lookup)
    accepts a TCP connection within :data:`ADDRESS_TIMEOUT_S` seconds."""
    import socket

    if address == "auto":
        return
    host, _, port = address.removeprefix("ray://").rpartition(":")
    if not host or not port.isdigit() or not 0 < int(port) < 65536:
        raise ImapError(f"--address {address!r}: give the Ray head as HOST:PORT (e.g. 10.0.0.5:6379) or auto")
    try:
        socket.create_connection((host.strip("[]"), int(port)), timeout=ADDRESS_TIMEOUT_S).close()
    except OSError as exc:
        raise ImapError(
            f"--address {address}: cannot reach {host}:{port} within {ADDRESS_TIMEOUT_S:g} s ({exc}); "
            "is a Ray head running there (ray start --head)?"
        ) from None


def run_study(
    spec: StudySpec,
    study_dir: Path | str,
    *,
    backend: str = "ray",
    address: str | None = None,
    cpus_per_cell: float = 1.0,
    parallel: int | None = None,
    progress: ProgressFn | None = None,
    only: tuple[str, ...] = (),
) -> StudyResult:
    """Run every cell of ``spec`` under ``study_dir``, or those whose names match a shell pattern of
    ``only`` (resumable; see the module doc)."""
    if backend not in BACKENDS:
        raise ImapError(f"unknown --backend '{backend}'; choose from {', '.join(BACKENDS)}")
    if not cpus_per_cell > 0:
        raise ImapError(f"--cpus-per-cell must be > 0, got {cpus_per_cell}")
    if parallel is not None and parallel < 1:
        raise ImapError(f"--parallel must be ≥ 1, got {parallel}")
    if address is not None and backend != "ray":
        raise ImapError("--address is for --backend ray")
    if address is not None:
        check_address(address)  # before the study folder is made: an unreachable cluster would hang Ray
    study_dir = Path(study_dir)
    cells = prepare_study(spec, study_dir, only)
    todo = [c for c in cells if not (study_dir / "runs" / c.name / "evaluation.json").exists()]
    outcomes = {c.name: CellOutcome(c.name, "skipped") for c in cells if c not in todo}
    tracker = _Tracker(study_dir, cells, outcomes, progress)
    runner = _ray_cells if backend == "ray" else _local_cells
    slots = parallel or max(1, int((os.cpu_count() or 1) // cpus_per_cell))
    for outcome in runner(todo, study_dir, slots, cpus_per_cell, address, tracker):
        outcomes[outcome.name] = outcome
        tracker.finished(outcome)
    tracker.report(final=True)
    return StudyResult(study_dir, [outcomes[c.name] for c in cells])


class _Tracker:
    """Counts and ETA for the progress view, from the cells' own metrics files."""

    def __init__(
        self, study_dir: Path, cells: list[Cell], outcomes: dict[str, CellOutcome], progress: ProgressFn | None
    ):
        self.study_dir, self.cells, self.progress = study_dir, cells, progress
        self.steps = {c.name: c.config.updates * c.config.steps_per_update for c in cells}
        self.done = {n for n, o in outcomes.items() if o.status in ("done", "skipped")}
        self.failed: dict[str, str] = {}
        self.running: set[str] = set()
        self.t0 = time.monotonic()
        self.start_steps = {c.name: self._steps_done(c.name) for c in cells}

    def _steps_done(self, name: str) -> int:
        if name in self.done:
            return self.steps[name]
        path = self.study_dir / "runs" / name / "metrics.csv"
        try:
            with path.open("rb") as f:
                f.seek(max(0, path.stat().st_size - 4096))
                last = f.read().decode(errors="replace").strip().splitlines()[-1]
            return int(last.split(",")[1])
        except (OSError, IndexError, ValueError):
            return 0

    def started(self, name: str) -> None:
        self.running.add(name)
        self.report()

    def finished(self, outcome: CellOutcome) -> None:
        self.running.discard(outcome.name)
        if outcome.status == "failed":
            self.failed[outcome.name] = outcome.error or "failed"
        else:
            self.done.add(outcome.name)
        self.report()

    def report(self, final: bool = False) -> None:
        if self.progress is None:
            return
        total = sum(self.steps.values())
        now = {c.name: self._steps_done(c.name) for c in self.cells}
        done_steps = sum(now.values())
        gained = done_steps - sum(self.start_steps.values())
        elapsed = time.monotonic() - self.t0
        left = total - done_steps - sum(self.steps[n] for n in self.failed)
        eta = left * elapsed / gained if gained > 0 else None
        self.progress(
            {
                "cells": len(self.cells),
                "done": len(self.done),
                "running": sorted(self.running),
                "failed": dict(self.failed),
                "pending": len(self.cells) - len(self.done) - len(self.failed) - len(self.running),
                "steps": done_steps,
                "total_steps": total,
                "elapsed": elapsed,
                "eta": eta,
                "final": final,
                "cell_steps": now,
                "cell_total": self.steps,
            }
        )


def _local_cells(
    cells: list[Cell], study_dir: Path, slots: int, cpus_per_cell: float, address: str | None, tracker: _Tracker
) -> Iterator[CellOutcome]:
    import concurrent.futures as cf
    import multiprocessing as mp

    if not cells:
        return
    with cf.ProcessPoolExecutor(
        max_workers=min(slots, len(cells)), mp_context=mp.get_context("spawn"), initializer=_end_with_parent
    ) as pool:
        futures = {
            pool.submit(run_cell, c.name, c.config.to_dict(), str(study_dir / "runs" / c.name)): c for c in cells
        }
        pending = set(futures)
        while pending:
            done, pending = cf.wait(pending, timeout=2.0, return_when=cf.FIRST_COMPLETED)
            _mark_started(cells, study_dir, tracker)
            for fut in done:
                cell = futures[fut]
                try:
                    yield fut.result()
                except BaseException as exc:  # noqa: BLE001 — a worker died (killed, out of memory)
                    yield CellOutcome(cell.name, "failed", error=f"worker process died: {exc}")
            if not done:
                tracker.report()


def _mark_started(cells: list[Cell], study_dir: Path, tracker: _Tracker) -> None:
    """A cell runs while a process holds its run directory (queued work does not count)."""
    for c in cells:
        if (
            c.name not in tracker.running
            and c.name not in tracker.done
            and c.name not in tracker.failed
            and RunDir(study_dir / "runs" / c.name).is_locked()
        ):
            tracker.started(c.name)


def _end_with_parent() -> None:
    """Pool workers end when the sweep driver ends, however it ends (Linux: PR_SET_PDEATHSIG)."""
    import signal

    try:
        import ctypes

        ctypes.CDLL("libc.so.6", use_errno=True).prctl(1, signal.SIGKILL)  # PR_SET_PDEATHSIG = 1
    except (OSError, AttributeError):  # not Linux: a thread watching the parent
        import threading

        parent = os.getppid()

        def watch() -> None:
            while os.getppid() == parent:
                time.sleep(1.0)
            os._exit(1)

        threading.Thread(target=watch, daemon=True).start()


def _ray_cells(
    cells: list[Cell], study_dir: Path, slots: int, cpus_per_cell: float, address: str | None, tracker: _Tracker
) -> Iterator[CellOutcome]:
    try:
        import ray
    except ImportError:
        raise ImapError("--backend ray needs Ray (pip install 'ray>=2.9'); or use --backend local") from None
    if not cells:
        return
    started_here = not ray.is_initialized()
    if started_here:
        kwargs: dict[str, Any] = dict(include_dashboard=False, log_to_driver=False, configure_logging=False)
        if address is None:
            kwargs.update(
                address="local", num_cpus=max(1, int(round(slots * cpus_per_cell))), object_store_memory=100 * 1024**2
            )
        else:
            kwargs["address"] = address
        try:
            ray.init(**kwargs)
        except Exception as exc:  # noqa: BLE001 — Ray raises ConnectionError, RuntimeError, ValueError …
            raise ImapError(f"cannot start Ray ({'address ' + address if address else 'embedded'}): {exc}") from exc
    try:
        remote = ray.remote(num_cpus=cpus_per_cell, max_retries=0)(run_cell)
        refs = {
            remote.remote(c.name, c.config.to_dict(), str((study_dir / "runs" / c.name).resolve())): c for c in cells
        }
        pending = list(refs)
        while pending:
            done, pending = ray.wait(pending, num_returns=1, timeout=2.0)
            _mark_started(cells, study_dir, tracker)
            for ref in done:
                cell = refs[ref]
                try:
                    yield ray.get(ref)
                except Exception as exc:  # noqa: BLE001 — the worker process died
                    yield CellOutcome(cell.name, "failed", error=f"Ray worker died: {str(exc).splitlines()[0]}")
            if not done:
                tracker.report()
    finally:
        if started_here:
            ray.shutdown()
