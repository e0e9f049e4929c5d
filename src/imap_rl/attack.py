"""``imap-rl attack`` as a library call: train an adversary in a run directory, then evaluate it."""
from __future__ import annotations

import json
import time
from pathlib import Path
from typing import Any, Callable

from .errors import ImapError
from .evaluate import evaluate_adversary, versions
from .io import atomic_write_json
from .rundir import RunDir, default_run_path
from .trainer import METRIC_FIELDS, AttackConfig, Trainer, build_training_threat

UpdateFn = Callable[[dict[str, float], AttackConfig], None]
EvalProgressFn = Callable[[str, int], Callable[[int], None]]


def _tensorboard(run: RunDir, purge_step: int | None) -> Any:
    try:
        from torch.utils.tensorboard import SummaryWriter
    except ImportError:  # pragma: no cover - tensorboard is a dependency
        return None
    return SummaryWriter(log_dir=str(run.tb_path), purge_step=purge_step)


def attack(cfg: AttackConfig | None = None, *, run_dir: Path | None = None, resume: Path | None = None,
           on_update: UpdateFn | None = None, eval_progress: EvalProgressFn | None = None,
           on_start: Callable[[RunDir, AttackConfig, int], None] | None = None) -> tuple[RunDir, dict[str, Any]]:
    """Train (or resume) an attack and evaluate the victim under it. Returns (run dir, evaluation)."""
    if resume is not None:
        run, header = RunDir.open(resume)
        try:
            cfg = AttackConfig.from_dict(header["config"])
        except (KeyError, TypeError) as exc:
            raise ImapError(f"--resume: {run.config_path} holds no valid attack config: {exc}") from exc
        cfg.validate()
        if run.evaluation_path.exists():  # already finished: nothing to train or evaluate
            return run, json.loads(run.evaluation_path.read_text())
        state = run.load_checkpoint()
        threat = build_training_threat(cfg)
    else:
        cfg = cfg or AttackConfig()
        cfg.validate()
        threat = build_training_threat(cfg)  # loads the victim: fails before anything is written
        run = RunDir.create(run_dir or default_run_path(cfg.task, cfg.victim, cfg.method, cfg.schedule, cfg.seed),
                            {"config": cfg.to_dict(), "victim": threat.victim.description, "versions": versions(),
                             "created": time.strftime("%Y-%m-%dT%H:%M:%S%z")})
        state = None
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
    return run, result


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
