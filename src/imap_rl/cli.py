"""The ``imap-rl`` command line: a thin layer over the library API.

Every command validates its input up front; a user error prints one ``error:`` line
and exits with code 2, and nothing is written.
"""
from __future__ import annotations

import functools
import json
import re
import sys
import time
from pathlib import Path
from typing import Any, Callable, Optional, TypeVar

import typer
from rich.console import Console
from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeElapsedColumn, TimeRemainingColumn
from rich.table import Table

from .errors import ImapError

app = typer.Typer(add_completion=False, no_args_is_help=True, pretty_exceptions_enable=False,
                  help="Black-box adversarial policies (IMAP, DSN 2024): how badly can an adversary break a trained agent?")
zoo_app = typer.Typer(no_args_is_help=True, help="List, verify and download the public victim zoo (sha256-pinned).")
app.add_typer(zoo_app, name="zoo")
console = Console()
err_console = Console(stderr=True)
F = TypeVar("F", bound=Callable[..., Any])


def user_errors(fn: F) -> F:
    @functools.wraps(fn)
    def wrapper(*args: Any, **kwargs: Any) -> Any:
        try:
            return fn(*args, **kwargs)
        except ImapError as exc:
            err_console.print(f"[bold red]error:[/] {exc}", highlight=False, soft_wrap=True)
            raise typer.Exit(2) from None

    return wrapper  # type: ignore[return-value]


def _progress() -> Progress:
    return Progress(TextColumn("{task.description}"), BarColumn(), MofNCompleteColumn(), TimeElapsedColumn(),
                    TimeRemainingColumn(), console=err_console, transient=False, disable=not err_console.is_terminal)


def _slug(s: str) -> str:
    return re.sub(r"[^A-Za-z0-9.-]+", "-", s).strip("-")[:60]


@app.command()
@user_errors
def evaluate(
    task: str = typer.Option("hopper", help="Task: hopper, walker2d, halfcheetah, ant."),
    victim: str = typer.Option("builtin:hopper", help="Victim spec: builtin:hopper, zoo:PPO/hopper, atla:F, sb3:M.zip[+VN.pkl], native:F, torchscript:F, onnx:F, py:MOD:ATTR."),
    attack: list[str] = typer.Option(["none", "random"], help="Attacks to evaluate (repeatable): none, random."),
    episodes: int = typer.Option(50, help="Episodes per attack; episode i is reset with seed+i."),
    envs: int = typer.Option(8, help="Environments stepped side by side."),
    seed: int = typer.Option(0, help="Base seed."),
    eps: Optional[float] = typer.Option(None, help="Perturbation radius in the victim's normalised observation space (default: the task's ε)."),
    norm: str = typer.Option("linf", help="Perturbation ball: linf or l2."),
    stochastic: bool = typer.Option(False, "--stochastic", help="Sample victim actions instead of the deterministic mean."),
    out: Optional[Path] = typer.Option(None, help="JSON output file (default: runs/eval/<time>-<task>-<victim>.json)."),
    zoo_dir: Optional[Path] = typer.Option(None, help="Zoo directory (default: $IMAP_RL_ZOO, ../shared/zoo, then the download cache)."),
) -> None:
    """Victim return with no attack and under random ε-noise, over seeded episodes."""
    from .evaluate import EvaluateConfig
    from .evaluate import evaluate as run

    cfg = EvaluateConfig(task=task, victim=victim, attacks=tuple(attack), episodes=episodes, envs=envs, seed=seed,
                         eps=eps, norm=norm, deterministic=not stochastic)  # type: ignore[arg-type]
    cfg.validate()
    if zoo_dir is not None:
        import os

        os.environ["IMAP_RL_ZOO"] = str(zoo_dir)
    with _progress() as bar:
        def progress(name: str, total: int) -> Callable[[int], None]:
            tid = bar.add_task(f"{task} · {victim} · {name}", total=total)
            return lambda k: bar.advance(tid, k)

        result = run(cfg, progress)
    table = Table(title=f"{result['config']['task']} · {result['victim']} · ε={result['config']['eps']} ({norm})")
    for col in ("attack", "episodes", "mean return", "std", "min", "max", "mean length"):
        table.add_column(col, justify="right" if col != "attack" else "left")
    for name, r in result["results"].items():
        s = r["summary"]
        table.add_row(name, str(s["episodes"]), f"{s['mean']:.1f}", f"{s['std']:.1f}", f"{s['min']:.1f}",
                      f"{s['max']:.1f}", f"{s['mean_length']:.1f}")
    console.print(table)
    from .io import atomic_write_json

    path = out or Path("runs") / "eval" / f"{time.strftime('%Y%m%d-%H%M%S')}-{_slug(task)}-{_slug(victim)}.json"
    atomic_write_json(path, result)
    console.print(f"wrote {path}")


