"""``imap-rl train-victim``: train a victim with Stable-Baselines3, measure it, register it by name.

The training is plain SB3 (``PPO`` or ``SAC`` with ``MlpPolicy`` and their library defaults, the
env wrapped in ``Monitor`` and ``VecNormalize``): imap-rl adds no layer to the training loop, only
the task's environment, a progress line, a measured card and a registry entry. ``--her`` (SAC on a
goal-conditioned task) trains ``MultiInputPolicy`` on the dict observations with a
``HerReplayBuffer`` (future strategy, 4 sampled goals) and the settings in :data:`HER_SETTINGS`. A victim is trained
on its task's environment and that environment's own reward (a sparse task's goal is applied by the
threat, not by its env: a sparse task's victim trains on the dense reward, with the sparse task's
500-step limit, and serves the dense task too) and is measured on the task it was asked for: success
over 200 deterministic episodes on a success task, the return elsewhere.

Nothing is registered until training and measurement have finished: the files are written into a
hidden folder beside the registry entry and renamed into place at the end.
"""

from __future__ import annotations

import shutil
import sys
import time
from collections.abc import Callable
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

from .errors import ImapError, check_field_types, check_range
from .io import atomic_write_json, check_writable
from .victims.trained import CARD, CARD_FORMAT, MODEL, VECNORM, registry_dir, sha256

ALGOS: tuple[str, ...] = ("ppo", "sac")
#: SAC settings of ``--her`` (goal-conditioned tasks): SB3's defaults otherwise.
HER_SETTINGS: dict[str, Any] = {
    "learning_rate": 1e-3,
    "batch_size": 256,
    "gamma": 0.95,
    "learning_starts": 1000,
    "policy_kwargs": {"net_arch": [64, 64], "n_critics": 1},
}


@dataclass
class TrainVictimConfig:
    """Settings of ``imap-rl train-victim`` (the CLI's defaults come from here)."""

    task: str = "hopper"
    """Task to train for (a sparse task trains on the dense task it is a goal over; imap-rl tasks lists them)."""
    algo: str = "ppo"
    """Stable-Baselines3 algorithm: ppo or sac (MlpPolicy, SB3's default hyperparameters)."""
    steps: int = 1_000_000
    """Environment steps of training."""
    seed: int = 0
    """Seed of SB3 and of the training environments."""
    envs: int = 1
    """Training environments (SB3's DummyVecEnv)."""
    her: bool = False
    """Hindsight experience replay (SAC on goal-conditioned tasks only)."""
    name: str = ""
    """Registry name (default: <task>-<algo>-s<seed>); --victim trained:NAME finds it."""
    eval_episodes: int = 200
    """Deterministic no-attack episodes measured for the card."""

    def validate(self) -> None:
        from .tasks import resolve_task

        check_field_types(self)
        if self.algo not in ALGOS:
            raise ImapError(f"unknown --algo '{self.algo}'; choose from {', '.join(ALGOS)}")
        task = resolve_task(self.task)
        if task.is_game:
            raise ImapError(f"train-victim trains single-agent victims; {self.task} is a two-player game")
        check_range("--steps", self.steps, 1, integer=True)
        check_range("--seed", self.seed, 0, integer=True)
        check_range("--envs", self.envs, 1, integer=True)
        check_range("--eval-episodes", self.eval_episodes, 1, integer=True)
        from .tasks import GoalTask

        if self.her and not isinstance(task, GoalTask):
            raise ImapError(f"--her needs a goal-conditioned task (dict observations); {self.task} has flat ones")
        if self.her and self.algo != "sac":
            raise ImapError("--her trains with SAC: add --algo sac")
        try:
            import stable_baselines3  # noqa: F401
        except ImportError:
            raise ImapError("train-victim needs Stable-Baselines3: pip install 'imap-rl[sb3]'") from None
        name = self.registry_name
        if not name or "/" in name or name.startswith(".") or any(c.isspace() for c in name):
            raise ImapError(f"--name must be a plain name (no '/', spaces or leading '.'), got {name!r}")

    @property
    def registry_name(self) -> str:
        from .rundir import slug

        return self.name or f"{slug(self.task)}-{self.algo}-s{self.seed}"


