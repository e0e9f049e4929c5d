"""Building threat environments: a task, a victim and a threat model, as one vectorised environment.

:func:`make_threat` is the one place a threat is assembled (evaluation, training, rendering, studies);
:func:`build_threat` and :func:`build_training_threat` take the settings from an attack config.
"""

from __future__ import annotations

import functools
from typing import Any

import numpy as np

from .base import SlotThreat, ThreatEnv
from .observation import Norm

#: Simulation backends of the single-agent tasks: ``direct`` (imap_rl.envs.threats.direct_mujoco: the same
#: MuJoCo models and calls, bookkeeping vectorised in numpy; identical results, tested) or ``gymnasium``.
SIM_BACKENDS = ("direct", "gymnasium")


def make_threat(
    task_name: Any,
    victim_spec: Any,
    n_envs: int,
    *,
    threat: str = "observation",
    eps: float | None = None,
    norm: Norm = "linf",
    white_box: bool = False,
    deterministic: bool = True,
    seed: int = 0,
    render_mode: str | None = None,
    sim_threads: int = 1,
    sim_backend: str = "direct",
) -> SlotThreat:
    """The threat environment of a task: observation/action perturbation, or the opponent in a game
    (``sim_threads``: MuJoCo threads, all tasks; ``sim_backend``: one of :data:`SIM_BACKENDS`,
    single-agent tasks)."""
    from ..tasks import GameTask, resolve_task
    from ..victims import load_victim
    from .single_agent import SingleAgentThreat

    task = resolve_task(task_name)
    if victim_spec is None and not task.default_victim:
        from ...errors import ImapError

        her = " --algo sac --her" if hasattr(task, "make_goal_env") else ""
        raise ImapError(
            f"task {task.name} has no default victim: give --victim, e.g. one trained with "
            f"imap-rl train-victim --task {task.name}{her} (then --victim trained:NAME)"
        )
    victim = load_victim(victim_spec if victim_spec is not None else task.default_victim, task)
    rng = np.random.default_rng(seed)
    if isinstance(task, GameTask):
        from .opponent import OpponentThreat

        return OpponentThreat(
            task.game,
            victim,
            n_envs,
            victim_deterministic=deterministic,
            victim_rng=rng,
            render_mode=render_mode,
            sim_threads=sim_threads,
        )
    return SingleAgentThreat(
        task,
        victim,
        n_envs,
        kind=threat,  # type: ignore[arg-type]  # checked by AttackConfig.validate
        eps=eps,
        norm=norm,
        white_box=white_box,
        victim_deterministic=deterministic,
        victim_rng=rng,
        render_mode=render_mode,
        sim_threads=sim_threads,
        direct=sim_backend == "direct",
    )


def build_threat(cfg: Any, n_envs: int) -> SlotThreat:
    """The threat of attack config ``cfg`` (an :class:`~imap_rl.algo.config.AttackConfig`) with ``n_envs``
    environments."""
    return make_threat(cfg.task, cfg.victim, n_envs, **_threat_options(cfg))


def _threat_options(cfg: Any) -> dict[str, Any]:
    """The keyword arguments of :func:`make_threat` that an attack config sets."""
    return {
        "threat": cfg.threat,
        "eps": cfg.eps,
        "norm": cfg.norm,
        "white_box": cfg.white_box,
        "sim_threads": cfg.sim_threads,
        "sim_backend": cfg.sim_backend,
    }


def build_training_threat(cfg: Any) -> ThreatEnv:
    """The training environments: in this process, or split over ``cfg.workers`` processes."""
    if cfg.workers == 1:
        return build_threat(cfg, cfg.envs)
    from .parallel import ParallelThreat

    build_threat(cfg, 1).close()  # fail here, with a clear error, before any worker starts
    factory = functools.partial(make_threat, cfg.task, cfg.victim, **_threat_options(cfg))
    return ParallelThreat(factory, cfg.envs, cfg.workers)