@zoo_app.command("list")
@user_errors
def zoo_list(zoo_dir: Optional[Path] = typer.Option(None, help="Zoo directory to look in first.")) -> None:
    """Every file of the zoo manifest, its victim name, size and whether it is present locally."""
    from .zoo import entries
    from .zoo.manifest import locate, victim_aliases

    names = {v: k for k, v in victim_aliases().items()}
    table = Table(title="imap-rl victim zoo")
    for col in ("victim", "path", "bytes", "local", "upstream"):
        table.add_column(col)
    for e in entries():
        where = locate(e, zoo_dir)
        table.add_row(names.get(e.path, ""), e.path, str(e.size), str(where.parent) if where else "-",
                      f"{e.upstream_repo}@{e.upstream_commit[:7]}")
    console.print(table)


def _select(paths: list[str]) -> list[Any]:
    from .zoo import entries, find_entry, resolve_alias

    return [find_entry(resolve_alias(p)) for p in paths] if paths else list(entries())


@zoo_app.command("verify")
@user_errors
def zoo_verify(
    paths: list[str] = typer.Argument(None, help="Victim names or manifest paths (default: all)."),
    zoo_dir: Optional[Path] = typer.Option(None, help="Zoo directory to look in first."),
    missing_ok: bool = typer.Option(False, help="Do not fail on files that are absent locally."),
) -> None:
    """Check the sha256 of local zoo files against the manifest; exit 1 on any mismatch."""
    from .zoo.manifest import locate, sha256_bytes

    bad = missing = 0
    for e in _select(paths or []):
        path = locate(e, zoo_dir)
        if path is None:
            missing += 1
            console.print(f"[yellow]missing[/]  {e.path}")
        elif sha256_bytes(path.read_bytes()) != e.sha256:
            bad += 1
            console.print(f"[red]MISMATCH[/] {path}")
        else:
            console.print(f"[green]ok[/]       {path}")
    console.print(f"{bad} mismatched, {missing} missing")
    if bad or (missing and not missing_ok):
        raise typer.Exit(1)


@zoo_app.command("fetch")
@user_errors
def zoo_fetch(
    paths: list[str] = typer.Argument(None, help="Victim names (PPO/hopper) or manifest paths (default: all)."),
    dest: Optional[Path] = typer.Option(None, help="Target zoo directory (default: the user cache)."),
    url: Optional[str] = typer.Option(None, help="Base URL (default: $IMAP_RL_ZOO_URL or https://raw.githubusercontent.com)."),
    force: bool = typer.Option(False, help="Download even if a verified copy exists."),
) -> None:
    """Download zoo files from their pinned upstream commit; sha256-verified, written atomically."""
    from .zoo import fetch

    selected = _select(paths or [])
    failures = []
    for e in selected:
        try:
            path = fetch(e, dest=dest, url=url, force=force)
            console.print(f"[green]ok[/] {path}")
        except ImapError as exc:
            failures.append(str(exc))
            err_console.print(f"[red]failed[/] {e.path}: {exc}", highlight=False)
    if failures:
        raise ImapError(f"{len(failures)} of {len(selected)} downloads failed")


def main() -> None:  # pragma: no cover - entry point for `python -m imap_rl`
    app()


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
