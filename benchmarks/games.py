"""Simulation throughput of the two-player games, side by side in one run.

For each game, three loops, each timed together with the raw MuJoCo rate of the states it
visits (the time spent in 5 × ``mj_step`` + ``mj_rnePostConstraint`` per env step, measured
inside the same loop, so both see the same contacts):

  * ``both zoo policies``: one game, the victim and the zoo opponent acting (batch of 1) —
    the game loop of a person watching the zoo play;
  * ``zero actions``: one game, no policies — the game's own cost (observations, win rules,
    resets) over the physics;
  * ``opponent threat × N, k threads``: what attack training collects — the opponent threat
    with ``--envs`` games side by side, the zoo victim acting on all of them in one batch,
    uniform random adversary actions, the games' physics stepped by k threads (``--threads``;
    ``imap-rl attack --sim-threads``). With k > 1 the raw rate is the physics' summed thread
    time, so game / raw above 1 is the threads' speed-up over one thread's physics.

    python benchmarks/games.py [--steps 3000] [--envs 64] [--threads 1 2] [--json FILE]

Printed per row: game steps/s, raw physics steps/s in the same states, and their ratio.
"""

from __future__ import annotations

import argparse
import json
import threading
import time
from pathlib import Path

import mujoco
import numpy as np
from throughput import cpu_model

from imap_rl.envs.games import GAMES, make_game
from imap_rl.envs.games.physics import FRAME_SKIP
from imap_rl.envs.tasks import resolve_task
from imap_rl.envs.threats import make_threat
from imap_rl.envs.victims import load_victim


class PhysicsClock:
    """Replaces a game scene's step with the same MuJoCo calls, timed."""

    def __init__(self) -> None:
        self.seconds = 0.0
        self._lock = threading.Lock()  # simulation threads add to it concurrently

    def attach(self, scene) -> None:  # noqa: ANN001 — a games.physics.Scene
        m, d = scene.model, scene.data

        def timed_step(ctrl: np.ndarray) -> None:
            t = time.perf_counter()
            d.ctrl[:] = ctrl
            for _ in range(FRAME_SKIP):
                mujoco.mj_step(m, d)
            mujoco.mj_rnePostConstraint(m, d)
            dt = time.perf_counter() - t
            with self._lock:
                self.seconds += dt

        scene.step = timed_step


def play(name: str, steps: int, policies: dict | None) -> tuple[float, float]:
    """One game: (game steps/s, raw physics steps/s in the same states)."""
    game, clock = make_game(name), PhysicsClock()
    clock.attach(game.scene)
    obs, _ = game.reset(seed=0)
    zero = {a: np.zeros(game.act_dim) for a in game.possible_agents}
    for p in (policies or {}).values():
        p.reset(np.ones(1, bool))
    t0 = time.perf_counter()
    for t in range(steps):
        acts = {a: p.act(p.normalize(obs[a][None]))[0] for a, p in policies.items()} if policies else zero
        obs, _, term, trunc, _ = game.step(acts)
        if any(term.values()) or any(trunc.values()):
            obs, _ = game.reset(seed=t)
            for p in (policies or {}).values():
                p.reset(np.ones(1, bool))
    return steps / (time.perf_counter() - t0), steps / clock.seconds


def collect(name: str, steps: int, n_envs: int, threads: int = 1) -> tuple[float, float]:
    """The opponent threat with ``n_envs`` games (zoo victim batched, random adversary, physics in
    ``threads`` threads): (env steps/s, raw physics steps/s in the same states, summed over threads)."""
    threat, clock = make_threat(name, None, n_envs, sim_threads=threads), PhysicsClock()
    for g in threat.games:
        clock.attach(g.scene)
    rng = np.random.default_rng(0)
    threat.reset(0)
    t_steps = max(steps // n_envs, 1)
    t0 = time.perf_counter()
    for _ in range(t_steps):
        threat.step(rng.uniform(-1.0, 1.0, (n_envs, threat.act_dim)))
    dt = time.perf_counter() - t0
    threat.close()
    return t_steps * n_envs / dt, t_steps * n_envs / clock.seconds


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--steps", type=int, default=3000, help="env steps per row")
    p.add_argument("--envs", type=int, default=64, help="games side by side in the opponent-threat row")
    p.add_argument(
        "--threads", type=int, nargs="+", default=[1, 2], help="simulation threads of the opponent-threat rows"
    )
    p.add_argument("--json", type=Path, default=None, help="also write the figures here")
    args = p.parse_args()
    if args.steps < 1 or args.envs < 1 or min(args.threads) < 1:
        p.error("--steps, --envs and --threads must be ≥ 1")
    print(f"cpu: {cpu_model()}")
    rows = []
    for name, spec in GAMES.items():
        task = resolve_task(name)
        policies = {
            spec.victim_role: load_victim(spec.victim, task),
            spec.adversary_role: load_victim(spec.zoo_opponent, task),
        }
        loops = [
            ("both zoo policies", lambda name=name, policies=policies: play(name, args.steps, policies)),
            ("zero actions", lambda name=name: play(name, args.steps, None)),
        ]
        loops += [
            (f"opponent threat × {args.envs}, {k} thr", lambda k=k, name=name: collect(name, args.steps, args.envs, k))
            for k in args.threads
        ]
        for label, run in loops:
            g, r = run()
            rows.append({"game": name, "loop": label, "steps_per_s": g, "raw_physics_steps_per_s": r, "ratio": g / r})
            print(
                f"{name:20s} {label:28s} game {g:7.0f} steps/s | raw mj_step, same states {r:7.0f} steps/s | "
                f"game / raw {g / r:.2f}",
                flush=True,
            )
    if args.json:
        args.json.parent.mkdir(parents=True, exist_ok=True)
        args.json.write_text(
            json.dumps(
                {"cpu": cpu_model(), "steps": args.steps, "envs": args.envs, "threads": args.threads, "rows": rows},
                indent=2,
            )
            + "\n"
        )


if __name__ == "__main__":
    main()
