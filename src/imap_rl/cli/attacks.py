"""``imap-rl attack`` (and ``--method auto``, the portfolio) and ``imap-rl render``."""

from __future__ import annotations

import shlex
import sys
import time
from pathlib import Path
from typing import Any

import typer
from rich.table import Table

from .. import offscreen  # noqa: F401 — before anything imports mujoco
from ..algo.config import AttackConfig, AttackSpec
from ..errors import ImapError
from ..io import check_writable
from ..progress import UpdateLog, score
from ..rundir import slug
from .app import (
    _episode_bars,
    _given,
    _progress,
    _refuse_given,
    _StudyProgress,
    app,
    console,
    err_console,
    resume_hint,
    same_command,
    say,
    user_errors,
)
from .evaluation import _results_table
from .options import build_config, dataclass_options, with_options


def attack(
    ctx: typer.Context,
    run_dir: Path | None = typer.Option(
        None, help="Run directory (default: runs/attack/<time>-<task>-<victim>-<method>-<schedule>-s<seed>)."
    ),
    resume: Path | None = typer.Option(
        None,
        help="Continue the interrupted run in this directory from its last "
        "checkpoint (its settings are taken from its config.json).",
    ),
    space: Path | None = typer.Option(
        None,
        help="--method search: a TOML file of search-space settings over the defaults (methods, lr, ent_coef, "
        "clip, minibatch, rollout = [[envs, steps per update], …], trial_fraction, eta, rungs).",
    ),
    **options: Any,
) -> None:
    """Train an adversarial policy against a frozen victim, then evaluate the victim under it (--method auto: a short
    portfolio of attacks sharing --steps, the strongest reported)."""
    from ..attack import attack as run_attack

    if options["method"] == "auto":
        return _attack_auto(ctx, run_dir, resume, options)
    if options["method"] == "search":
        return _attack_search(ctx, run_dir, resume, space, options)
    if space is not None:
        raise ImapError("--space is for --method search")
    cfg = None
    if resume is not None:
        _refuse_given(ctx, {"resume"}, f"a resumed run keeps the settings in {resume / 'config.json'}")
    if resume is None:
        cfg = build_config(AttackConfig, options)
        cfg.validate()
    with _progress() as bar:
        state: dict[str, Any] = {}

        def on_start(run: Any, c: AttackConfig, step: int) -> None:
            say(f"run directory: {run.path}", err=True)
            resume_hint(f"imap-rl attack --resume {shlex.quote(str(run.path))}")
            state["name"] = f"{c.method}/{c.schedule} vs {c.victim or c.task}"
            say(f"training {state['name']}: {c.updates * c.steps_per_update:,} steps", err=True)
            state["tid"] = bar.add_task("starting", total=c.updates * c.steps_per_update, completed=step)
            state["log"] = UpdateLog(c.updates * c.steps_per_update, step)  # the log lines' rate and ETA

        def on_update(row: dict[str, float], c: AttackConfig) -> None:
            if err_console.is_terminal:
                bar.update(state["tid"], completed=row["step"], description=f"{score(row)} · τ {row['tau']:.2f}")
            else:  # not a terminal: one log line per update
                print(state["log"].line(row), file=sys.stderr, flush=True)

        outcome = run_attack(
            cfg,
            run_dir=run_dir,
            resume=resume,
            on_update=on_update,
            eval_progress=_episode_bars(bar, "evaluate"),
            on_start=on_start,
        )
    result = outcome.evaluation
    if not result["results"]:  # --eval-episodes 0: trained, not measured
        say(f"no evaluation (--eval-episodes 0); measure it with: imap-rl evaluate --adversary {outcome.run_dir}")
        say(f"run directory: {outcome.run_dir}")
        return
    clean = result["results"].get("none", {}).get("summary", {}).get("mean")
    c = result["config"]
    where = f" · ε={result['eps']} ({c['norm']}, {c['threat']})" if result["eps"] is not None else ""
    console.print(
        _results_table(
            f"{c['task']} · {result['victim']} · {c['method']}/{c['schedule']}{where}", result["results"], clean
        )
    )
    say(f"run directory: {outcome.run_dir}")


