"""``imap-rl attack --method search``: a budgeted worst-case search over attacks and PPO settings on Ray Tune.

Where the portfolio (:mod:`.portfolio`) runs two fixed attacks, the search samples trials from
:class:`SearchSpace` — the attack (SA-RL or an IMAP regulariser) and the PPO settings that decide how hard a
budget is used: learning rate, entropy coefficient, clip range, minibatch size (at 10 epochs, the gradient steps
per sample: 2048 is the paper's reference, 64 the ATLA release's), environments × steps per update — and lets
Ray Tune's ASHA scheduler (asynchronous successive halving, one bracket) stop the trials whose victim return in
training is not among the lowest third at each rung (``grace``, ``3·grace``, ``9·grace`` steps). A trial is an
ordinary attack run (``RUN_DIR/trials/trial-NNNNN``) that reports every update; the trials that reach the full
``trial_steps`` are evaluated like any attack. The budget ``--steps`` is the total over all trials: when the
trials have spent it, Tune stops the search (:class:`_Budget`, a Tune stopper). The winner is the finished trial
with the lowest victim return in training (its last ``victim_return_recent``; not its evaluation, which would
select on the very episodes it is scored on); its evaluation becomes ``RUN_DIR/evaluation.json`` (key
``adversary``) and ``RUN_DIR/search.json`` records every trial (settings, steps, curve summary, outcome), the
steps spent on trials that lost, and the wall time.

Determinism and resume: trials run one at a time, each with both cores (MuJoCo in two threads, the critics in
their own process), so ASHA's decisions depend on the results alone and the same seed gives the same search. The
search resumes by running the same command again: nothing of Tune's own state is read back (it is pickled, and
nothing from a file may run code); instead the trials are drawn again from the seed, each trial replays to Tune
what its run directory holds (the metrics it wrote, instantly) and trains on from its last checkpoint with the exact
resume of any attack run, so Tune sees the same reports and takes the same decisions.
"""

from __future__ import annotations

import csv
import dataclasses
import json
import os
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from ..algo.config import AttackConfig
from ..errors import ImapError
from ..io import atomic_write_bytes, atomic_write_json

SEARCH_FORMAT = "imap-rl/search"
METRIC = "victim_return_recent"
"""What a trial is judged by: the victim's mean return over the last episodes in training (lower: stronger)."""


@dataclass(frozen=True)
class SearchSpace:
    """What a trial may use (each drawn uniformly) and how the budget is split. The defaults cover the paper's
    reference settings (lr 3e-4, no entropy bonus, clip 0.2, minibatch 2048, 64 × 8192) and the ATLA release's
    (minibatches of 64, entropy up to 1e-3, clip 0.4)."""

    methods: tuple[str, ...] = ("sa-rl", "sc", "pc", "r", "d")
    lr: tuple[float, ...] = (3e-5, 1e-4, 3e-4, 1e-3)
    ent_coef: tuple[float, ...] = (0.0, 1e-3)
    clip: tuple[float, ...] = (0.2, 0.4)
    minibatch: tuple[int, ...] = (2048, 512, 64)
    rollout: tuple[tuple[int, int], ...] = ((64, 8192), (16, 2048))
    """(envs, steps per update) pairs."""
    trial_fraction: float = 0.25
    """A finished trial's steps as a fraction of the budget: 5M of a 20M budget."""
    eta: int = 3
    """ASHA's reduction factor: a third of the trials that reach a rung go on."""
    rungs: int = 3
    """Rungs below the full trial: grace = trial steps / eta^rungs."""
    max_trials: int = 1000
    """An upper bound on the trials drawn; the budget ends the search long before."""

    KEYS = ("methods", "lr", "ent_coef", "clip", "minibatch", "rollout")

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> SearchSpace:
        fields = {f.name for f in dataclasses.fields(cls)}
        unknown = sorted(set(d) - fields)
        if unknown:
            raise ImapError(f"search space: unknown key {unknown[0]!r}; known: {', '.join(sorted(fields))}")

        def value(v: Any) -> Any:
            return tuple(tuple(x) if isinstance(x, list) else x for x in v) if isinstance(v, list) else v

        return cls(**{k: value(v) for k, v in d.items()})

    def validate(self) -> None:
        from ..algo.config import AttackSpec

        for key in self.KEYS:
            if not getattr(self, key):
                raise ImapError(f"search space: {key} is empty")
        for m in self.methods:
            spec = AttackSpec.parse(m)
            if spec.schedule != "const" or spec.variant:
                raise ImapError(f"search space: methods are plain attacks (sa-rl, sc, pc, r, d), not {m!r}")
        if not 0 < self.trial_fraction <= 1:
            raise ImapError(f"search space: trial_fraction must be in (0, 1], got {self.trial_fraction}")
        if self.eta < 2 or self.rungs < 1:
            raise ImapError("search space: eta must be ≥ 2 and rungs ≥ 1")


