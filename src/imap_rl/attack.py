"""``imap-rl attack`` as a library call: train an adversary in a run directory, then evaluate it."""

from __future__ import annotations

import json
import time
from collections.abc import Callable
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any

from .algo.config import AttackConfig
from .algo.trainer import METRIC_FIELDS, Trainer
from .blas import one_blas_thread
from .envs.tasks import Task
from .envs.threats import build_training_threat
from .envs.victims import Victim
from .errors import ImapError
from .evaluate import evaluate_adversary, versions
from .io import atomic_write_json, check_writable
from .rundir import RunDir, default_run_path

UpdateFn = Callable[[dict[str, float], AttackConfig], None]
EvalProgressFn = Callable[[str, int], Callable[[int], None]]


@dataclass(frozen=True)
class Summary:
    """The victim under one attack: mean return over the evaluation episodes (games: ASR too)."""

    mean: float
    std: float
    episodes: int
    asr: float | None = None
    """Games: adversary wins / episodes."""
    asr_ci95: tuple[float, float] | None = None
    success: float | None = None
    """Sparse tasks: episodes in which the victim reached the goal / episodes."""
    success_ci95: tuple[float, float] | None = None

    @classmethod
    def from_results(cls, results: dict[str, Any], name: str) -> Summary | None:
        if name not in results:
            return None
        s = results[name]["summary"]
        ci, sci = s.get("asr_ci95"), s.get("success_ci95")
        return cls(
            float(s["mean"]),
            float(s["std"]),
            int(s["episodes"]),
            s.get("asr"),
            tuple(ci) if ci else None,
            s.get("success"),
            tuple(sci) if sci else None,
        )


@dataclass(frozen=True)
class AttackResult:
    """What :func:`attack` returns: where the run lives and the victim's final evaluation."""

    run_dir: Path
    config: AttackConfig
    victim: str
    """The victim's description (loader, file, sha256 where known)."""
    eps: float | None
    clean: Summary | None
    """No attack (games: a do-nothing opponent)."""
    random: Summary | None
    adversary: Summary | None
    evaluation: dict[str, Any] = field(repr=False)
    """The whole evaluation record, as in ``evaluation.json``."""

    @property
    def relative(self) -> float | None:
        """Victim return under the adversary / clean return (single-agent tasks)."""
        if self.clean is None or self.adversary is None or not self.clean.mean:
            return None
        return self.adversary.mean / self.clean.mean


@one_blas_thread
def attack(
    config: AttackConfig | None = None,
    *,
    task: str | Task | None = None,
    victim: str | Victim | None = None,
    run_dir: Path | str | None = None,
    resume: Path | str | None = None,
    on_update: UpdateFn | None = None,
    eval_progress: EvalProgressFn | None = None,
    on_start: Callable[[RunDir, AttackConfig, int], None] | None = None,
    **options: Any,
) -> AttackResult:
    """Train (or resume) an adversary against a frozen victim and evaluate the victim under it.

    ``config`` holds every setting (:class:`AttackConfig`); ``task``, ``victim`` and any other
    ``AttackConfig`` field given as a keyword replace its values. ``task`` is a task name or a
    :class:`~imap_rl.envs.tasks.Task` (``Task.from_env`` wraps a Gymnasium env factory), ``victim`` a
    victim spec or a :class:`~imap_rl.envs.victims.Victim` object. ``resume`` continues the run in that
    directory from its last checkpoint (a run whose victim or task was a Python object needs the
    object passed again).
    """
    if resume is not None:
        if config is not None or options:
            given = ["config"] * (config is not None) + sorted(options)
            raise ImapError(
                f"resume: {', '.join(given)} cannot be changed on a resumed run (its settings are in "
                f"{Path(resume) / 'config.json'})"
            )
        run, header = RunDir.open(Path(resume))
        try:
            cfg = AttackConfig.from_dict(header["config"])
        except (KeyError, TypeError) as exc:
            raise ImapError(f"--resume: {run.config_path} holds no valid attack config: {exc}") from exc
        cfg = _with_objects(cfg, task, victim)
        with run.lock():
            cfg.validate()
            if run.evaluation_path.exists():  # already finished: nothing to train or evaluate
                evaluation = json.loads(run.evaluation_path.read_text())
                run.check_settings(evaluation.get("config"), f"the run finished ({run.evaluation_path.name})")
                return _result(run, cfg, evaluation)
            state = run.load_checkpoint()
            if state is None and run.checkpoint_info_path.exists():
                raise ImapError(
                    f"--resume: {run.checkpoint_path} is missing but the run has checkpointed before; "
                    "refusing to restart it from zero (move the run aside to start afresh)"
                )
            if state is not None and int(state["update"]) > 0 and not run.metrics_path.exists():
                raise ImapError(
                    f"--resume: {run.metrics_path} is missing ({state['update']} updates of metrics "
                    "would be lost); restore it, or move the run aside to start afresh"
                )
            threat = build_training_threat(cfg)
            try:
                _same_files(header, threat.victim)
            except BaseException:
                threat.close()
                raise
            return _train_and_evaluate(run, cfg, threat, state, on_update, eval_progress, on_start)
    cfg = replace(config or AttackConfig(), **options) if options else (config or AttackConfig())
    cfg = _with_objects(cfg, task, victim)
    cfg.validate()
    path = (
        Path(run_dir)
        if run_dir
        else default_run_path(cfg.task_name, cfg.victim_name, cfg.method, cfg.schedule, cfg.seed)
    )
    check_writable(path, "run directory", folder=True)
    threat = build_training_threat(cfg)  # loads the victim: fails before anything is written
    try:
        run = RunDir.create(
            path,
            {
                "config": cfg.to_dict(),
                "victim": threat.victim.description,
                "files": dict(getattr(threat.victim, "files", {})),
                "versions": versions(),
                "created": time.strftime("%Y-%m-%dT%H:%M:%S%z"),
            },
        )
    except BaseException:
        threat.close()
        raise
    with run.lock():
        return _train_and_evaluate(run, cfg, threat, None, on_update, eval_progress, on_start)


