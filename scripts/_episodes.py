"""The deterministic no-attack episodes the victim-measuring scripts share (``victim_height``, ``goal_approach``)."""

from __future__ import annotations

import argparse
from collections.abc import Callable, Iterator
from typing import Any

import numpy as np

from imap_rl.envs.tasks import get_task
from imap_rl.envs.victims import load_victim


def arguments(doc: str, task: str) -> argparse.Namespace:
    """``--task`` (default ``task``), ``--victim`` and ``--episodes`` (20), described by ``doc``'s first line."""
    p = argparse.ArgumentParser(description=doc.splitlines()[0])
    p.add_argument("--task", default=task)
    p.add_argument("--victim", required=True, help="victim spec, e.g. trained:NAME")
    p.add_argument("--episodes", type=int, default=20)
    return p.parse_args()


def episodes(args: argparse.Namespace, watch: Callable[[Any, np.ndarray], float], best: Callable) -> Iterator[tuple]:
    """For each episode (seeded by its number): ``watch(env, obs)`` at its start and its ``best`` (``max`` or
    ``min``) over every step's observation, as (start, best)."""
    task = get_task(args.task)
    victim = load_victim(args.victim, task)
    env = task.make_env()
    try:
        for episode in range(args.episodes):
            obs, _ = env.reset(seed=episode)
            victim.reset(np.array([True]))
            first = top = watch(env, obs)
            while True:
                obs, _, terminated, truncated, _ = env.step(victim.act(victim.normalize(obs[None]))[0])
                top = best(top, watch(env, obs))
                if terminated or truncated:
                    break
            yield first, top
    finally:
        env.close()