@dataclass
class SearchResult:
    run_dir: Path
    evaluation: dict[str, Any]
    record: dict[str, Any] = field(default_factory=dict)

    @property
    def winner(self) -> dict[str, Any]:
        return dict(self.record["winner"])


def trial_settings(space: SearchSpace, seed: int, count: int) -> list[dict[str, Any]]:
    """The first ``count`` trials' settings, drawn from ``space`` with Tune's own sampler seeded by ``seed`` (the
    same seed, the same trials, in the same order)."""
    import numpy as np
    from ray import tune

    domains = {
        "method": tune.choice(list(space.methods)),
        "lr": tune.choice(list(space.lr)),
        "ent_coef": tune.choice(list(space.ent_coef)),
        "clip": tune.choice(list(space.clip)),
        "minibatch": tune.choice(list(space.minibatch)),
        "rollout": tune.choice(list(range(len(space.rollout)))),
    }
    rng = np.random.RandomState(seed)
    out = []
    for _ in range(count):
        drawn = {k: d.sample(random_state=rng) for k, d in domains.items()}
        drawn["rollout"] = tuple(space.rollout[int(drawn["rollout"])])
        out.append({k: v.item() if hasattr(v, "item") else v for k, v in drawn.items()})
    return out


def own_settings(cfg: AttackConfig, space: SearchSpace) -> dict[str, Any]:
    """Trial 0: the command's own attack and PPO settings (by default the paper's reference), so the search starts
    from the reference grid's setting (ASHA runs the first trial to the end)."""
    method = cfg.method if cfg.method in space.methods else space.methods[0]
    return {
        "method": method,
        "lr": cfg.ppo.lr,
        "ent_coef": cfg.ppo.ent_coef,
        "clip": cfg.ppo.clip,
        "minibatch": cfg.ppo.minibatch,
        "rollout": (cfg.envs, cfg.steps_per_update),
    }


def _plan(cfg: AttackConfig, space: SearchSpace) -> dict[str, int]:
    """Trial steps and ASHA's grace period for budget ``cfg.steps``; an ImapError if a trial cannot reach its first
    rung with one update of the largest rollout."""
    largest = max(n for _, n in (*space.rollout, (cfg.envs, cfg.steps_per_update)))
    trial = int(cfg.steps * space.trial_fraction) // largest * largest
    grace = trial // space.eta**space.rungs
    if grace < largest:
        need = largest * space.eta**space.rungs / space.trial_fraction
        raise ImapError(
            f"--steps {cfg.steps}: a search needs at least {int(need):,} steps (a trial's first rung, "
            f"{largest:,} × {space.eta}^{space.rungs} steps, at {space.trial_fraction:g} of the budget per trial)"
        )
    return {"budget": cfg.steps, "trial_steps": trial, "grace": grace}


def trial_config(cfg: AttackConfig, settings: dict[str, Any], trial_steps: int) -> AttackConfig:
    """The attack run of one trial: ``cfg`` with the trial's settings, both cores for it."""
    envs, per_update = settings["rollout"]
    ppo = dataclasses.replace(
        cfg.ppo,
        lr=float(settings["lr"]),
        ent_coef=float(settings["ent_coef"]),
        clip=float(settings["clip"]),
        minibatch=min(int(settings["minibatch"]), int(per_update)),
    )
    steps = trial_steps // per_update * per_update
    return dataclasses.replace(
        cfg,
        method=str(settings["method"]),
        schedule="const",
        envs=int(envs),
        steps_per_update=int(per_update),
        steps=steps,
        ppo=ppo,
        sim_threads=2,
        torch_threads=1,  # beside the critics' process and MuJoCo's threads, one torch thread is the fastest
    )