def _attack_auto(ctx: typer.Context, run_dir: Path | None, resume: Path | None, options: dict[str, Any]) -> None:
    """``--method auto``: the portfolio of :mod:`imap_rl.studies.portfolio` as a small study in the run directory."""
    from ..studies.portfolio import attack_portfolio, check_portfolio, portfolio_for

    if resume is not None:
        raise ImapError("--method auto resumes by running the same command with the same --run-dir")
    if _given(ctx, "schedule"):
        raise ImapError("--schedule: --method auto runs its own attacks (each with its schedule)")
    chosen = portfolio_for(options["task"])
    first = AttackSpec.parse(chosen[0])
    cfg = build_config(AttackConfig, {**options, "method": first.method, "schedule": first.schedule})
    cfg.validate()
    chosen = check_portfolio(cfg, chosen)
    stamp = time.strftime("%Y%m%d-%H%M%S")
    where = run_dir or Path("runs") / "attack" / f"{stamp}-{slug(cfg.task_name)}-{slug(cfg.victim or 'default')}-auto"
    say(f"--method auto: {' and '.join(chosen)}, {cfg.steps // len(chosen):,} steps each, in {where}", err=True)
    show = _StudyProgress()
    resume_hint(same_command())
    try:
        result = attack_portfolio(cfg, where, attacks=chosen, progress=show)
    finally:
        show.close()
    pct = result.metric != "return"
    table = Table(title=f"{cfg.task_name} · {cfg.victim or 'default victim'} · --method auto ({result.metric})")
    for col in ("attack", "steps", "victim under attack", "no attack", "run directory"):
        table.add_column(col, overflow="fold")
    for r in result.ranking:
        fmt = (lambda x: f"{100 * x:.1f} %") if pct else (lambda x: f"{x:.1f}")
        table.add_row(r["attack"], f"{r['steps']:,}", fmt(r["value"]), fmt(r["clean"]), r["run_dir"])
    console.print(table)
    say(f"strongest: {result.best['attack']} · {where / 'portfolio.json'}")


def _attack_search(
    ctx: typer.Context, run_dir: Path | None, resume: Path | None, space_file: Path | None, options: dict[str, Any]
) -> None:
    """``--method search``: :mod:`imap_rl.studies.search` in the run directory."""
    import tomllib

    from ..studies.search import METRIC, SearchSpace, check_search, worst_case_search

    if resume is not None:
        raise ImapError("--method search resumes by running the same command with the same --run-dir")
    if _given(ctx, "schedule"):
        raise ImapError("--schedule: --method search trains constant-τ attacks")
    space = SearchSpace()
    if space_file is not None:
        try:
            space = SearchSpace.from_dict(tomllib.loads(space_file.read_text()))
        except FileNotFoundError:
            raise ImapError(f"--space {space_file} does not exist") from None
        except (tomllib.TOMLDecodeError, TypeError) as exc:
            raise ImapError(f"--space {space_file}: {exc}") from None
    method = options["method"] if options.get("method") not in ("search", None) else "pc"
    cfg = build_config(AttackConfig, {**options, "method": method})
    plan = check_search(cfg, space)
    stamp = time.strftime("%Y%m%d-%H%M%S")
    where = run_dir or Path("runs") / "attack" / f"{stamp}-{slug(cfg.task_name)}-{slug(cfg.victim or 'default')}-search"
    check_writable(where, "run directory", folder=True)
    say(
        f"--method search: {plan['budget']:,} steps in all, trials of up to {plan['trial_steps']:,} "
        f"(first rung {plan['grace']:,}), in {where}",
        err=True,
    )
    resume_hint(same_command())
    result = worst_case_search(cfg, where, space, progress=lambda line: say(line, err=True))
    record = result.record
    table = Table(title=f"{cfg.task_name} · {cfg.victim or 'default victim'} · --method search")
    for col in ("trial", "attack", "lr", "ent", "clip", "minibatch", "envs × steps", "steps", "train return", "status"):
        table.add_column(col, overflow="fold")
    for t in sorted(
        record["trials"], key=lambda t: (t["status"] != "finished", t[METRIC] if t[METRIC] is not None else 1e30)
    ):
        s = t["settings"]
        table.add_row(
            t["trial"], s["method"], f"{s['lr']:g}", f"{s['ent_coef']:g}", f"{s['clip']:g}", str(s["minibatch"]),
            f"{s['rollout'][0]} × {s['rollout'][1]}", f"{t['steps']:,}",
            "–" if t[METRIC] is None else f"{t[METRIC]:.1f}", t["status"],
        )  # fmt: skip
    console.print(table)
    results = result.evaluation["results"]
    clean = results.get("none", {}).get("summary", {}).get("mean")
    console.print(
        _results_table(f"winner {record['winner']['trial']} ({record['winner']['settings']['method']})", results, clean)
    )
    say(
        f"spent {record['spent_steps']:,} steps ({record['losing_steps']:,} on trials that lost) in "
        f"{record['wall_seconds'] / 60:.1f} min · {where / 'search.json'}"
    )