def _same_files(header: dict[str, Any], victim: Any) -> None:
    """Refuse to resume against a victim whose files changed since the run started."""
    recorded = header.get("files") or {}
    now = dict(getattr(victim, "files", {}))
    for path, digest in recorded.items():
        if path not in now:
            raise ImapError(
                f"--resume: the run was trained against {path} (sha256 {digest[:12]}), which this victim "
                "spec no longer reads; refusing to resume against another victim"
            )
        if now[path] != digest:
            raise ImapError(
                f"--resume: {path} changed since the run started (sha256 {digest[:12]} → "
                f"{now[path][:12]}); refusing to resume against a different victim"
            )


def _with_objects(cfg: AttackConfig, task: str | Task | None, victim: str | Victim | None) -> AttackConfig:
    changes: dict[str, Any] = {}
    if task is not None:
        changes["task"] = task
    if victim is not None:
        changes["victim"] = victim
    return replace(cfg, **changes) if changes else cfg


def _result(run: RunDir, cfg: AttackConfig, evaluation: dict[str, Any]) -> AttackResult:
    results = evaluation.get("results", {})
    return AttackResult(
        run.path,
        cfg,
        str(evaluation.get("victim", "")),
        evaluation.get("eps"),
        Summary.from_results(results, "none"),
        Summary.from_results(results, "random"),
        Summary.from_results(results, "adversary"),
        evaluation,
    )


def _train_and_evaluate(
    run: RunDir,
    cfg: AttackConfig,
    threat: Any,
    state: dict[str, Any] | None,
    on_update: UpdateFn | None,
    eval_progress: EvalProgressFn | None,
    on_start: Callable[[RunDir, AttackConfig, int], None] | None,
) -> AttackResult:
    trainer = None
    try:
        trainer = Trainer(cfg, threat)
        if state is not None:
            trainer.load_state_dict(state)
        run.truncate_metrics(trainer.update_idx, METRIC_FIELDS)
        if on_start:
            on_start(run, cfg, trainer.step)
        if trainer.update_idx < cfg.updates or not run.adversary_path.exists():
            _train(trainer, run, cfg, on_update)
    finally:
        if trainer is not None:
            trainer.close()
        threat.close()
    result = evaluate_adversary(cfg, trainer.adversary(), progress=eval_progress)
    result["run_dir"] = str(run.path)
    atomic_write_json(run.evaluation_path, result)
    return _result(run, cfg, result)


def _tensorboard(run: RunDir, purge_step: int | None) -> Any:
    try:
        from torch.utils.tensorboard import SummaryWriter
    except ImportError:  # pragma: no cover - tensorboard is a dependency
        return None
    return SummaryWriter(log_dir=str(run.tb_path), purge_step=purge_step)


def _train(trainer: Trainer, run: RunDir, cfg: AttackConfig, on_update: UpdateFn | None) -> None:
    tb = _tensorboard(run, trainer.step if trainer.step else None)
    try:
        while trainer.update_idx < cfg.updates:
            row = trainer.train_update()
            run.append_metrics(row, METRIC_FIELDS)
            if tb is not None:
                for k, v in row.items():
                    if k not in ("update", "step"):
                        tb.add_scalar(k, v, row["step"])
            last = trainer.update_idx == cfg.updates
            if last or trainer.update_idx % cfg.checkpoint_every == 0:
                run.save_checkpoint(trainer.state_dict())
            if cfg.snapshot_every and trainer.update_idx % cfg.snapshot_every == 0 and not last:
                trainer.adversary().save(run.snapshots_path / f"adversary-{trainer.step:09d}.pt")
            if on_update:
                on_update(row, cfg)
        trainer.adversary().save(run.adversary_path)
    finally:
        if tb is not None:
            tb.close()