def check_search(cfg: AttackConfig, space: SearchSpace) -> dict[str, int]:
    """Everything a search is refused for, before anything is written; returns its plan."""
    from ..envs.tasks import resolve_task

    if not isinstance(cfg.task, str) or not (cfg.victim is None or isinstance(cfg.victim, str)):
        raise ImapError("--method search: give the task and victim by name, not as objects")
    if resolve_task(cfg.task).kind != "dense":
        raise ImapError(f"--method search: {cfg.task} is not a dense-reward task (the search ranks victim returns)")
    space.validate()
    plan = _plan(cfg, space)
    for settings in [
        {"method": m, "lr": space.lr[0], "ent_coef": space.ent_coef[0], "clip": space.clip[0],
         "minibatch": b, "rollout": r}
        for m in space.methods for b in space.minibatch for r in space.rollout
    ]:  # fmt: skip
        trial_config(cfg, settings, plan["trial_steps"]).validate()
    return plan


def _rows(run_dir: Path) -> list[dict[str, str]]:
    """A trial's metric rows, as far as they were written whole. Those past its last checkpoint are what a resume
    trains again, to the same numbers (exact resume), so they are replayed too: a trial ASHA stopped between two
    checkpoints is stopped again without training."""
    metrics = run_dir / "metrics.csv"
    if not metrics.is_file():
        return []
    rows: list[dict[str, str]] = []
    with metrics.open(newline="") as f:
        for r in csv.DictReader(f):
            try:  # a row cut short by a kill ends the replay
                int(r["update"]), int(r["step"]), float(r[METRIC] or "nan"), float(r["victim_return"] or "nan")
            except (KeyError, TypeError, ValueError):
                break
            rows.append(r)
    return rows


def _report(row: dict[str, Any]) -> dict[str, float]:
    """What Tune sees of an update (no metric before the first finished episodes: ASHA then waits)."""
    import math

    out: dict[str, float] = {"steps": int(row["step"])}
    for key in (METRIC, "victim_return"):
        value = float(row[key]) if row.get(key) not in (None, "") else math.nan
        if math.isfinite(value):
            out[key] = value
    return out


def _identity(cfg: AttackConfig) -> dict[str, Any]:
    """The settings that make a trial what it is (timing-only ones, e.g. thread counts, may differ on resume)."""
    from ..algo.settings import settings_of

    timing = {k for k, s in settings_of(AttackConfig).items() if s.role == "timing"}
    return {k: v for k, v in cfg.to_dict().items() if k not in timing}


def _send(tune: Any, row: dict[str, Any]) -> None:
    report = _report(row)
    if METRIC in report:  # before the first finished episodes there is nothing to judge
        tune.report(report)


def _run_trial(config: dict[str, Any]) -> None:
    """One trial, inside Tune: replay what its run directory holds, then train on (an attack run, exact resume)."""
    from ray import tune

    from ..attack import attack
    from ..rundir import RunDir

    base = AttackConfig.from_dict(config["base"])
    settings = {k: (tuple(v) if isinstance(v, list) else v) for k, v in config["settings"].items()}
    cfg = trial_config(base, settings, int(config["trial_steps"]))
    run_dir = Path(config["run_dir"])
    finished = (run_dir / "evaluation.json").is_file()
    rows = _rows(run_dir) if run_dir.exists() else []
    rows = [r for r in rows if finished or int(r["step"]) < cfg.steps]  # the last one waits for the evaluation
    for row in rows:
        _send(tune, row)
    if finished:
        return
    replayed = max((int(r["step"]) for r in rows), default=0)
    if run_dir.exists() and not (run_dir / "checkpoint.json").exists():
        import shutil

        shutil.rmtree(run_dir)  # killed before its first checkpoint: nothing to keep

    last: list[dict[str, Any]] = []

    def on_update(row: dict[str, Any], c: AttackConfig) -> None:
        if int(row["step"]) <= replayed:  # trained again after a resume: Tune has seen it
            return
        if int(row["step"]) >= c.steps:  # the last update: reported once evaluated (ASHA stops a trial at max_t)
            last.append(row)
        else:
            _send(tune, row)

    if run_dir.exists():
        _, header = RunDir.open(run_dir)
        if _identity(AttackConfig.from_dict(header["config"])) != _identity(cfg):
            raise ImapError(f"{run_dir} holds another trial's settings; move the search aside to start afresh")
        attack(resume=run_dir, on_update=on_update)
    else:
        attack(cfg, run_dir=run_dir, on_update=on_update)
    for row in last:
        _send(tune, row)