# every AttackConfig field is an option (nested PPO and bonus settings in their own help panels)
app.command("attack")(
    user_errors(
        with_options(attack, dataclass_options(AttackConfig, panels={"ppo": "PPO", "bonus": "Intrinsic bonus"}))
    )
)


@app.command()
@user_errors
def render(
    out: Path = typer.Option(..., help="Video file: .mp4 (H.264) or .gif."),
    task: str = typer.Option("hopper", help="Task or game."),
    victim: str | None = typer.Option(None, help="Victim spec (default: the task's)."),
    adversary: Path | None = typer.Option(
        None, help="Attack RUN_DIR (or adversary .pt) whose trained adversary acts; task and victim come from the run."
    ),
    attack: str = typer.Option("none", help="Without --adversary: none, random, or (games) zoo."),
    seed: int = typer.Option(0, help="Episode seed (episode `seed` of `imap-rl evaluate`)."),
    max_steps: int = typer.Option(1000, help="Stop after this many steps."),
    fps: int = typer.Option(30, help="Frames per second of the video."),
) -> None:
    """Render one episode offscreen (MuJoCo EGL) to a video: the victim under no attack, noise, the zoo opponent or a
    trained adversary."""
    from ..envs.threats import make_threat
    from ..evaluate import baseline_attacks
    from ..studies.video import record_episode, write_video

    if out.suffix.lower() not in (".mp4", ".gif"):
        raise ImapError(f"--out must end in .mp4 or .gif, got {out.name}")
    if max_steps < 1 or fps < 1:
        raise ImapError("--max-steps and --fps must be ≥ 1")
    check_writable(out, "--out")  # before the episode is rendered
    if adversary is not None:
        from ..algo.adversary import load_adversary

        adv = load_adversary(adversary / "adversary.pt" if adversary.is_dir() else adversary)
        cfg = AttackConfig.from_dict(adv.meta["config"])
        threat = make_threat(
            cfg.task,
            cfg.victim,
            1,
            threat=cfg.threat,
            eps=cfg.eps,
            norm=cfg.norm,  # type: ignore[arg-type]
            render_mode="rgb_array",
        )
        fn: Any = lambda obs, rngs: adv.act(obs)  # noqa: E731
        label = f"adversary of {adversary}"
    else:
        from ..evaluate import EvaluateConfig

        EvaluateConfig(task=task, victim=victim, attacks=(attack,), episodes=1).validate()
        threat = make_threat(task, victim, 1, render_mode="rgb_array")
        fn = baseline_attacks(task, (attack,), "linf", threat.act_dim)[attack]
        label = attack
    try:
        frames, info = record_episode(threat, fn, seed, max_steps)
    finally:
        threat.close()
    write_video(out, frames, fps)
    say(f"wrote {out}: {len(frames)} frames, {label}, " + ", ".join(f"{k} {v}" for k, v in info.items()))