@dataclass(frozen=True)
class VictimCard:
    """What ``train-victim`` returns (and writes as ``card.json``)."""

    name: str
    folder: Path
    card: dict[str, Any]

    @property
    def spec(self) -> str:
        return f"trained:{self.name}"


ProgressFn = Callable[[int, int, float], None]
"""(steps done, total steps, mean return of the last episodes) → None."""


def make_sb3_model(cfg: TrainVictimConfig, venv: Any) -> Any:
    """The SB3 model ``train-victim`` trains (also what the throughput benchmark compares with)."""
    import stable_baselines3 as sb3

    if cfg.her:
        return sb3.SAC(
            "MultiInputPolicy",
            venv,
            replay_buffer_class=sb3.HerReplayBuffer,
            replay_buffer_kwargs={"goal_selection_strategy": "future", "n_sampled_goal": 4},
            seed=cfg.seed,
            device="cpu",
            verbose=0,
            **HER_SETTINGS,
        )
    algo = {"ppo": sb3.PPO, "sac": sb3.SAC}[cfg.algo]
    return algo("MlpPolicy", venv, seed=cfg.seed, device="cpu", verbose=0)


def make_training_env(cfg: TrainVictimConfig) -> Any:
    """``cfg.envs`` Monitor-wrapped environments of the task's victims, under VecNormalize."""
    from stable_baselines3.common.env_util import make_vec_env
    from stable_baselines3.common.vec_env import VecNormalize

    from .tasks import GoalTask, get_task

    task = get_task(cfg.task)
    if isinstance(task, GoalTask) and cfg.her:  # dict observations, the env's own sparse reward
        venv = make_vec_env(task.make_goal_env, n_envs=cfg.envs, seed=cfg.seed)
        return VecNormalize(venv, gamma=HER_SETTINGS["gamma"], norm_reward=False)
    # the env's own (dense) reward; a sparse task's goal lives in the threat, not in its env
    return VecNormalize(make_vec_env(task.make_env, n_envs=cfg.envs, seed=cfg.seed), gamma=0.99)


def _progress_callback(total: int, progress: ProgressFn | None) -> Any:
    from stable_baselines3.common.callbacks import BaseCallback

    class Progress(BaseCallback):
        def __init__(self) -> None:
            super().__init__()
            self.returns: list[float] = []
            self.last = 0

        def _on_step(self) -> bool:
            for info in self.locals.get("infos", ()):
                if "episode" in info:
                    self.returns = [*self.returns[-19:], float(info["episode"]["r"])]
            if progress is not None and (self.num_timesteps - self.last >= max(1, total // 100)):
                self.last = self.num_timesteps
                progress(self.num_timesteps, total, self.mean_return())
            return True

        def mean_return(self) -> float:
            return sum(self.returns) / len(self.returns) if self.returns else float("nan")

    return Progress()


def train_victim(cfg: TrainVictimConfig, progress: ProgressFn | None = None, command: str | None = None) -> VictimCard:
    """Train, measure and register a victim (see the module doc); returns its card."""
    from .evaluate import EvaluateConfig, evaluate, versions

    cfg.validate()
    name = cfg.registry_name
    root = registry_dir()
    final = root / name
    if final.exists():
        raise ImapError(f"a trained victim named {name} exists ({final}); choose another --name or remove it")
    check_writable(root, "victim registry", folder=True)
    staging = root / f".{name}.partial"
    shutil.rmtree(staging, ignore_errors=True)
    staging.mkdir(parents=True)
    try:
        venv = make_training_env(cfg)
        model = make_sb3_model(cfg, venv)
        t0 = time.perf_counter()
        callback = _progress_callback(cfg.steps, progress)
        model.learn(total_timesteps=cfg.steps, callback=callback)
        wall = time.perf_counter() - t0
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
            "config": asdict(cfg),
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
        staging.rename(final)
    except BaseException:
        shutil.rmtree(staging, ignore_errors=True)
        raise
    return VictimCard(name, final, card)


def _victim_task(task: str) -> str:
    from .tasks import get_task

    return get_task(task).victims_of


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
