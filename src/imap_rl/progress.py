"""Progress as log lines, for where no terminal bar can be drawn (nohup, CI, a sweep's worker).

One line per PPO update: step, the victim's recent return (or ASR on a game), the BR temperature τ,
the rate since this process started the run, and the time left at that rate. ``imap-rl attack``
prints these lines on stderr when it is not on a terminal; a sweep cell appends them to its run
directory's ``log.txt`` (``tail -f STUDY/runs/CELL/log.txt`` follows a running cell).
"""

from __future__ import annotations

import time
from pathlib import Path
from typing import Any


def hms(seconds: float) -> str:
    """``H:MM:SS`` of a duration in seconds (``?`` when it is not finite)."""
    if seconds != seconds or seconds in (float("inf"), float("-inf")):
        return "?"
    seconds = int(seconds)
    return f"{seconds // 3600}:{seconds % 3600 // 60:02d}:{seconds % 60:02d}"


def score(row: dict[str, float]) -> str:
    """What an update did to the victim: ASR on a game, else the mean return of recent victim episodes."""
    if row["asr"] == row["asr"]:
        return f"ASR {100 * row['asr']:.0f} %"
    recent = row["victim_return_recent"]
    return f"victim {recent:.0f}" if recent == recent else "victim –"


class UpdateLog:
    """Formats one line per update of a run that started (or resumed) at ``step0`` of ``total`` steps."""

    def __init__(self, total: int, step0: int = 0) -> None:
        self.total, self.step0, self.t0 = total, step0, time.monotonic()

    def line(self, row: dict[str, float]) -> str:
        rate = (row["step"] - self.step0) / max(time.monotonic() - self.t0, 1e-9)
        eta = (self.total - row["step"]) / rate if rate > 0 else float("nan")
        return (
            f"update {row['update']:.0f} · step {row['step']:.0f}/{self.total} · {score(row)} · "
            f"τ {row['tau']:.3f} · {row['fps']:.0f} steps/s · ETA {hms(eta)}"
        )


class FileLog:
    """Appends timestamped lines to a file, one write per line (a killed process leaves whole lines)."""

    def __init__(self, path: Path) -> None:
        self.path = Path(path)

    def write(self, text: str) -> None:
        stamp = time.strftime("%Y-%m-%d %H:%M:%S")
        with open(self.path, "a", encoding="utf-8") as fh:
            fh.write(f"{stamp} {text}\n")

    def __call__(self, text: str) -> None:
        self.write(text)


def cell_logger(path: Path) -> tuple[Any, Any, Any]:
    """The ``on_start``, ``on_update`` and evaluation-progress callbacks of a sweep cell writing to ``path``."""
    log = FileLog(path)
    state: dict[str, Any] = {}

    def on_start(run: Any, cfg: Any, step: int) -> None:
        total = cfg.updates * cfg.steps_per_update
        state["log"] = UpdateLog(total, step)
        what = f"{cfg.method}/{cfg.schedule} vs {cfg.victim or cfg.task}"
        log(f"{'resumed at step ' + str(step) if step else 'started'}: {what}, {total:,} steps")

    def on_update(row: dict[str, float], cfg: Any) -> None:
        log(state["log"].line(row))

    def eval_progress(name: str, total: int) -> Any:
        done = [0]
        t0 = time.monotonic()

        def advance(k: int) -> None:  # a line every 10 % of the episodes
            tenth = max(1, total // 10)
            before, done[0] = done[0], done[0] + k
            if done[0] >= total or done[0] // tenth > before // tenth:
                log(f"evaluate · {name}: {done[0]}/{total} episodes · {time.monotonic() - t0:.0f} s")

        return advance

    return on_start, on_update, eval_progress
