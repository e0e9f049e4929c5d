"""What is trained: the SB3 model (PPO or SAC, HER on goal-conditioned tasks) and its task's environment."""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

from .config import HER_SETTINGS, SB3_BUFFER_SIZE, TrainVictimConfig

ProgressFn = Callable[[int, int, float], None]
"""(steps done, total steps, mean return of the last episodes) → None."""


def make_sb3_model(cfg: TrainVictimConfig, venv: Any) -> Any:
    """The SB3 model ``train-victim`` trains (also what the throughput benchmark compares with)."""
    import stable_baselines3 as sb3

    lr = {"learning_rate": cfg.lr} if cfg.lr else {}
    # SAC's replay buffer holds every step of a training shorter than SB3's default size (1M) either way; sized
    # to the training it takes less memory and the training is the same (a resume builds it for its own --steps)
    buffer = {"buffer_size": min(SB3_BUFFER_SIZE, cfg.steps + 2 * cfg.envs)}
    policy = {  # --net and --critics, over the defaults (SB3's, or HER_SETTINGS' with --her)
        **({"net_arch": cfg.hidden_sizes} if cfg.hidden_sizes else {}),
        **({"n_critics": cfg.critics} if cfg.critics else {}),
    }
    sac = {  # the SAC options given, over the defaults (SB3's, or HER_SETTINGS' with --her)
        **buffer,
        **({"ent_coef": cfg.entropy_coefficient} if cfg.ent_coef else {}),
        **({"tau": cfg.tau} if cfg.tau else {}),
        **({"learning_starts": cfg.learning_starts} if cfg.learning_starts else {}),
        **({"action_noise": _action_noise(cfg.action_noise, venv)} if cfg.action_noise else {}),
    }
    if cfg.her:
        policy_kwargs = {**HER_SETTINGS["policy_kwargs"], **policy}
        return sb3.SAC(
            "MultiInputPolicy",
            venv,
            replay_buffer_class=sb3.HerReplayBuffer,
            replay_buffer_kwargs={"goal_selection_strategy": "future", "n_sampled_goal": 4},
            seed=cfg.seed,
            device="cpu",
            verbose=0,
            **{**HER_SETTINGS, "gamma": cfg.discount, "policy_kwargs": policy_kwargs, **lr, **sac},
        )
    algo = {"ppo": sb3.PPO, "sac": sb3.SAC}[cfg.algo]
    extra = {**lr, **({"policy_kwargs": policy} if policy else {}), **(sac if cfg.algo == "sac" else {})}
    return algo("MlpPolicy", venv, gamma=cfg.discount, seed=cfg.seed, device="cpu", verbose=0, **extra)


def _action_noise(sigma: float, venv: Any) -> Any:
    import numpy as np
    from stable_baselines3.common.noise import NormalActionNoise

    n = int(np.prod(venv.action_space.shape))
    return NormalActionNoise(mean=np.zeros(n), sigma=np.full(n, sigma))


def make_training_env(cfg: TrainVictimConfig) -> Any:
    """``cfg.envs`` Monitor-wrapped environments of the task's victims, under VecNormalize."""
    from stable_baselines3.common.env_util import make_vec_env
    from stable_baselines3.common.vec_env import VecNormalize

    from ..envs.tasks import GoalTask, get_task

    task = get_task(cfg.task)
    if isinstance(task, GoalTask) and cfg.her:  # dict observations, the env's own sparse reward
        venv = make_vec_env(task.make_her_env, n_envs=cfg.envs, seed=cfg.seed)
        return VecNormalize(venv, gamma=cfg.discount, norm_reward=False)
    # the env's own (dense) reward; a sparse task's goal lives in the threat, not in its env
    venv = make_vec_env(task.make_env, n_envs=cfg.envs, seed=cfg.seed)
    return VecNormalize(venv, gamma=cfg.discount, norm_reward=cfg.norm_reward)


def _observations(sizes: int | dict[str, int]) -> str:
    if isinstance(sizes, dict):
        return "goal-conditioned observations (" + ", ".join(f"{k}: {n}" for k, n in sorted(sizes.items())) + ")"
    return f"plain observations of {sizes} values"


def _victim_task(task: str) -> str:
    from ..envs.tasks import get_task

    return get_task(task).victims_of


def _training_env(cfg: TrainVictimConfig) -> dict[str, Any]:
    """The environment the victim was trained on, for its card: id, kwargs and time limit (a maze under HER
    trains on its continuing form, :meth:`GoalTask.make_her_env`)."""
    from ..envs.tasks import GoalTask, get_task

    task = get_task(cfg.task)
    her = task.her_env_kwargs if isinstance(task, GoalTask) and cfg.her else {}
    return {"id": task.env_id, "kwargs": {**task.env_kwargs, **her}, "max_episode_steps": task.max_episode_steps}
