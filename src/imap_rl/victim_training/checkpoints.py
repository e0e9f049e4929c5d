"""A training's resumable checkpoints: the files written every ``--checkpoint-every`` steps, ``progress.json``
with their sha256 and the settings, and resuming from them."""

from __future__ import annotations

import json
from dataclasses import asdict
from pathlib import Path
from typing import Any

from ..envs.victims.trained import sha256
from ..errors import ImapError
from ..io import atomic_write_json
from .config import SB3_BUFFER_SIZE, TrainVictimConfig

PROGRESS = "progress.json"


def _checkpoint_files(step: int, off_policy: bool) -> dict[str, str]:
    names = {"model": f"checkpoint-{step}-model.zip", "vecnormalize": f"checkpoint-{step}-vecnormalize.pkl"}
    return names | ({"replay_buffer": f"checkpoint-{step}-replay.pkl"} if off_policy else {})


def _save_checkpoint(
    cfg: TrainVictimConfig, staging: Path, model: Any, seconds: float, init: dict[str, Any] | None = None
) -> None:
    """New files first, then ``progress.json`` naming them (atomically), then the older files go."""
    step = int(model.num_timesteps)
    files = _checkpoint_files(step, hasattr(model, "replay_buffer"))
    model.save(staging / files["model"])
    model.get_vec_normalize_env().save(str(staging / files["vecnormalize"]))
    if "replay_buffer" in files:
        model.save_replay_buffer(staging / files["replay_buffer"])
    record = {
        "config": asdict(cfg),
        "steps": step,
        "training_seconds": seconds,
        "files": files,
        "sha256": {k: sha256(staging / v) for k, v in files.items()},
        **({"init": init} if init else {}),
    }
    atomic_write_json(staging / PROGRESS, record)
    keep = set(files.values())
    for old in staging.glob("checkpoint-*"):
        if old.name not in keep:
            old.unlink(missing_ok=True)


RUN_ONLY = ("torch_threads", "steps")
"""Fields of :class:`TrainVictimConfig` a resume may change: how a training runs, and how long (``steps``: a
training may be extended, or cut short down to its checkpoint's steps; SB3's default schedules are constant)."""


def _settings(config: dict[str, Any]) -> dict[str, Any]:
    """The settings a resume must share, a field a checkpoint's config predates taking its default."""
    return {k: v for k, v in {**asdict(TrainVictimConfig()), **config}.items() if k not in RUN_ONLY}


def _read_progress(staging: Path, cfg: TrainVictimConfig) -> dict[str, Any] | None:
    """The last checkpoint of a partial training of ``cfg`` (None: none to resume); other settings are refused."""
    path = staging / PROGRESS
    if not path.is_file():
        return None
    try:
        record = json.loads(path.read_text())
        same = _settings(record["config"]) == _settings(asdict(cfg))
    except (OSError, ValueError, KeyError, TypeError) as exc:
        raise ImapError(f"{path} is unreadable ({exc}); remove {staging} to start afresh") from None
    if not same:
        raise ImapError(
            f"a partial training of {cfg.registry_name} with other settings is in {staging} "
            f"({record['config']}); run it with those settings to resume, or remove the folder"
        )
    for key, file in record["files"].items():
        p = staging / file
        if not p.is_file() or sha256(p) != record["sha256"][key]:
            raise ImapError(f"{p} does not match {path}; refusing to resume from it (remove {staging})")
    if cfg.steps < int(record["steps"]):
        raise ImapError(
            f"--steps {cfg.steps} is below the {record['steps']} steps of the checkpoint in {staging}; "
            f"ask for {record['steps']} or more to resume from it"
        )
    return dict(record)


def _resume(cfg: TrainVictimConfig, staging: Path, record: dict[str, Any], venv: Any) -> tuple[Any, Any]:
    """The model and VecNormalize of the checkpoint in ``record`` (files this training wrote, sha256-checked)."""
    import stable_baselines3 as sb3
    from stable_baselines3.common.vec_env import VecNormalize

    files = record["files"]
    venv = VecNormalize.load(str(staging / files["vecnormalize"]), venv.venv)
    algo: Any = {"ppo": sb3.PPO, "sac": sb3.SAC}[cfg.algo]
    model = algo.load(staging / files["model"], env=venv, device="cpu")
    if "replay_buffer" in files:
        if model.buffer_size < min(SB3_BUFFER_SIZE, cfg.steps + 2 * cfg.envs):
            raise ImapError(
                f"the replay buffer of the checkpoint in {staging} holds {model.buffer_size} steps (sized to the "
                f"--steps it was started with) and would evict some of {cfg.steps}; resume with --steps "
                f"{model.buffer_size - 2 * cfg.envs} or less, or continue the finished victim with --init"
            )
        model.load_replay_buffer(staging / files["replay_buffer"])
    return model, venv
