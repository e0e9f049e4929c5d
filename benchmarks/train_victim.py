"""``imap-rl train-victim`` against plain Stable-Baselines3 on the same task, side by side in one run.

Two loops, alternated for ``--rounds`` rounds so that both see the same machine load:

  * ``plain SB3``: the script a user would write — ``make_vec_env`` of the Gymnasium env, ``VecNormalize``,
    ``PPO("MlpPolicy")`` (or SAC) with SB3's defaults, ``learn(steps)``, with torch's default thread count;
  * ``train-victim``: :func:`imap_rl.victim_training.train_victim`'s training part — the task's env,
    the same model, ``learn(steps)`` with its progress callback and its torch thread count
    (``TrainVictimConfig.torch_threads``; the measurement and the files after training are not timed: plain
    SB3 does neither).

    python benchmarks/train_victim.py [--task hopper] [--algo ppo] [--steps 20480] [--rounds 3] [--json FILE]

Printed per round: training steps/s of each and their ratio (train-victim / plain SB3; ≈ 1 means the
wrapping costs nothing), then the median ratio.
"""

from __future__ import annotations

import argparse
import json
import statistics
import time
from pathlib import Path

from throughput import cpu_model

from imap_rl.envs.tasks import get_task
from imap_rl.victim_training import TrainVictimConfig, _progress_callback, make_sb3_model, make_training_env


def plain_sb3(env_id: str, kwargs: dict, algo: str, steps: int, seed: int, limit: int, threads: int) -> float:
    import gymnasium as gym
    import stable_baselines3 as sb3
    import torch
    from stable_baselines3.common.env_util import make_vec_env
    from stable_baselines3.common.vec_env import VecNormalize

    venv = VecNormalize(
        make_vec_env(lambda: gym.make(env_id, max_episode_steps=limit, **kwargs), n_envs=1, seed=seed), gamma=0.99
    )
    model = {"ppo": sb3.PPO, "sac": sb3.SAC}[algo]("MlpPolicy", venv, seed=seed, device="cpu", verbose=0)
    torch.set_num_threads(threads)
    t = time.perf_counter()
    model.learn(total_timesteps=steps)
    return steps / (time.perf_counter() - t)


def ours(cfg: TrainVictimConfig) -> float:
    import torch

    torch.set_num_threads(cfg.torch_threads)
    venv = make_training_env(cfg)
    model = make_sb3_model(cfg, venv)
    t = time.perf_counter()
    model.learn(total_timesteps=cfg.steps, callback=_progress_callback(cfg.steps, lambda *a: None))
    return cfg.steps / (time.perf_counter() - t)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--task", default="hopper", help="a task with flat observations (default hopper)")
    ap.add_argument("--algo", default="ppo", choices=("ppo", "sac"))
    ap.add_argument("--steps", type=int, default=20480, help="training steps per loop (default 20480)")
    ap.add_argument("--rounds", type=int, default=3, help="alternated rounds (default 3)")
    ap.add_argument("--json", type=Path, help="also write the figures here")
    args = ap.parse_args()
    import torch

    default_threads = torch.get_num_threads()
    task = get_task(args.task)
    cfg = TrainVictimConfig(task=args.task, algo=args.algo, steps=args.steps)
    rows = []
    for r in range(args.rounds):
        a = plain_sb3(task.env_id, task.env_kwargs, args.algo, args.steps, 0, task.max_episode_steps, default_threads)
        b = ours(cfg)
        rows.append({"round": r, "plain_sb3": a, "train_victim": b, "ratio": b / a})
        print(f"round {r}: plain SB3 {a:7.0f} steps/s · train-victim {b:7.0f} steps/s · ratio {b / a:.3f}", flush=True)
    median = statistics.median(row["ratio"] for row in rows)
    print(f"median ratio train-victim / plain SB3: {median:.3f} ({args.task}, {args.algo}, {args.steps} steps)")
    print(f"torch threads: plain SB3 {default_threads} (torch's default), train-victim {cfg.torch_threads}")
    if args.json:
        out = {"task": args.task, "algo": args.algo, "steps": args.steps, "cpu": cpu_model(), "rounds": rows}
        out["torch_threads"] = {"plain_sb3": default_threads, "train_victim": cfg.torch_threads}
        args.json.write_text(json.dumps({**out, "median_ratio": median}, indent=1) + "\n")


if __name__ == "__main__":
    main()
