"""``imap-rl tasks``, ``train-victim`` and ``pack-victim``: what can be attacked, and victims made here."""

from __future__ import annotations

import time
from pathlib import Path
from typing import Any

import typer
from rich.table import Table

from .. import offscreen  # noqa: F401 — before anything imports mujoco
from ..progress import hms
from ..victim_training import TrainVictimConfig
from .app import app, console, err_console, resume_hint, same_command, say, user_errors
from .options import build_config, dataclass_options, with_options


@app.command()
@user_errors
def tasks(
    zoo_dir: Path | None = typer.Option(None, help="Zoo directory to look in first."),
    json_out: bool = typer.Option(False, "--json", help="Print the list as JSON (for other tools)."),
) -> None:
    """Every task: observation and action sizes, ε, horizon, what the victim is scored by, victims available."""
    import dataclasses
    import json

    from ..envs.catalog import task_infos

    infos = task_infos(zoo_dir)
    if json_out:
        print(json.dumps([dataclasses.asdict(i) for i in infos], indent=1))
        return
    table = Table(title="imap-rl tasks")
    table.add_column("task", no_wrap=True)
    for col in ("kind", "obs", "act", "ε", "horizon", "score"):
        table.add_column(col)
    for i in infos:
        eps = "–" if i.eps is None else f"{i.eps:g}"
        table.add_row(
            i.name,
            i.kind.replace("single-agent", "single"),
            str(i.obs_dim),
            str(i.act_dim),
            eps,
            str(i.horizon),
            i.score,
        )
    console.print(table)
    console.print("victims (--victim):", highlight=False)
    for i in infos:  # below the table, so that long specs wrap instead of being cut at 80 columns
        how = " --algo sac --her" if i.kind == "goal" else ""
        known = ", ".join(i.victims) or f"none here (train one: imap-rl train-victim --task {i.name}{how})"
        say(f"  {i.name}: {known}")


def train_victim(**options: Any) -> None:
    """Train a victim with Stable-Baselines3, measure it (success over 200 episodes on success tasks, else the
    return) and register it: --victim trained:NAME then finds it (registry: $IMAP_RL_VICTIMS or
    ~/.local/share/imap-rl/victims)."""
    from ..victim_training import TrainVictimConfig, command_line
    from ..victim_training import train_victim as run

    cfg = build_config(TrainVictimConfig, options)
    cfg.validate()
    last = [0.0]
    start: list[tuple[float, int]] = []  # (time, step) of the first report: a resumed training starts past 0

    def progress(step: int, total: int, mean_return: float) -> None:
        now = time.monotonic()
        if not start:
            start.append((now, step))
        if now - last[0] < (2.0 if err_console.is_terminal else 30.0) and step < total:
            return
        last[0] = now
        t0, s0 = start[0]
        rate = (step - s0) / (now - t0) if now > t0 and step > s0 else float("nan")
        digits = 0 if abs(mean_return) >= 100 else 2  # a sparse return (0 or 1 per episode) keeps its fraction
        ret = f"{mean_return:.{digits}f}" if mean_return == mean_return else "–"
        say(
            f"train-victim {cfg.registry_name}: {step}/{total} steps · return {ret} · "
            f"{'–' if rate != rate else f'{rate:.0f}'} steps/s · ETA {hms((total - step) / rate)}",
            err=True,
        )

    if cfg.checkpoint_every:
        resume_hint(f"{same_command()}  (the same command; a kill before the first checkpoint starts afresh)")
    card = run(cfg, progress, command=command_line())
    m = card.card["measured"]
    score = f"success {100 * m['success']:.1f} %" if "success" in m else f"return {m['return']:.1f}"
    say(f"{card.spec}: {score} over {m['episodes']} episodes · card {card.folder / 'card.json'}")


app.command("train-victim")(user_errors(with_options(train_victim, dataclass_options(TrainVictimConfig))))


@app.command("pack-victim")
@user_errors
def pack_victim(
    name: str = typer.Argument(..., help="A trained victim (its registry name, or a path to its folder)."),
    out: Path = typer.Option(
        ..., help="Folder to write <out>/<NAME>/ in (e.g. src/imap_rl/envs/victims/data/trained)."
    ),
) -> None:
    """Write a trained victim as attacks read it: its acting network only (SAC's actor, PPO's policy), without
    the critics and optimiser states a further training needs. It loads and acts as the full victim does
    (--victim trained:OUT/NAME, or registered by name where OUT is the registry); --init refuses it."""
    import json

    from ..envs.victims.trained import CARD, MODEL, pack

    dest = pack(name, out)
    before = json.loads((dest / CARD).read_text())["packed"]["from_bytes"]
    after = (dest / MODEL).stat().st_size
    say(f"packed trained:{name}: {MODEL} {before / 1e6:.2f} MB → {after / 1e6:.2f} MB · {dest}")
