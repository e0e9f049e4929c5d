"""A grid's live runs, and their lockstep: pause the runs that are ahead so the slowest ones get the cores.

A grid compares its runs at equal budgets (the learning curve of a game grid reads every run at
each million steps). Runs that share two cores advance at different rates (an IMAP run's kNN
costs it ~20 % of the rate of an AP-MARL run), so the budget all runs have passed is set by
the slowest one, and the cores the leaders spend beyond it buy nothing for that comparison.
A :class:`Pacer` stops (SIGSTOP, the run's process and its children: the critics' worker) every
run more than ``lead`` steps ahead of the slowest live run, and continues it (SIGCONT) once the
slowest is within ``lead // 2`` of it; a paused run is stopped again on every look, so that a
``pkill -CONT`` meant for a grid paused by hand does not undo the lockstep. Stopped processes keep their memory and state; nothing in
training reads the wall clock except the logged ``time_s``/``fps`` of the update that spans the
pause, so a paced run computes exactly what an unpaced one does.

The :class:`Pacer` is also the grid's one registry of its live runs (with ``lead`` 0 it paces
nothing): :meth:`Pacer.start` registers a run as it is spawned, and :meth:`Pacer.terminate`
(the grid's SIGTERM) ends them all and lets no run start after it.
"""
from __future__ import annotations

import os
import signal
import subprocess
import threading
from collections.abc import Callable
from pathlib import Path


def last_step(run_dir: Path) -> int:
    """Environment steps of a run's last logged update (0 before its first)."""
    path = run_dir / "metrics.csv"
    if not path.exists():
        return 0
    with path.open("rb") as f:
        header = f.readline().decode().strip().split(",")
        f.seek(0, os.SEEK_END)
        f.seek(max(0, f.tell() - 8192))
        tail = f.read().decode(errors="replace").splitlines()
    last = tail[-1].split(",") if tail else []
    if len(last) != len(header) or last == header:
        return 0
    try:
        return int(float(last[header.index("step")]))
    except ValueError:  # a line being written at that instant
        return 0


def process_tree(pid: int) -> list[int]:
    """``pid`` and all its descendants, parents before children (Linux /proc)."""
    out, todo = [], [pid]
    while todo:
        p = todo.pop(0)
        out.append(p)
        for task in Path(f"/proc/{p}/task").glob("*"):
            try:
                todo.extend(int(c) for c in (task / "children").read_text().split())
            except (OSError, ValueError):
                pass
    return out


def run_state(run_dir: Path) -> str | None:
    """``"paused"`` if a process training ``run_dir`` (one with it as an argument) is stopped (SIGSTOP: by a
    lockstep, this grid process's or another's, or by hand), ``"running"`` if one lives, else None."""
    want, found = str(run_dir).encode(), None
    for proc in Path("/proc").glob("[0-9]*"):
        try:
            if want in (proc / "cmdline").read_bytes().split(b"\0"):
                if (proc / "stat").read_text().rsplit(")", 1)[1].split()[0] == "T":
                    return "paused"
                found = "running"
        except (OSError, IndexError):
            pass
    return found


def _signal_tree(pid: int, sig: int) -> None:
    tree = process_tree(pid)
    for p in tree if sig == signal.SIGSTOP else reversed(tree):  # stop the parent first, continue it last
        try:
            os.kill(p, sig)
        except ProcessLookupError:
            pass


class Pacer:
    """The grid's live runs; with ``lead`` ≥ 1 it pauses and continues them so that none runs more
    than ``lead`` steps ahead (0: no lockstep)."""

    def __init__(self, lead: int = 0):
        if lead < 0:
            raise ValueError(f"lockstep lead must be ≥ 0 steps (0: off), got {lead}")
        self.lead = lead
        self._runs: dict[str, tuple[subprocess.Popen, Path]] = {}
        self.paused: set[str] = set()
        self.stopping = False
        self._lock = threading.Lock()

    def start(self, name: str, run_dir: Path, spawn: Callable[[], subprocess.Popen]) -> subprocess.Popen | None:
        """Spawn a run and register it, in one step that :meth:`terminate` cannot come between;
        None (nothing spawned) once the grid is stopping."""
        with self._lock:
            if self.stopping:
                return None
            proc = spawn()
            self._runs[name] = (proc, run_dir)
            return proc

    def remove(self, name: str) -> None:
        """A run that ended (and was reaped: its pid is not signalled again)."""
        with self._lock:
            self._runs.pop(name, None)
            self.paused.discard(name)

    def terminate(self) -> list[str]:
        """The grid stops: no run starts after this; every live run gets SIGTERM and the paused ones
        are continued, so that they act on it. Returns the names of the runs it ends."""
        with self._lock:
            self.stopping = True
            for proc, _ in self._runs.values():
                try:
                    proc.send_signal(signal.SIGTERM)
                except ProcessLookupError:
                    pass
            self._release()
            return list(self._runs)

    def tick(self) -> list[str]:
        """Look at every live run's steps once; pause the leaders, continue the ones caught up.
        Returns what changed, one line per run."""
        changes = []
        if not self.lead:
            return changes
        with self._lock:
            live = {n: (p, d) for n, (p, d) in self._runs.items() if p.poll() is None}
            if not live:
                return changes
            steps = {n: last_step(d) for n, (_, d) in live.items()}
            slowest = min(steps.values())
            for name, (proc, _) in live.items():
                ahead = steps[name] - slowest
                if name not in self.paused and ahead > self.lead:
                    _signal_tree(proc.pid, signal.SIGSTOP)
                    self.paused.add(name)
                    changes.append(f"{name}: paused at {steps[name]:,} steps, {ahead:,} ahead of the slowest run")
                elif name in self.paused and ahead <= self.lead // 2:
                    _signal_tree(proc.pid, signal.SIGCONT)
                    self.paused.discard(name)
                    changes.append(f"{name}: continued at {steps[name]:,} steps, {ahead:,} ahead of the slowest run")
                elif name in self.paused:
                    _signal_tree(proc.pid, signal.SIGSTOP)  # again: a SIGCONT from outside does not undo the lockstep
        return changes

    def release(self) -> None:
        """Continue every paused run."""
        with self._lock:
            self._release()

    def _release(self) -> None:
        for name in self.paused:
            proc, _ = self._runs[name]
            if proc.poll() is None:
                _signal_tree(proc.pid, signal.SIGCONT)
        self.paused.clear()
