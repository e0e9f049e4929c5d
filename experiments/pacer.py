"""Lockstep for a grid's runs: pause the runs that are ahead so the slowest ones get the cores.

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
"""
from __future__ import annotations

import os
import signal
import subprocess
import threading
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


def _signal_tree(pid: int, sig: int) -> None:
    tree = process_tree(pid)
    for p in tree if sig == signal.SIGSTOP else reversed(tree):  # stop the parent first, continue it last
        try:
            os.kill(p, sig)
        except ProcessLookupError:
            pass


class Pacer:
    """Pauses and continues a grid's live runs so that none runs more than ``lead`` steps ahead."""

    def __init__(self, lead: int):
        if lead < 1:
            raise ValueError(f"lockstep lead must be ≥ 1 step, got {lead}")
        self.lead = lead
        self._runs: dict[str, tuple[subprocess.Popen, Path]] = {}
        self.paused: set[str] = set()
        self._lock = threading.Lock()

    def add(self, name: str, proc: subprocess.Popen, run_dir: Path) -> None:
        with self._lock:
            self._runs[name] = (proc, run_dir)

    def remove(self, name: str) -> None:
        """A run that ended; continue it first should it have been stopped."""
        with self._lock:
            proc, _ = self._runs.pop(name, (None, None))
            if name in self.paused and proc is not None:
                _signal_tree(proc.pid, signal.SIGCONT)
            self.paused.discard(name)

    def tick(self) -> list[str]:
        """Look at every live run's steps once; pause the leaders, continue the ones caught up.
        Returns what changed, one line per run."""
        changes = []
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
        """Continue every paused run (when the grid stops)."""
        with self._lock:
            for name in self.paused:
                proc, _ = self._runs[name]
                if proc.poll() is None:
                    _signal_tree(proc.pid, signal.SIGCONT)
            self.paused.clear()
