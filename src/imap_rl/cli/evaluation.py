"""``imap-rl evaluate``: a victim with no attack, under random noise, a trained or a released adversary."""

from __future__ import annotations

import time
from pathlib import Path
from typing import Any

import typer
from rich.table import Table

from .. import offscreen  # noqa: F401 — before anything imports mujoco
from ..algo.config import AttackConfig
from ..errors import ImapError
from ..evaluate import EvaluateConfig
from ..io import check_writable
from ..rundir import slug
from .app import _episode_bars, _given, _progress, _refuse_given, _write, app, console, user_errors
from .options import build_config, dataclass_options, field_help, with_options


def evaluate(
    ctx: typer.Context,
    attack: list[str] | None = typer.Option(
        None, help=field_help(EvaluateConfig, "attacks") + " Repeatable; default: all of the task's."
    ),
    stochastic: bool = typer.Option(
        False, "--stochastic", help="Sample the victim's actions (EvaluateConfig.deterministic = False)."
    ),
    out: Path | None = typer.Option(None, help="JSON output file (default: runs/eval/<time>-<task>-<victim>.json)."),
    zoo_dir: Path | None = typer.Option(
        None, help="Zoo directory (default: $IMAP_RL_ZOO, ../shared/zoo, then the download cache)."
    ),
    adversary: Path | None = typer.Option(
        None,
        help="Re-evaluate a trained adversary: an attack RUN_DIR (or an adversary .pt file inside one); task, "
        "victim, ε and threat come from the run, --episodes and --envs default to the run's (its final evaluation "
        "replayed exactly); --attack may name adversary. Or: "
        + field_help(EvaluateConfig, "adversary")
        + " Its --task and --victim default to the ones it was released against; it runs beside none and random.",
    ),
    **options: Any,
) -> None:
    """Victim return with no attack and under random ε-noise, over seeded episodes (and under a trained adversary)."""
    from ..envs.tasks import resolve_task
    from ..evaluate import ATTACKS, GAME_ATTACKS

    if zoo_dir is not None:
        import os

        os.environ["IMAP_RL_ZOO"] = str(zoo_dir)
    if adversary is not None and str(adversary).startswith("released:"):
        return _evaluate_released(ctx, str(adversary), attack, stochastic, out, options)
    if adversary is not None:
        _refuse_given(
            ctx,
            {"adversary", "episodes", "envs", "seed", "out", "attack", "zoo_dir"},
            "task, victim, ε, norm, victim sampling and simulation come from the --adversary run",
        )
        return _evaluate_adversary(
            adversary,
            options["episodes"] if _given(ctx, "episodes") else None,
            options["envs"] if _given(ctx, "envs") else None,
            options["seed"],
            out,
            tuple(attack) if attack else None,
        )
    task = options["task"]
    attacks = tuple(attack) if attack else (GAME_ATTACKS if resolve_task(task).is_game else ATTACKS)
    _run_evaluation(build_config(EvaluateConfig, {**options, "attacks": attacks, "deterministic": not stochastic}), out)


def _run_evaluation(cfg: EvaluateConfig, out: Path | None) -> None:
    """Evaluate ``cfg`` (checked first, and the output's folder too), print its table and write its JSON."""
    from ..evaluate import evaluate as run

    cfg.validate()
    stamp = time.strftime("%Y%m%d-%H%M%S")
    released = "-released" if cfg.adversary else ""
    path = out or Path("runs") / "eval" / f"{stamp}-{slug(cfg.task)}-{slug(cfg.victim or 'default')}{released}.json"
    check_writable(path, "--out")
    with _progress() as bar:
        result = run(cfg, _episode_bars(bar, f"{cfg.task} · {cfg.victim or 'default victim'}"))
    clean = result["results"].get("none", {}).get("summary", {}).get("mean")
    ball = f" · ε={result['config']['eps']} ({cfg.norm})" if result["config"]["eps"] is not None else ""
    title = f"{result['config']['task']} · {result['victim']}{ball}" + (
        f" · adversary: {cfg.adversary}" if released else ""
    )
    console.print(_results_table(title, result["results"], clean))
    _write(path, result)


# the evaluation settings are EvaluateConfig's fields (attacks and deterministic: --attack, --stochastic above)
app.command("evaluate")(
    user_errors(
        with_options(
            evaluate, dataclass_options(EvaluateConfig, skip=frozenset({"attacks", "deterministic", "adversary"}))
        )
    )
)


def _evaluate_released(
    ctx: typer.Context, spec: str, attack: list[str] | None, stochastic: bool, out: Path | None, options: Any
) -> None:
    """A released ATLA attacker as the attack named adversary, beside the task's baselines."""
    from ..envs.victims.released import released_target
    from ..evaluate import ATTACKS

    target = released_target(spec)
    if target is not None:
        task, victim = target
        if not _given(ctx, "task"):
            options["task"] = task
        if not _given(ctx, "victim"):
            options["victim"] = victim
    attacks = tuple(attack) if attack else (*ATTACKS, "adversary")
    options = {**options, "attacks": attacks, "deterministic": not stochastic, "adversary": spec}
    _run_evaluation(build_config(EvaluateConfig, options), out)


