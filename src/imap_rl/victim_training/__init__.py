"""``imap-rl train-victim``: train a victim with Stable-Baselines3, measure it, register it by name.

The training is plain SB3 (``PPO`` or ``SAC`` with ``MlpPolicy`` and their library defaults, the
env wrapped in ``Monitor`` and ``VecNormalize``, of the rewards too unless ``--no-norm-reward``): imap-rl
adds no layer to the training loop, only the task's environment, a progress line, a measured card and a
registry entry. ``--her`` (SAC on a goal-conditioned task) trains ``MultiInputPolicy`` on the dict observations with a
``HerReplayBuffer`` (future strategy, 4 sampled goals) and the settings in :data:`HER_SETTINGS`. A victim is trained
on its task's environment and that environment's own reward (a sparse task's goal is applied by the
threat, not by its env: a sparse task's victim trains on the dense reward, with the sparse task's
500-step limit, and serves the dense task too) and is measured on the task it was asked for: success
over 200 deterministic episodes on a success task, the return elsewhere. ``--init trained:NAME`` starts
from another trained victim instead of fresh networks (its policy and critic weights, SAC's entropy
coefficient and its VecNormalize statistics; a fresh replay buffer and optimiser): a maze victim from one of
a smaller maze, say. The card's ``init`` names it with its steps and sha256.

Nothing is registered until training and measurement have finished: the files are written into a
hidden folder beside the registry entry (``.<name>.partial``) and renamed into place at the end. Long
trainings are resumable: every ``--checkpoint-every`` steps the model, its VecNormalize statistics and
(SAC) its replay buffer are saved there, pickle-free, under new names, then ``progress.json`` — steps done, wall time,
the settings and the files' sha256 — is replaced, then the older files are removed, so a kill at any
moment leaves one complete checkpoint. The same command again resumes from it: the settings must be
the same (``--steps`` may change: a training may be cut short down to its checkpoint's steps, or extended),
and each file must match its sha256. A resume builds the model afresh and copies the checkpoint's tensors into
it (:mod:`.checkpoints`): no file is ever handed to SB3's pickle loaders.

The package: :mod:`.config` (the settings and the card), :mod:`.models` (the SB3 model and its environment),
:mod:`.checkpoints` (resumable checkpoints); here, the training itself.
"""

from __future__ import annotations

import shutil
import sys
import time
from collections.abc import Callable
from dataclasses import asdict
from pathlib import Path
from typing import Any

from ..envs.victims.trained import CARD, CARD_FORMAT, MODEL, VECNORM, registry_dir, sha256
from ..errors import ImapError
from ..io import atomic_write_json, check_writable, exclusive_lock
from .checkpoints import PROGRESS, RUN_ONLY, _read_progress, _resume, _save_checkpoint, _settings, check_private
from .config import ALGOS, HER_SETTINGS, SB3_BUFFER_SIZE, TrainVictimConfig, VictimCard
from .models import ProgressFn, _observations, _training_env, _victim_task, make_sb3_model, make_training_env


