"""``imap-rl zoo list | verify | fetch``: the public victim zoo (sha256-pinned)."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import typer
from rich.markup import escape
from rich.table import Table

from .. import offscreen  # noqa: F401 — before anything imports mujoco
from ..errors import ImapError
from .app import console, err_console, user_errors, zoo_app


@zoo_app.command("list")
@user_errors
def zoo_list(zoo_dir: Path | None = typer.Option(None, help="Zoo directory to look in first.")) -> None:
    """Every file of the zoo manifest, its victim name, size and whether it is present locally."""
    from ..envs.zoo import entries
    from ..envs.zoo.manifest import attacker_aliases, locate, victim_aliases

    names = {v: k for k, v in victim_aliases().items()} | {v: f"released:{k}" for k, v in attacker_aliases().items()}
    table = Table(title="imap-rl victim zoo")
    for col in ("victim", "path", "bytes", "local", "upstream"):
        table.add_column(col)
    for e in entries():
        where = locate(e, zoo_dir)
        table.add_row(
            names.get(e.path, ""),
            e.path,
            str(e.size),
            str(where.parent) if where else "-",
            f"{e.upstream_repo}@{e.upstream_commit[:7]}",
        )
    console.print(table)


def _select(paths: list[str]) -> list[Any]:
    from ..envs.zoo import entries, find_entry, resolve_alias

    return [find_entry(resolve_alias(p)) for p in paths] if paths else list(entries())


@zoo_app.command("verify")
@user_errors
def zoo_verify(
    paths: list[str] = typer.Argument(None, help="Victim names or manifest paths (default: all)."),
    zoo_dir: Path | None = typer.Option(None, help="Zoo directory to look in first."),
    missing_ok: bool = typer.Option(False, help="Do not fail on files that are absent locally."),
) -> None:
    """Check the sha256 of local zoo files against the manifest; exit 1 on any mismatch."""
    from ..envs.zoo.manifest import locate, sha256_bytes

    bad = missing = 0
    for e in _select(paths or []):
        path = locate(e, zoo_dir)
        if path is None:
            missing += 1
            console.print(f"[yellow]missing[/]  {escape(e.path)}")
        elif sha256_bytes(path.read_bytes()) != e.sha256:
            bad += 1
            console.print(f"[red]MISMATCH[/] {escape(str(path))}")
        else:
            console.print(f"[green]ok[/]       {escape(str(path))}")
    console.print(f"{bad} mismatched, {missing} missing")
    if bad or (missing and not missing_ok):
        raise typer.Exit(1)


@zoo_app.command("fetch")
@user_errors
def zoo_fetch(
    paths: list[str] = typer.Argument(None, help="Victim names (PPO/hopper) or manifest paths (default: all)."),
    dest: Path | None = typer.Option(None, help="Target zoo directory (default: the user cache)."),
    url: str | None = typer.Option(
        None, help="Base URL (default: $IMAP_RL_ZOO_URL or https://raw.githubusercontent.com)."
    ),
    force: bool = typer.Option(False, help="Download even if a verified copy exists."),
) -> None:
    """Download zoo files from their pinned upstream commit; sha256-verified, written atomically."""
    from ..envs.zoo import fetch

    selected = _select(paths or [])
    failures = []
    for e in selected:
        try:
            path = fetch(e, dest=dest, url=url, force=force)
            console.print(f"[green]ok[/] {escape(str(path))}")
        except ImapError as exc:
            failures.append(str(exc))
            err_console.print(f"[red]failed[/] {escape(e.path)}: {escape(str(exc))}", highlight=False)
    if failures:
        raise ImapError(f"{len(failures)} of {len(selected)} downloads failed")
