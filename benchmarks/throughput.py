"""Attack-training throughput on this machine, side by side in ONE run (issue 4).

For each task (Hopper, Ant; zoo PPO victim; observation threat) it measures env steps/s of
  (a) the raw simulation limit: Gymnasium SyncVectorEnv, random actions, no policies;
  (b) our attack trainer (collection with victim + adversary inference, bonus, GAE, PPO)
      for SA-RL and IMAP-PC;
  (c) Stable-Baselines3 PPO (MlpPolicy, same n_envs) on our threat model wrapped as a
      Gymnasium env, with SB3's defaults and with our hyperparameters
      (8192 steps per update, minibatch 2048, 10 epochs);
and prints the ratios b/a and b/c and the time split of one update (collect / bonus / learn).

    python benchmarks/throughput.py                 # default budget (a few minutes per task)
    python benchmarks/throughput.py --steps 65536 --tasks hopper
"""
from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

import torch

from imap_rl.evaluate import make_threat
from imap_rl.tasks import get_task
from imap_rl.trainer import AttackConfig, Trainer


def raw_simulation(task_name: str, n_envs: int, steps: int) -> float:
    import gymnasium as gym

    task = get_task(task_name)
    env = gym.vector.SyncVectorEnv([task.make_env for _ in range(n_envs)])
    env.reset(seed=0)
    env.action_space.seed(0)
    t0 = time.perf_counter()
    for _ in range(steps // n_envs):
        env.step(env.action_space.sample())
    dt = time.perf_counter() - t0
    env.close()
    return steps // n_envs * n_envs / dt


def ours(task_name: str, method: str, n_envs: int, steps: int) -> tuple[float, dict[str, float]]:
    cfg = AttackConfig(task=task_name, victim=f"zoo:PPO/{task_name}", method=method, envs=n_envs,
                       steps=max(steps, 8192), eval_episodes=0)
    threat = make_threat(cfg.task, cfg.victim, cfg.envs)
    trainer = Trainer(cfg, threat)
    trainer.train_update()  # warm-up: first reset, allocator, faiss
    rows = [trainer.train_update() for _ in range(max(1, steps // cfg.steps_per_update))]
    threat.close()
    total = sum(r["t_collect"] + r["t_bonus"] + r["t_learn"] for r in rows)
    split = {k: sum(r[k] for r in rows) / len(rows) for k in ("t_collect", "t_bonus", "t_learn")}
    return len(rows) * cfg.steps_per_update / total, split


def sb3(task_name: str, n_envs: int, steps: int, ours_hparams: bool) -> float:
    from stable_baselines3 import PPO
    from stable_baselines3.common.vec_env import DummyVecEnv

    from imap_rl.threats.gym_adapter import AdversaryEnv

    def factory():
        return AdversaryEnv(lambda: make_threat(task_name, f"zoo:PPO/{task_name}", 1))

    venv = DummyVecEnv([factory] * n_envs)
    kwargs = dict(n_steps=8192 // n_envs, batch_size=2048, n_epochs=10) if ours_hparams else {}
    model = PPO("MlpPolicy", venv, seed=0, verbose=0, device="cpu", **kwargs)
    n_steps = model.n_steps * n_envs
    model.learn(n_steps)  # warm-up update
    t0 = time.perf_counter()
    model.learn(max(n_steps, steps // n_steps * n_steps), reset_num_timesteps=False)
    dt = time.perf_counter() - t0
    venv.close()
    return max(n_steps, steps // n_steps * n_steps) / dt


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--tasks", nargs="+", default=["hopper", "ant"])
    p.add_argument("--steps", type=int, default=8192 * 12, help="measured steps per configuration")
    p.add_argument("--envs", type=int, default=64, help="environments of (a), (b) and (c)")
    p.add_argument("--sb3-envs", type=int, default=8, help="n_envs of SB3 (its DummyVecEnv steps them one by one)")
    p.add_argument("--json", type=Path, default=None, help="also write the figures here")
    args = p.parse_args()
    torch.set_num_threads(1)
    out = {}
    for task in args.tasks:
        r = {"raw_sim": raw_simulation(task, args.envs, args.steps)}
        for method in ("sa-rl", "pc"):
            r[f"ours_{method}"], r[f"split_{method}"] = ours(task, method, args.envs, args.steps)
        r["sb3_defaults"] = sb3(task, args.sb3_envs, args.steps, ours_hparams=False)
        r["sb3_ours"] = sb3(task, args.sb3_envs, args.steps, ours_hparams=True)
        out[task] = r
        print(f"\n{task} (zoo PPO victim, observation threat, {args.envs} envs; SB3 {args.sb3_envs} envs)")
        print(f"  (a) raw simulation, random actions      {r['raw_sim']:9.0f} steps/s")
        for m in ("sa-rl", "pc"):
            s = r[f"split_{m}"]
            tot = sum(s.values())
            print(f"  (b) ours, {m:5s}                        {r[f'ours_{m}']:9.0f} steps/s   "
                  f"update split: collect {100 * s['t_collect'] / tot:.0f} % / bonus {100 * s['t_bonus'] / tot:.0f} % "
                  f"/ learn {100 * s['t_learn'] / tot:.0f} %")
        print(f"  (c) SB3 PPO, defaults                   {r['sb3_defaults']:9.0f} steps/s")
        print(f"  (c) SB3 PPO, our hyperparameters        {r['sb3_ours']:9.0f} steps/s")
        for m in ("sa-rl", "pc"):
            b = r[f"ours_{m}"]
            print(f"  ratios {m:5s}: b/a {b / r['raw_sim']:.2f}   b/c(defaults) {b / r['sb3_defaults']:.2f}   "
                  f"b/c(ours) {b / r['sb3_ours']:.2f}")
    if args.json:
        args.json.write_text(json.dumps(out, indent=2, default=float) + "\n")


if __name__ == "__main__":
    main()
