"""The ``imap-rl`` command line: a thin layer over the library API.

Every command validates its input up front; a user error prints one ``error:`` line
and exits with code 2, and nothing is written.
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
from ..algo.config import AttackConfig
from ..envs.victims.training import TrainVictimConfig
from ..errors import ImapError
from ..evaluate import EvaluateConfig
from ..io import check_writable
from ..progress import UpdateLog, hms, score
from ..rundir import slug
from .options import build_config, dataclass_options, field_help, with_options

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


def user_errors(fn: F) -> F:
    @functools.wraps(fn)
    def wrapper(*args: Any, **kwargs: Any) -> Any:
        try:
            return fn(*args, **kwargs)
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
    from ..evaluate import evaluate as run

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
    cfg = build_config(EvaluateConfig, {**options, "attacks": attacks, "deterministic": not stochastic})
    cfg.validate()
    stamp = time.strftime("%Y%m%d-%H%M%S")
    path = out or Path("runs") / "eval" / f"{stamp}-{slug(task)}-{slug(cfg.victim or 'default')}.json"
    check_writable(path, "--out")
    with _progress() as bar:
        result = run(cfg, _episode_bars(bar, f"{task} · {cfg.victim or 'default victim'}"))
    clean = result["results"].get("none", {}).get("summary", {}).get("mean")
    ball = f" · ε={result['config']['eps']} ({cfg.norm})" if result["config"]["eps"] is not None else ""
    console.print(_results_table(f"{result['config']['task']} · {result['victim']}{ball}", result["results"], clean))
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
    from ..evaluate import evaluate as run

    target = released_target(spec)
    if target is not None:
        task, victim = target
        if not _given(ctx, "task"):
            options["task"] = task
        if not _given(ctx, "victim"):
            options["victim"] = victim
    attacks = tuple(attack) if attack else (*ATTACKS, "adversary")
    cfg = build_config(
        EvaluateConfig, {**options, "attacks": attacks, "deterministic": not stochastic, "adversary": spec}
    )
    cfg.validate()
    stamp = time.strftime("%Y%m%d-%H%M%S")
    path = out or Path("runs") / "eval" / f"{stamp}-{slug(cfg.task)}-{slug(cfg.victim or 'default')}-released.json"
    check_writable(path, "--out")
    with _progress() as bar:
        result = run(cfg, _episode_bars(bar, f"{cfg.task} · {cfg.victim or 'default victim'}"))
    clean = result["results"].get("none", {}).get("summary", {}).get("mean")
    title = f"{cfg.task} · {result['victim']} · ε={result['config']['eps']} ({cfg.norm}) · adversary: {spec}"
    console.print(_results_table(title, result["results"], clean))
    _write(path, result)


def _write(path: Path, result: dict[str, Any]) -> None:
    from ..io import atomic_write_json

    atomic_write_json(path, result)
    say(f"wrote {path}")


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
    target = out or file.parent / f"evaluation-{time.strftime('%Y%m%d-%H%M%S')}.json"
    check_writable(target, "--out")
    cfg.validate()
    if episodes is None and cfg.eval_episodes == 0:  # the run skipped its evaluation: nothing to replay
        episodes = EvaluateConfig.episodes
    with _progress() as bar:
        result = evaluate_adversary(
            cfg, adv, episodes=episodes, envs=envs, seed=seed, progress=_episode_bars(bar, "evaluate"), attacks=attacks
        )
    clean = result["results"].get("none", {}).get("summary", {}).get("mean")
    title = f"{cfg.task} · {result['victim']} · {cfg.method}/{cfg.schedule}"
    console.print(_results_table(title, result["results"], clean))
    _write(target, result)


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
    **options: Any,
) -> None:
    """Train an adversarial policy against a frozen victim, then evaluate the victim under it (--method auto: a short
    portfolio of attacks sharing --steps, the strongest reported)."""
    from ..attack import attack as run_attack

    if options["method"] == "auto":
        return _attack_auto(ctx, run_dir, resume, options)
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
    method, _, schedule = chosen[0].partition("+")
    cfg = build_config(AttackConfig, {**options, "method": method, "schedule": schedule or "const"})
    cfg.validate()
    chosen = check_portfolio(cfg, chosen)
    stamp = time.strftime("%Y%m%d-%H%M%S")
    where = run_dir or Path("runs") / "attack" / f"{stamp}-{slug(cfg.task_name)}-{slug(cfg.victim or 'default')}-auto"
    say(f"--method auto: {' and '.join(chosen)}, {cfg.steps // len(chosen):,} steps each, in {where}", err=True)
    show = _StudyProgress()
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


@app.command()
@user_errors
def sweep(
    spec: Path = typer.Argument(
        ...,
        help="Study spec (TOML): [study] name, tasks, victims, attacks, seeds, steps; "
        "[options] shared AttackConfig fields.",
    ),
    dir: Path = typer.Option(
        ...,
        "--dir",
        help="Study folder: every cell is an attack run directory in "
        "DIR/runs/<cell>; rerun the same command to resume.",
    ),
    backend: str = typer.Option(
        "ray", help="ray (embedded on this machine, or --address of a cluster) or local (a process pool)."
    ),
    address: str | None = typer.Option(
        None, help="Ray cluster address HOST:PORT (default: start Ray on this machine)."
    ),
    cpus_per_cell: float = typer.Option(
        1.0, help="CPUs each cell asks for (Ray resources; local: cells side by side = CPUs / this)."
    ),
    parallel: int | None = typer.Option(None, help="Cells side by side (default: CPUs / --cpus-per-cell)."),
    only: list[str] = typer.Option(
        [],
        "--only",
        help="Run only the cells whose names match this shell pattern (repeatable), e.g. "
        "--only 'point-umaze-*' for one row; --dry-run lists the names.",
    ),
    dry_run: bool = typer.Option(False, "--dry-run", help="Check the spec and list its cells; run nothing."),
) -> None:
    """Run a robustness study: every task × victim × attack × seed × budget of SPEC as one attack run each."""
    from ..studies.study import StudySpec, run_study, select_cells

    study = StudySpec.from_toml(spec)
    if dry_run:
        cells = select_cells(study.cells(), tuple(only))
        for c in cells:
            console.print(c.name, highlight=False)
        console.print(f"{len(cells)} cells")
        return
    show = _StudyProgress()
    try:
        result = run_study(
            study,
            dir,
            backend=backend,
            address=address,
            cpus_per_cell=cpus_per_cell,
            parallel=parallel,
            progress=show,
            only=tuple(only),
        )
    finally:
        show.close()
    table = Table(title=f"study {study.name} · {dir}")
    for col in ("cell", "status", "minutes", "error"):
        table.add_column(col, overflow="fold")
    for o in result.outcomes:
        colour = {"failed": "red", "done": "green"}.get(o.status, "")
        table.add_row(
            o.name,
            f"[{colour}]{o.status}[/]" if colour else o.status,
            f"{o.seconds / 60:.1f}" if o.seconds else "",
            o.error or "",
        )
    console.print(table)
    if result.failed:
        raise ImapError(
            f"{len(result.failed)} of {len(result.outcomes)} cells failed (listed above); the others "
            "are kept: fix the cause and run the same command again"
        )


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


@app.command()
@user_errors
def report(
    paths: list[Path] = typer.Argument(
        ..., help="Study folders (imap-rl sweep --dir), attack run directories, or folders of them."
    ),
    out: Path = typer.Option(
        ..., help="Report folder: table.md/.csv/.json/.tex, curves-*.png, bars-*.png, videos/, index.html."
    ),
    videos: bool = typer.Option(
        True, "--videos/--no-videos", help="Render one episode per victim under its strongest attack (GIF)."
    ),
    reference: Path | None = typer.Option(
        None,
        help="A published table (JSON, imap_rl.studies.comparison) to set beside ours: writes comparison.md/.json "
        "and a section of index.html (e.g. experiments/dense-zoo/paper.json).",
    ),
) -> None:
    """The paper-style table (victim rows × attack columns, mean over seeds with bootstrap 95 % intervals), curves and
    one HTML page."""
    from ..studies.report import report as make_report

    rep = make_report(paths, out, videos=videos, reference=reference)
    console.print((out / "table.md").read_text(), highlight=False, markup=False)
    if reference is not None:
        console.print((out / "comparison.md").read_text(), highlight=False, markup=False)
    if rep.unfinished:
        say(f"{len(rep.unfinished)} unfinished runs left out (listed in table.md)", err=True)
    say(f"wrote {len(rep.files)} files to {out} (open {out / 'index.html'})")


@app.command()
@user_errors
def records(
    paths: list[Path] = typer.Argument(..., help="Study folders or attack run directories."),
    out: Path = typer.Option(..., help="Folder to copy the records into (one folder per run)."),
    unfinished: bool = typer.Option(
        False,
        "--unfinished",
        help="Also copy each unfinished run's last checkpoint, so that a study's reuse resumes it on another "
        "machine (commit these at most once per stretch of work; its record replaces it when it finishes).",
    ),
) -> None:
    """Copy finished runs' small records (config, metrics, evaluation, adversary; no checkpoints) to commit them."""
    from ..studies.study import copy_records

    written = copy_records(paths, out, unfinished=unfinished)
    size = sum(f.stat().st_size for d in written for f in d.iterdir())
    say(f"copied {len(written)} records ({size / 1e6:.1f} MB) into {out}")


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
    from ..envs.victims.training import TrainVictimConfig, command_line
    from ..envs.victims.training import train_victim as run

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


def main() -> None:  # pragma: no cover - entry point for `python -m imap_rl`
    app()


if __name__ == "__main__":  # pragma: no cover
    main()
