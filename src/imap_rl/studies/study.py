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
"""

from __future__ import annotations

import dataclasses
import fnmatch
import os
import shutil
import tempfile
import time
import tomllib
import traceback
from collections.abc import Callable, Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from ..algo.config import attack_label, parse_attack
from ..errors import ImapError
from ..io import atomic_write_bytes, atomic_write_json
from ..rundir import METRICS_GZ, RunDir, compressed_metrics, slug

STUDY_FORMAT = "imap-rl/study"
BACKENDS: tuple[str, ...] = ("ray", "local")
_STUDY_KEYS = {"name", "tasks", "victims", "attacks", "seeds", "steps", "reuse", "extra"}
_GRID_KEYS = {"tasks", "victims", "attacks", "seeds", "steps"}
_TOP_KEYS = {"study", "options"}
#: Cell options a study may not set: they name the cell or its directory.
_CELL_FIELDS = {"task", "victim", "method", "schedule", "seed", "steps"}


@dataclass(frozen=True)
class Cell:
    """One attack of a study: its name (= its run directory's name) and full config."""

    name: str
    config: Any  # AttackConfig


def _victims_of(task: str) -> str:
    from ..envs.tasks import resolve_task

    t = resolve_task(task)
    return str(getattr(t, "victims_of", t.name))


@dataclass(frozen=True)
class Grid:
    """Tasks × victims × attacks × budgets × seeds: the cells of a study, or of one of its ``[[study.extra]]``."""

    tasks: tuple[str, ...]
    attacks: tuple[str, ...]
    seeds: tuple[int, ...]
    steps: tuple[int, ...]
    victims: tuple[str, ...] = ()
    """Victim specs; ``{task}`` is replaced by the name of the task whose victims serve the cell's task (its own
    name; a sparse task's dense task, e.g. ``zoo:PPO/{task}`` on ``sparse-hopper`` is ``zoo:PPO/hopper``); empty:
    each task's default victim."""


@dataclass(frozen=True)
class StudySpec:
    """A parsed study spec; :meth:`cells` expands it."""

    name: str
    grid: Grid
    """The study's own cells (``[study]``)."""
    options: dict[str, Any] = field(default_factory=dict)
    reuse: tuple[Path, ...] = ()
    """Folders of finished runs (study folders or record folders, relative to the spec file) from which a
    cell with identical settings is copied instead of trained again."""
    source: str = ""
    """The TOML text the spec was read from."""
    extra: tuple[Grid, ...] = ()
    """More grids of cells in the same study (``[[study.extra]]``): a row's follow-up attacks or seeds."""

    @classmethod
    def from_toml(cls, path: Path | str) -> StudySpec:
        path = Path(path)
        try:
            text = path.read_text()
        except FileNotFoundError:
            raise ImapError(f"study spec {path} does not exist") from None
        except (OSError, UnicodeDecodeError) as exc:
            raise ImapError(f"cannot read study spec {path}: {exc}") from exc
        return cls.from_text(text, str(path), base=path.parent)

    @classmethod
    def from_text(cls, text: str, where: str = "study spec", base: Path | None = None) -> StudySpec:
        try:
            data = tomllib.loads(text)
        except tomllib.TOMLDecodeError as exc:
            raise ImapError(f"{where} is not valid TOML: {exc}") from exc
        _no_unknown(data, _TOP_KEYS, where)
        study = data.get("study")
        if not isinstance(study, dict):
            raise ImapError(f"{where} needs a [study] table (name, tasks, victims, attacks, seeds, steps)")
        _no_unknown(study, _STUDY_KEYS, f"{where} [study]")
        missing = [k for k in ("name", "tasks", "attacks", "seeds", "steps") if k not in study]
        if missing:
            raise ImapError(f"{where} [study] lacks {', '.join(missing)}")
        options = data.get("options", {})
        if not isinstance(options, dict):
            raise ImapError(f"{where}: [options] must be a table of AttackConfig fields")
        name = study["name"]
        if not isinstance(name, str) or not name or slug(name) != name:
            raise ImapError(f"{where}: study name must be a non-empty file-name-safe string, got {name!r}")
        spec = cls(
            name=name,
            grid=_grid(study, where),
            options=options,
            source=text,
            reuse=tuple((base or Path.cwd()) / r for r in _strings(study, "reuse", where, allow_empty=True))
            if "reuse" in study
            else (),
            extra=_extra_grids(study, where),
        )
        spec.cells()  # every cell's config is valid, or this raises
        return spec

    @property
    def grids(self) -> tuple[Grid, ...]:
        """The study's own grid, then its extra grids."""
        return (self.grid, *self.extra)

    def cells(self) -> list[Cell]:
        """Every cell of the grids, in a fixed order (per grid: task, victim, attack, budget, seed)."""
        from ..algo.config import AttackConfig
        from ..envs.victims import check_spec

        base = _config_from_options(self.options)
        out: list[Cell] = []
        for grid in self.grids:
            for task in grid.tasks:
                victims_of = _victims_of(task)
                for victim in grid.victims or (None,):
                    v = victim.replace("{task}", victims_of) if victim else None
                    if v is not None:
                        try:
                            check_spec(v)
                        except ImapError as exc:
                            raise ImapError(f"study {self.name}: victim {v}: {exc}") from None
                    for token in grid.attacks:
                        method, schedule = parse_attack(token)
                        for steps in grid.steps:
                            for seed in grid.seeds:
                                cfg: AttackConfig = dataclasses.replace(
                                    base, task=task, victim=v, method=method, schedule=schedule, steps=steps, seed=seed
                                )
                                cfg.validate()
                                out.append(Cell(cell_name(cfg), cfg))
        if not out:
            raise ImapError(f"study {self.name}: the grid is empty")
        names = [c.name for c in out]
        if len(set(names)) != len(names):
            dup = next(n for n in names if names.count(n) > 1)
            raise ImapError(f"study {self.name}: two cells share the name {dup} (a value repeated in the spec?)")
        return out


def _steps_label(steps: int) -> str:
    for unit, div in (("M", 1_000_000), ("k", 1_000)):
        if steps % div == 0:
            return f"{steps // div}{unit}"
    return str(steps)


def cell_name(cfg: Any) -> str:
    """``<task>-<victim>-<attack>-<steps>-s<seed>``, e.g. ``hopper-zoo-PPO-hopper-pc+br-2M-s0``."""
    victim = slug(cfg.victim_name or "default")
    attack = attack_label(cfg.method, cfg.schedule)
    return f"{slug(cfg.task_name)}-{victim}-{attack}-{_steps_label(cfg.steps)}-s{cfg.seed}"


def _extra_grids(study: dict[str, Any], where: str) -> tuple[Grid, ...]:
    """The ``[[study.extra]]`` tables: tasks and attacks required; victims, seeds and steps default to the study's."""
    extra = study.get("extra", [])
    if not isinstance(extra, list) or not all(isinstance(g, dict) for g in extra):
        raise ImapError(f"{where}: extra must be tables ([[study.extra]]), got {extra!r}")
    grids = []
    for i, g in enumerate(extra, 1):
        at = f"{where} [[study.extra]] #{i}"
        _no_unknown(g, _GRID_KEYS, at)
        missing = [k for k in ("tasks", "attacks") if k not in g]
        if missing:
            raise ImapError(f"{at} lacks {', '.join(missing)}")
        grids.append(_grid({k: study[k] for k in ("victims", "seeds", "steps") if k in study} | g, at))
    return tuple(grids)


def _grid(d: dict[str, Any], where: str) -> Grid:
    """The grid a table names (the study's own, or one of its extras with the study's defaults filled in)."""
    return Grid(
        tasks=_strings(d, "tasks", where),
        attacks=_strings(d, "attacks", where),
        seeds=_ints(d, "seeds", where, minimum=0),
        steps=_ints(d, "steps", where, minimum=1),
        victims=_strings(d, "victims", where, allow_empty=True) if "victims" in d else (),
    )


def _no_unknown(d: dict[str, Any], allowed: set[str], where: str) -> None:
    unknown = sorted(set(d) - allowed)
    if unknown:
        raise ImapError(f"{where}: unknown key '{unknown[0]}'; allowed: {', '.join(sorted(allowed))}")


def _strings(d: dict[str, Any], key: str, where: str, allow_empty: bool = False) -> tuple[str, ...]:
    v = d[key]
    if not isinstance(v, list) or not all(isinstance(x, str) and x for x in v):
        raise ImapError(f"{where}: {key} must be a list of non-empty strings, got {v!r}")
    if not v and not allow_empty:
        raise ImapError(f"{where}: {key} is empty, so the grid is empty")
    return tuple(v)


def _ints(d: dict[str, Any], key: str, where: str, minimum: int) -> tuple[int, ...]:
    v = d[key]
    if not isinstance(v, list) or not all(isinstance(x, int) and not isinstance(x, bool) for x in v):
        raise ImapError(f"{where}: {key} must be a list of integers, got {v!r}")
    if not v:
        raise ImapError(f"{where}: {key} is empty, so the grid is empty")
    bad = [x for x in v if x < minimum]
    if bad:
        what = "budget" if key == "steps" else key[:-1]
        raise ImapError(f"{where}: {what} {bad[0]} must be ≥ {minimum}")
    return tuple(v)


def _config_from_options(options: dict[str, Any]) -> Any:
    """An AttackConfig with ``options`` applied; unknown or cell-defining keys are errors."""
    from ..algo.bonuses import BonusConfig
    from ..algo.config import AttackConfig
    from ..algo.ppo import PPOConfig

    nested = {"ppo": PPOConfig, "bonus": BonusConfig}
    fields = {f.name for f in dataclasses.fields(AttackConfig)}
    kwargs: dict[str, Any] = {}
    for key, value in options.items():
        if key in _CELL_FIELDS:
            raise ImapError(f"[options] {key}: set it in [study] (it defines the cells)")
        if key not in fields:
            raise ImapError(
                f"[options]: unknown key '{key}' (AttackConfig has {', '.join(sorted(fields - _CELL_FIELDS))})"
            )
        if key in nested:
            if not isinstance(value, dict):
                raise ImapError(f"[options.{key}] must be a table")
            sub = {f.name for f in dataclasses.fields(nested[key])}
            bad = sorted(set(value) - sub)
            if bad:
                raise ImapError(f"[options.{key}]: unknown key '{bad[0]}'; allowed: {', '.join(sorted(sub))}")
            if key == "ppo" and "hidden" in value:
                value = {**value, "hidden": tuple(value["hidden"])}
            kwargs[key] = nested[key](**value)
        else:
            kwargs[key] = value
    try:
        return AttackConfig(**kwargs)
    except TypeError as exc:
        raise ImapError(f"[options]: {exc}") from exc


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


#: The small files of a finished run that are worth keeping in a repository (no checkpoint, no TensorBoard);
#: a record keeps the metrics gzip-compressed (``metrics.csv.gz``, see :func:`rundir.compressed_metrics`).
RECORD_FILES = ("config.json", "metrics.csv", "evaluation.json", "adversary.pt")
#: What an unfinished cell needs to resume elsewhere (its adversary snapshots, if it takes any, stay behind).
RESUME_FILES = ("config.json", "metrics.csv", "checkpoint.pt", "checkpoint.json")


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
        if update(target) >= update(path):
            continue
        for name in RESUME_FILES:  # checkpoint.json last: a copy counts once it is there
            if name != "checkpoint.json":
                atomic_write_bytes(target / name, (path / name).read_bytes())
        atomic_write_bytes(target / "checkpoint.json", (path / "checkpoint.json").read_bytes())
        written.append(target)
    return written