def _progress_callback(
    total: int, progress: ProgressFn | None, checkpoint: Callable[[Any], None] | None = None, every: int = 0
) -> Any:
    from stable_baselines3.common.callbacks import BaseCallback

    class Progress(BaseCallback):
        def __init__(self) -> None:
            super().__init__()
            self.returns: list[float] = []
            self.last = 0
            self.last_checkpoint = -1

        def _on_step(self) -> bool:
            for info in self.locals.get("infos", ()):
                if "episode" in info:
                    self.returns = [*self.returns[-19:], float(info["episode"]["r"])]
            if progress is not None and (self.num_timesteps - self.last >= max(1, total // 100)):
                self.last = self.num_timesteps
                progress(min(self.num_timesteps, total), total, self.mean_return())
            return True

        def _on_training_start(self) -> None:
            self.last_checkpoint = self.num_timesteps

        def _on_rollout_end(self) -> None:
            # between rollouts (PPO: a whole rollout buffer; SAC: every step), so a resume continues a whole one
            if checkpoint is None or not every:
                return
            if self.num_timesteps - self.last_checkpoint >= every:
                self.last_checkpoint = self.num_timesteps
                checkpoint(self.model)

        def mean_return(self) -> float:
            return sum(self.returns) / len(self.returns) if self.returns else float("nan")

    return Progress()


def train_victim(cfg: TrainVictimConfig, progress: ProgressFn | None = None, command: str | None = None) -> VictimCard:
    """Train, measure and register a victim (see the module doc); returns its card. One process at a time trains
    a given name (a second fails at once, naming the first)."""
    cfg.validate()
    name = cfg.registry_name
    root = registry_dir()
    final = root / name
    if final.exists():
        raise ImapError(f"a trained victim named {name} exists ({final}); choose another --name or remove it")
    check_writable(root, "victim registry", folder=True)
    check_private(root)
    with exclusive_lock(root / f".{name}.lock", f"the training of trained victim {name}"):
        return _train(cfg, progress, command, root, final)


def _train(
    cfg: TrainVictimConfig, progress: ProgressFn | None, command: str | None, root: Path, final: Path
) -> VictimCard:
    import torch

    from ..evaluate import EvaluateConfig, evaluate, versions

    name = cfg.registry_name
    staging = root / f".{name}.partial"
    previous = _read_progress(staging, cfg)  # refuses a partial training with other settings
    torch.set_num_threads(cfg.torch_threads)
    if previous is None:
        shutil.rmtree(staging, ignore_errors=True)
    staging.mkdir(parents=True, exist_ok=True)
    try:
        venv = make_training_env(cfg)
        if previous is None:
            model, done, spent = make_sb3_model(cfg, venv), 0, 0.0
            init = warm_start(cfg, model, venv) if cfg.init else None
        else:
            model = make_sb3_model(cfg, venv)
            _resume(cfg, staging, previous, model)
            done, spent, init = int(previous["steps"]), float(previous["training_seconds"]), previous.get("init")
        t0 = time.perf_counter()

        def checkpoint(m: Any) -> None:
            _save_checkpoint(cfg, staging, m, spent + time.perf_counter() - t0, init)

        callback = _progress_callback(cfg.steps, progress, checkpoint, cfg.checkpoint_every)
        if progress is not None:
            progress(done, cfg.steps, float("nan"))  # where this run starts (a resume: at its checkpoint)
        if done < cfg.steps:
            model.learn(total_timesteps=cfg.steps - done, callback=callback, reset_num_timesteps=previous is None)
        wall = spent + time.perf_counter() - t0
        if progress is not None:
            progress(cfg.steps, cfg.steps, callback.mean_return())
        model.save(staging / MODEL)
        venv.save(str(staging / VECNORM))
        venv.close()
        result = evaluate(
            EvaluateConfig(
                task=cfg.task,
                victim=f"sb3:{staging / MODEL}+{staging / VECNORM}",
                attacks=("none",),
                episodes=cfg.eval_episodes,
                envs=min(16, cfg.eval_episodes),
            )
        )
        summary = result["results"]["none"]["summary"]
        measured = {"episodes": summary["episodes"], "return": summary["mean"], "return_std": summary["std"]}
        if "success" in summary:
            measured |= {"success": summary["success"], "success_ci95": summary["success_ci95"]}
        card = {
            "format": CARD_FORMAT,
            "version": 1,
            "name": name,
            "task": cfg.task,
            "victim_task": _victim_task(cfg.task),
            "algo": cfg.algo,
            "steps": cfg.steps,
            "seed": cfg.seed,
            "gamma": cfg.discount,
            "config": asdict(cfg),
            **({"init": init} if init else {}),
            "training_env": _training_env(cfg),
            "command": command
            or f"imap-rl train-victim --task {cfg.task} --algo {cfg.algo} --steps {cfg.steps} --seed {cfg.seed}",
            "training_seconds": wall,
            "training_steps_per_second": cfg.steps / wall,
            "measured": measured,
            "versions": {**versions(), **_training_versions()},
            "created": time.strftime("%Y-%m-%dT%H:%M:%S%z"),
            "sha256": {MODEL: sha256(staging / MODEL), VECNORM: sha256(staging / VECNORM)},
        }
        atomic_write_json(staging / CARD, card)
        for leftover in [*staging.glob("checkpoint-*"), staging / PROGRESS]:
            leftover.unlink(missing_ok=True)
        staging.rename(final)
    except BaseException:
        if not (staging / PROGRESS).exists():  # nothing to resume from: leave nothing behind
            shutil.rmtree(staging, ignore_errors=True)
        raise
    return VictimCard(name, final, card)


def warm_start(cfg: TrainVictimConfig, model: Any, venv: Any) -> dict[str, Any]:
    """Copy ``cfg.init``'s networks (SAC: and its entropy coefficient) into the fresh ``model`` and its running
    observation (and return) statistics into ``venv``, the VecNormalize it trains under; returns what the card
    records of it. Read pickle-free (tensors) and restricted-unpickled (statistics) after the sha256 check."""
    import numpy as np
    import torch

    from ..envs.victims.sb3 import read_sb3_zip, read_vecnormalize_stats

    folder, card = cfg.init_victim()
    obs, ret = read_vecnormalize_stats(folder / VECNORM)
    ours = venv.obs_rms
    theirs_sizes = {k: v[0].size for k, v in obs.items()} if isinstance(obs, dict) else obs[0].size
    our_sizes = {k: v.mean.size for k, v in ours.items()} if isinstance(ours, dict) else ours.mean.size
    if theirs_sizes != our_sizes:
        raise ImapError(
            f"--init {cfg.init} reads {_observations(theirs_sizes)}; "
            f"{cfg.task}'s victims read {_observations(our_sizes)}"
        )
    pairs = [(ours[k], obs[k]) for k in sorted(obs)] if isinstance(obs, dict) else [(ours, obs)]
    _, state = read_sb3_zip(folder / MODEL)
    try:
        model.policy.load_state_dict(state)
    except RuntimeError as exc:
        first = str(exc).splitlines()[0][:200]
        raise ImapError(
            f"--init {cfg.init}: its networks do not fit this training's (--net, --critics): {first}"
        ) from None
    if isinstance(getattr(model, "log_ent_coef", None), torch.Tensor):  # SAC's learned entropy coefficient
        _, variables = read_sb3_zip(folder / MODEL, "pytorch_variables.pth")
        if "log_ent_coef" in variables:
            with torch.no_grad():
                model.log_ent_coef.copy_(variables["log_ent_coef"])
    for rms, (mean, var, count) in pairs:
        rms.mean, rms.var, rms.count = mean.copy(), var.copy(), count
    if ret is not None and venv.norm_reward:
        venv.ret_rms.mean, venv.ret_rms.var, venv.ret_rms.count = np.copy(ret[0]), np.copy(ret[1]), ret[2]
    return {"victim": cfg.init, "task": card.get("task"), "steps": card.get("steps"), "sha256": card.get("sha256")}


def _training_versions() -> dict[str, str]:
    from importlib.metadata import PackageNotFoundError, version

    out = {}
    for name in ("stable_baselines3", "gymnasium_robotics"):
        try:
            out[name] = version(name.replace("_", "-"))
        except PackageNotFoundError:
            continue
    return out


def command_line() -> str:
    return " ".join(["imap-rl", *sys.argv[1:]])


__all__ = [
    "ALGOS",
    "HER_SETTINGS",
    "PROGRESS",
    "RUN_ONLY",
    "SB3_BUFFER_SIZE",
    "ProgressFn",
    "TrainVictimConfig",
    "VictimCard",
    "_progress_callback",
    "_settings",
    "_training_env",
    "command_line",
    "make_sb3_model",
    "make_training_env",
    "train_victim",
    "warm_start",
]
