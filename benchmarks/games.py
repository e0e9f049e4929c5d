"""Simulation throughput of the two-player games (issue 5), side by side in one run.

For each game, with both zoo policies acting (victim and zoo opponent, batch of 1) and
with zero actions: env steps/s of the whole game loop (policies, observations, win rules,
resets) and the raw MuJoCo rate of the same states (the time spent in 5 × ``mj_step`` +
``mj_rnePostConstraint`` per env step, measured inside the same run, so both see the same
contacts).

    python benchmarks/games.py [--steps 3000]
"""
from __future__ import annotations

import argparse
import time

import imap_rl  # noqa: F401, I001 — first: its thread settings apply before numpy loads, as for `imap-rl`
import mujoco
import numpy as np

from imap_rl.games import GAMES, make_game
from imap_rl.games.physics import FRAME_SKIP
from imap_rl.tasks import resolve_task
from imap_rl.victims import load_victim


def play(game, steps: int, policies: dict | None) -> tuple[float, float]:
    """(game steps/s, raw physics steps/s in the same states)."""
    m, d = game.scene.model, game.scene.data
    physics = 0.0

    def timed_step(ctrl: np.ndarray) -> None:
        nonlocal physics
        t = time.perf_counter()
        d.ctrl[:] = ctrl
        for _ in range(FRAME_SKIP):
            mujoco.mj_step(m, d)
        mujoco.mj_rnePostConstraint(m, d)
        physics += time.perf_counter() - t

    game.scene.step = timed_step
    obs, _ = game.reset(seed=0)
    zero = {a: np.zeros(17) for a in game.possible_agents}
    if policies:
        for p in policies.values():
            p.reset(np.ones(1, bool))
    t0 = time.perf_counter()
    for t in range(steps):
        acts = {a: p.act(p.normalize(obs[a][None]))[0] for a, p in policies.items()} if policies else zero
        obs, _, term, trunc, _ = game.step(acts)
        if any(term.values()) or any(trunc.values()):
            obs, _ = game.reset(seed=t)
            for p in (policies or {}).values():
                p.reset(np.ones(1, bool))
    return steps / (time.perf_counter() - t0), steps / physics


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--steps", type=int, default=3000)
    args = p.parse_args()
    for name, spec in GAMES.items():
        game = make_game(name)
        task = resolve_task(name)
        policies = {spec.victim_role: load_victim(spec.victim, task), spec.adversary_role: load_victim(spec.zoo_opponent, task)}
        for label, pols in (("both zoo policies", policies), ("zero actions", None)):
            g, r = play(game, args.steps, pols)
            print(f"{name:20s} {label:18s} game {g:7.0f} steps/s | raw mj_step, same states {r:7.0f} steps/s | "
                  f"game / raw {g / r:.2f}")


if __name__ == "__main__":
    main()
