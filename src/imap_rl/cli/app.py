"""The ``imap-rl`` command line: a thin layer over the library API.

Every command validates its input up front; a user error prints one ``error:`` line
and exits with code 2, and nothing is written.

This module holds the app and what every command shares (errors as one line, progress bars); the commands
are in :mod:`.evaluation`, :mod:`.attacks`, :mod:`.studies`, :mod:`.victims` and :mod:`.zoo`, registered
when :mod:`imap_rl.cli` is imported.
"""

from __future__ import annotations

import functools
import sys
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any, TypeVar

import typer
from rich.console import Console
from rich.markup import escape
from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeElapsedColumn, TimeRemainingColumn
from rich.table import Table

from .. import offscreen  # noqa: F401 — before anything imports mujoco
from ..errors import ImapError
from ..progress import hms

app = typer.Typer(
    add_completion=False,
    no_args_is_help=True,
    pretty_exceptions_enable=False,
    help="Black-box adversarial policies (IMAP, DSN 2024): how badly can an adversary break a trained agent?",
)
zoo_app = typer.Typer(no_args_is_help=True, help="List, verify and download the public victim zoo (sha256-pinned).")
app.add_typer(zoo_app, name="zoo")
console = Console()
err_console = Console(stderr=True)


def say(text: str, *, err: bool = False) -> None:
    """One line of plain text (a log line, a path) on stdout, or stderr with ``err``: folded to a terminal's
    width, whole in a log or a pipe."""
    out = err_console if err else console
    out.print(text, highlight=False, markup=False, emoji=False, soft_wrap=not out.is_terminal)


F = TypeVar("F", bound=Callable[..., Any])


RESUME_HINT: list[str] = []
"""How to continue the command under way, set once it is known (``attack``: its run directory); Ctrl-C says it."""


def resume_hint(text: str) -> None:
    RESUME_HINT[:] = [text]


def same_command() -> str:
    """The command line this process was started with, quoted for a shell: rerunning it resumes."""
    import shlex

    return " ".join(["imap-rl", *map(shlex.quote, sys.argv[1:])])


def user_errors(fn: F) -> F:
    @functools.wraps(fn)
    def wrapper(*args: Any, **kwargs: Any) -> Any:
        RESUME_HINT.clear()
        try:
            return fn(*args, **kwargs)
        except KeyboardInterrupt:
            hint = f"; to go on from the last checkpoint: {RESUME_HINT[0]}" if RESUME_HINT else ""
            err_console.print(f"interrupted{escape(hint)}", highlight=False, soft_wrap=True)
            raise typer.Exit(130) from None
        except ImapError as exc:
            err_console.print(f"[bold red]error:[/] {escape(str(exc))}", highlight=False, soft_wrap=True)
            raise typer.Exit(2) from None
        except OSError as exc:  # the file system said no (permissions, a full disk, a vanished folder)
            where = f": {exc.filename}" if getattr(exc, "filename", None) else ""
            err_console.print(
                f"[bold red]error:[/] {escape(str(exc.strerror or exc))}{escape(where)}",
                highlight=False,
                soft_wrap=True,
            )
            raise typer.Exit(2) from None

    return wrapper  # type: ignore[return-value]


def _refuse_given(ctx: typer.Context, allowed: set[str], why: str) -> None:
    """An ImapError if an option outside ``allowed`` was given on the command line (it would be ignored)."""
    given = [
        n for n in ctx.params if n not in allowed and getattr(ctx.get_parameter_source(n), "name", "") == "COMMANDLINE"
    ]
    if given:
        flags = ", ".join("--" + n.replace("_", "-") for n in given)
        raise ImapError(f"{flags}: {why}")


def _episode_bars(bar: Progress, prefix: str) -> Callable[[str, int], Callable[[int], None]]:
    """A progress callback for the evaluation loops: one bar per attack, advanced per episode."""

    def start(name: str, total: int) -> Callable[[int], None]:
        tid = bar.add_task(f"{prefix} · {name}", total=total)
        if err_console.is_terminal:
            return lambda k: bar.advance(tid, k)
        done = [0]
        t0 = time.monotonic()

        def log(k: int) -> None:  # not a terminal (nohup, CI): a line every 10 % of the episodes
            tenth = max(1, total // 10)
            before, done[0] = done[0], done[0] + k
            if done[0] >= total or done[0] // tenth > before // tenth:
                print(
                    f"{prefix} · {name}: {done[0]}/{total} episodes · {time.monotonic() - t0:.0f} s",
                    file=sys.stderr,
                    flush=True,
                )

        return log

    return start


def _progress() -> Progress:
    # fits 80 columns: a 20-character bar, the count and the times beside a short description
    return Progress(
        TextColumn("{task.description}"),
        BarColumn(bar_width=20),
        MofNCompleteColumn(),
        TimeElapsedColumn(),
        TimeRemainingColumn(),
        console=err_console,
        transient=False,
        disable=not err_console.is_terminal,
    )


def _given(ctx: typer.Context, name: str) -> bool:
    return getattr(ctx.get_parameter_source(name), "name", "") == "COMMANDLINE"


class _StudyProgress:
    """The sweep's live view: a panel on a terminal, one line per change (and every 60 s) elsewhere."""

    def __init__(self) -> None:
        self.live = None
        self.last_line: Any = None
        self.last_time = 0.0
        if err_console.is_terminal:
            from rich.live import Live

            self.live = Live(console=err_console, refresh_per_second=2, transient=False)
            self.live.start()

    def __call__(self, s: dict[str, Any]) -> None:
        eta = "" if s["eta"] is None else f" · ETA {hms(s['eta'])}"
        head = (
            f"cells {s['done']}/{s['cells']} done · {len(s['running'])} running · {len(s['failed'])} failed · "
            f"{s['pending']} pending · steps {s['steps'] / 1e6:.2f}M/{s['total_steps'] / 1e6:.2f}M{eta}"
        )
        if self.live is not None:
            table = Table(title=head, title_justify="left")
            table.add_column("running cell", overflow="fold")
            table.add_column("steps", justify="right")
            for name in s["running"]:
                table.add_row(name, f"{s['cell_steps'][name] / 1e6:.2f}M / {s['cell_total'][name] / 1e6:.2f}M")
            for name, err in s["failed"].items():
                table.add_row(f"[red]{name}[/]", f"[red]failed: {err}[/]")
            self.live.update(table)
            return
        now = time.monotonic()  # a line when a cell starts, ends or fails, and every 30 s
        state = (s["done"], len(s["running"]), len(s["failed"]))
        if state != self.last_line or now - self.last_time > 30 or s["final"]:
            print(f"sweep: {head}", file=sys.stderr, flush=True)
            self.last_line, self.last_time = state, now

    def close(self) -> None:
        if self.live is not None:
            self.live.stop()


def _write(path: Path, result: dict[str, Any]) -> None:
    from ..io import atomic_write_json

    atomic_write_json(path, result)
    say(f"wrote {path}")


def main() -> None:  # pragma: no cover - entry point for `python -m imap_rl`
    app()


if __name__ == "__main__":  # pragma: no cover
    main()