def _budget_stopper(budget: int) -> Any:
    from ray.tune import Stopper

    class Budget(_Budget, Stopper):
        pass

    return Budget(budget)


class _Budget:
    """A Tune stopper: ends the search once the trials' steps add up to the budget (each trial counts the most
    steps it reported)."""

    def __init__(self, budget: int):
        self.budget, self.spent = budget, {}  # type: ignore[var-annotated]

    def __call__(self, trial_id: str, result: dict[str, Any]) -> bool:
        self.spent[trial_id] = max(self.spent.get(trial_id, 0), int(result.get("steps", 0)))
        return False

    def stop_all(self) -> bool:
        return sum(self.spent.values()) >= self.budget


def _progress_callback(
    progress: Any, stopper: _Budget, names: list[str], settings: list[dict[str, Any]], trial_steps: int
) -> Any:
    """A Tune callback giving ``progress`` a line when a trial starts or ends and every 30 s in between."""
    from ray.tune import Callback

    class Lines(Callback):
        last = 0.0

        def _line(self, trial: Any, what: str, result: dict[str, Any] | None = None) -> None:
            i = int(trial.config["index"])
            s = settings[i]
            where = f" · step {result['steps']:,} · victim return {result[METRIC]:.1f}" if result else ""
            spent = sum(stopper.spent.values())
            progress(
                f"search: {names[i]} ({s['method']}, lr {s['lr']:g}, minibatch {s['minibatch']}, "
                f"{s['rollout'][0]}×{s['rollout'][1]}) {what}{where} · spent {spent:,}/{stopper.budget:,} steps"
            )

        def on_trial_start(self, iteration: int, trials: list[Any], trial: Any, **info: Any) -> None:
            self._line(trial, "started")

        def on_trial_result(self, iteration: int, trials: list[Any], trial: Any, result: dict, **info: Any) -> None:
            if time.monotonic() - self.last >= 30:
                self.last = time.monotonic()
                self._line(trial, "running", result)

        def on_trial_complete(self, iteration: int, trials: list[Any], trial: Any, **info: Any) -> None:
            result = trial.last_result if METRIC in (trial.last_result or {}) else None
            stopped = result is not None and result["steps"] < trial_steps
            self._line(trial, "stopped" if stopped else "ended", result)

    return Lines()