def _evaluate_adversary(
    path: Path,
    episodes: int | None,
    envs: int | None,
    seed: int,
    out: Path | None,
    attacks: tuple[str, ...] | None = None,
) -> None:
    """Re-evaluate a run's adversary; episodes and envs default to the run's, which replays its final evaluation."""
    from ..algo.adversary import load_adversary
    from ..evaluate import evaluate_adversary

    for flag, value in (("--episodes", episodes), ("--envs", envs)):
        if value is not None and value < 1:
            raise ImapError(f"{flag} must be ≥ 1, got {value}")

    file = path / "adversary.pt" if path.is_dir() else path
    if path.is_dir() and not file.exists():
        raise ImapError(f"{path} holds no adversary.pt (is the run finished? `imap-rl attack --resume {path}`)")
    adv = load_adversary(file)
    cfg = AttackConfig.from_dict(adv.meta["config"])
    recorded = _recorded_victim_files(file.parent)
    target = out or file.parent / f"evaluation-{time.strftime('%Y%m%d-%H%M%S')}.json"
    check_writable(target, "--out")
    cfg.validate()
    if episodes is None and cfg.eval_episodes == 0:  # the run skipped its evaluation: nothing to replay
        episodes = EvaluateConfig.episodes
    with _progress() as bar:
        result = evaluate_adversary(
            cfg,
            adv,
            episodes=episodes,
            envs=envs,
            seed=seed,
            progress=_episode_bars(bar, "evaluate"),
            attacks=attacks,
            victim_files=recorded,
        )
    clean = result["results"].get("none", {}).get("summary", {}).get("mean")
    title = f"{cfg.task} · {result['victim']} · {cfg.method}/{cfg.schedule}"
    console.print(_results_table(title, result["results"], clean))
    _write(target, result)


def _recorded_victim_files(run: Path) -> dict[str, str] | None:
    """The victim files (path → sha256) the run in folder ``run`` recorded, if the adversary sits in a run."""
    import json

    from ..rundir import RUN_FORMAT

    try:
        header = json.loads((run / "config.json").read_text())
    except (OSError, ValueError):
        return None
    files = header.get("files") if isinstance(header, dict) and header.get("format") == RUN_FORMAT else None
    if files is not None and not (
        isinstance(files, dict) and all(isinstance(k, str) and isinstance(v, str) for k, v in files.items())
    ):
        raise ImapError(f'{run / "config.json"}: "files" must map file paths to sha256 digests')
    return files


def _results_table(title: str, results: dict[str, Any], clean: float | None = None) -> Table:
    table = Table(title=title)
    game = any("asr" in r["summary"] for r in results.values())
    sparse = any("success" in r["summary"] for r in results.values())
    cols = (
        ("opponent", "episodes", "ASR", "95 % CI", "victim wins", "draws", "mean length")
        if game
        else ("attack", "episodes", "success", "95 % CI", "mean return", "std", "mean length")
        if sparse
        else ("attack", "episodes", "mean return", "std", "min", "max", "mean length", "vs clean")
    )
    for col in cols:
        first = col in ("attack", "opponent")
        table.add_column(col, justify="left" if first else "right", no_wrap=first, min_width=9 if first else None)

    def rate(s: dict[str, Any], key: str) -> tuple[str, str]:  # a rate and its Wilson interval, in %
        lo, hi = s[f"{key}_ci95"]
        return f"{100 * s[key]:.1f} %", f"{100 * lo:.1f}–{100 * hi:.1f} %"

    for name, r in results.items():
        s = r["summary"]
        if game:
            table.add_row(
                name,
                str(s["episodes"]),
                *rate(s, "asr"),
                f"{100 * s['victim_win_rate']:.1f} %",
                f"{100 * s['draw_rate']:.1f} %",
                f"{s['mean_length']:.1f}",
            )
            continue
        if sparse:
            table.add_row(
                name,
                str(s["episodes"]),
                *rate(s, "success"),
                f"{s['mean']:.1f}",
                f"{s['std']:.1f}",
                f"{s['mean_length']:.1f}",
            )
            continue
        rel = f"{100 * s['mean'] / clean:.0f} %" if clean else ""
        table.add_row(
            name,
            str(s["episodes"]),
            f"{s['mean']:.1f}",
            f"{s['std']:.1f}",
            f"{s['min']:.1f}",
            f"{s['max']:.1f}",
            f"{s['mean_length']:.1f}",
            rel,
        )
    return table