def worst_case_search(
    cfg: AttackConfig, run_dir: Path | str, space: SearchSpace | None = None, progress: Any = None
) -> SearchResult:
    """Run the search of the module doc on ``cfg``'s task and victim with ``cfg.steps`` steps in all (resumable:
    the same call again goes on); ``cfg.method``, ``schedule`` and the PPO settings the space draws are ignored."""
    import ray
    from ray import tune
    from ray.tune.schedulers import AsyncHyperBandScheduler

    space = space or SearchSpace()
    plan = check_search(cfg, space)
    run_dir = Path(run_dir).resolve()
    trials_dir = run_dir / "trials"
    trials_dir.mkdir(parents=True, exist_ok=True)
    spec_path = run_dir / "search-spec.json"
    spec = {"format": SEARCH_FORMAT, "config": cfg.to_dict(), "space": dataclasses.asdict(space), **plan}
    if spec_path.exists():
        if json.loads(spec_path.read_text()) != json.loads(json.dumps(spec)):
            raise ImapError(f"{run_dir} holds a search with other settings ({spec_path}); choose another --run-dir")
    else:
        atomic_write_json(spec_path, spec)
    settings = [own_settings(cfg, space), *trial_settings(space, cfg.seed, space.max_trials - 1)]
    t0 = time.perf_counter()
    stopper = _budget_stopper(plan["budget"])
    names = [f"trial-{i:05d}" for i in range(len(settings))]
    param_space = {
        "base": cfg.to_dict(),
        "trial_steps": plan["trial_steps"],
        "index": tune.grid_search(list(range(len(settings)))),
    }

    def trainable(config: dict[str, Any]) -> None:
        i = int(config["index"])
        _run_trial({**config, "settings": settings[i], "run_dir": str(trials_dir / names[i])})

    callbacks = []
    if progress is not None:
        callbacks.append(_progress_callback(progress, stopper, names, settings, plan["trial_steps"]))
    scheduler = AsyncHyperBandScheduler(
        time_attr="steps",
        metric=METRIC,
        mode="min",
        max_t=plan["trial_steps"],
        grace_period=plan["grace"],
        reduction_factor=space.eta,
        brackets=1,
    )
    os.environ["TUNE_DISABLE_SIGINT_HANDLER"] = "1"  # Ctrl-C interrupts the search (resumable), not just Tune's loop
    started_here = not ray.is_initialized()
    if started_here:
        ray.init(address="local", num_cpus=2, include_dashboard=False, log_to_driver=False, configure_logging=False)
    try:
        tuner = tune.Tuner(
            tune.with_resources(trainable, {"cpu": 2}),
            param_space=param_space,
            tune_config=tune.TuneConfig(scheduler=scheduler, max_concurrent_trials=1, reuse_actors=False),
            run_config=tune.RunConfig(
                name=f"tune-{int(time.time())}",
                storage_path=str(run_dir / "tune"),
                stop=stopper,
                verbose=0,
                callbacks=callbacks,
                failure_config=tune.FailureConfig(max_failures=0),
            ),
        )
        grid = tuner.fit()
    finally:
        if started_here:
            ray.shutdown()
    if grid.errors:  # a trial failed: the search is not what it would have been, so it is not concluded
        first = (str(grid.errors[0]).strip().splitlines() or ["?"])[-1][:300]
        raise ImapError(f"--method search: a trial failed ({first}); fix it and run the same command to go on")
    results = [grid[i] for i in range(len(grid))]
    spent = sum(int((r.metrics or {}).get("steps", 0)) for r in results)  # Tune's record, not the stopper's copy
    if spent < plan["budget"] and len(grid) < len(settings):
        raise ImapError("--method search was interrupted before its budget was spent; run the same command to go on")
    return _conclude(cfg, run_dir, settings, names, plan, time.perf_counter() - t0)


def _conclude(
    cfg: AttackConfig,
    run_dir: Path,
    settings: list[dict[str, Any]],
    names: list[str],
    plan: dict[str, int],
    wall: float,
) -> SearchResult:
    trials: list[dict[str, Any]] = []
    for s, name in zip(settings, names):
        path = run_dir / "trials" / name
        if not path.exists():
            continue
        rows = _rows(path)  # the rows written whole, as the replay reads them
        finished = (path / "evaluation.json").is_file()
        trials.append(
            {
                "trial": name,
                "settings": {k: list(v) if isinstance(v, tuple) else v for k, v in s.items()},
                "steps": int(rows[-1]["step"]) if rows else 0,
                METRIC: float(rows[-1][METRIC]) if rows else None,
                "status": "finished" if finished else "stopped",
                "run_dir": str(path),
            }
        )
    done = [t for t in trials if t["status"] == "finished" and t[METRIC] is not None]
    if not done:
        raise ImapError(f"--method search: no trial of {run_dir} finished within the budget; raise --steps")
    winner = min(done, key=lambda t: t[METRIC])
    evaluation = json.loads((Path(winner["run_dir"]) / "evaluation.json").read_text())
    spent = sum(t["steps"] for t in trials)
    record = {
        "format": SEARCH_FORMAT,
        **plan,
        "seed": cfg.seed,
        "spent_steps": spent,
        "losing_steps": spent - winner["steps"],
        "wall_seconds": wall,
        "trials": trials,
        "winner": winner,
    }
    atomic_write_json(run_dir / "search.json", record)
    # the winner's run, at the search's top: evaluate --adversary RUN_DIR and render --adversary read it there
    for name in ("config.json", "adversary.pt", "metrics.csv"):  # the report draws the winner's curve as the search's
        atomic_write_bytes(run_dir / name, (Path(winner["run_dir"]) / name).read_bytes())
    evaluation = {**evaluation, "search": {"winner": winner["trial"], "settings": winner["settings"]}}
    atomic_write_json(run_dir / "evaluation.json", evaluation)
    return SearchResult(run_dir, evaluation, record)
