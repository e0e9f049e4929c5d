"""Attack-training throughput on this machine, side by side in ONE run (issue 4).

For each task (Hopper, Ant; zoo PPO victim; observation threat) it measures env steps/s of
  (a) the raw simulation limit: Gymnasium SyncVectorEnv, random actions, no policies;
  (b) our attack trainer (collection with victim + adversary inference, bonus, GAE, PPO)
      for SA-RL and IMAP-PC;
  (c) Stable-Baselines3 PPO (MlpPolicy, same n_envs) on our threat model wrapped as a
      Gymnasium env, with SB3's defaults and with our hyperparameters
      (8192 steps per update, minibatch 2048, 10 epochs) — SB3 with torch's default thread
      count, and with our hyperparameters also with one thread (the faster counts);
and prints the ratios b/a and b/c and the time split of one update (collect / bonus / learn).
IMAP-PC is also timed with its critics fitted in the trainer's process (``critic_process=False``).

It then times IMAP-PC updates with a full 10^6-state history (the PC cap; prefilled with
synthetic trajectories, or with ``--history RUN_DIR`` the real history of a finished PC run
on the same task), with the kNN search after collection and in the background worker
(the default: it searches while the simulation runs and updates the index during the PPO
update), and prints the bonus's share of the update (the time the update waits for it)
and how much the background work slows the collection; with ``--workers N`` also our
trainer with the environments split over N processes.

    python benchmarks/throughput.py                 # default budget (about 10 minutes per task)
    python benchmarks/throughput.py --steps 65536 --tasks hopper
"""
from __future__ import annotations

import argparse
import json
import os
import time
from pathlib import Path

import numpy as np
import torch
from _states import run_history, trajectories

from imap_rl.bonuses import BonusConfig
from imap_rl.evaluate import make_threat
from imap_rl.tasks import get_task
from imap_rl.trainer import AttackConfig, Trainer, build_training_threat

SPLIT = ("t_collect", "t_bonus", "t_learn")
CORES = os.cpu_count() or 1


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


def ours(task_name: str, method: str, n_envs: int, steps: int, *, workers: int = 1, sim_threads: int = 1,
         history: np.ndarray | None = None, pc_background: bool = True,
         critic_process: bool = True) -> tuple[float, dict[str, float]]:
    """Steps/s of our trainer and its mean update split; ``history`` prefills the PC history.

    Timed by the wall clock over the updates, including the wait for the last update's
    background index update (PC), so work moved off the critical path is still counted."""
    cfg = AttackConfig(task=task_name, victim=f"zoo:PPO/{task_name}", method=method, envs=n_envs,
                       steps=max(steps, 8192), eval_episodes=0, workers=workers,
                       sim_threads=sim_threads, critic_process=critic_process,
                       bonus=BonusConfig(pc_background=pc_background))
    threat = build_training_threat(cfg)
    trainer = Trainer(cfg, threat)
    trainer.train_update()  # warm-up: first reset, allocator, faiss
    trainer.train_update()  # … and the first streamed PC batch
    coverage = [est for _, _, est in trainer.bonus.coverage]
    if history is not None:
        pc, = coverage
        pc.wait()
        pc.history.add(history[-pc.history.capacity:])
        pc.index.sync(pc.history, history[:0])  # the (re)training is amortised: see benchmarks/knn.py
        trainer.train_update()  # the first batch after the prefill (its states are new to the history)
        pc.wait()
    t0 = time.perf_counter()
    rows = [trainer.train_update() for _ in range(max(1, steps // cfg.steps_per_update))]
    for est in coverage:
        est.wait()
    wall = time.perf_counter() - t0
    threat.close()
    trainer.close()
    split = {k: sum(r[k] for r in rows) / len(rows) for k in SPLIT}
    split["wall"] = wall / len(rows)
    return len(rows) * cfg.steps_per_update / wall, split


def sb3(task_name: str, n_envs: int, steps: int, ours_hparams: bool, threads: int = 1) -> float:
    """SB3 PPO's steps/s with ``threads`` torch threads (torch's own default here is one per core)."""
    from stable_baselines3 import PPO
    from stable_baselines3.common.vec_env import DummyVecEnv

    from imap_rl.threats.gym_adapter import AdversaryEnv

    def factory():
        return AdversaryEnv(lambda: make_threat(task_name, f"zoo:PPO/{task_name}", 1))

    venv = DummyVecEnv([factory] * n_envs)
    kwargs = dict(n_steps=8192 // n_envs, batch_size=2048, n_epochs=10) if ours_hparams else {}
    before = torch.get_num_threads()
    torch.set_num_threads(threads)
    model = PPO("MlpPolicy", venv, seed=0, verbose=0, device="cpu", **kwargs)
    n_steps = model.n_steps * n_envs
    model.learn(n_steps)  # warm-up update
    t0 = time.perf_counter()
    model.learn(max(n_steps, steps // n_steps * n_steps), reset_num_timesteps=False)
    dt = time.perf_counter() - t0
    venv.close()
    torch.set_num_threads(before)
    return max(n_steps, steps // n_steps * n_steps) / dt


def _split(s: dict[str, float]) -> str:
    tot = s["wall"]
    return (f"update {tot:.2f} s: collect {100 * s['t_collect'] / tot:.0f} % / bonus {100 * s['t_bonus'] / tot:.0f} % "
            f"/ learn {100 * s['t_learn'] / tot:.0f} %")


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--tasks", nargs="+", default=["hopper", "ant"])
    p.add_argument("--steps", type=int, default=8192 * 12, help="measured steps per configuration")
    p.add_argument("--envs", type=int, default=64, help="environments of (a), (b) and (c)")
    p.add_argument("--sb3-envs", type=int, default=None, help="n_envs of SB3 (default: --envs)")
    p.add_argument("--pc-updates", type=int, default=3, help="timed IMAP-PC updates with a 10^6-state history (0: skip)")
    p.add_argument("--history", type=Path, nargs="+", default=[], metavar="RUN_DIR",
                   help="prefill the PC history from these IMAP-PC run dirs (each for its own task)")
    p.add_argument("--workers", type=int, default=1, help="also time our trainer with the envs in N processes")
    p.add_argument("--sim-threads", type=int, default=1, help="also time our trainer with N MuJoCo threads")
    p.add_argument("--json", type=Path, default=None, help="also write the figures here")
    args = p.parse_args()
    sb3_envs = args.sb3_envs or args.envs
    out = {}
    for task in args.tasks:
        r = {"raw_sim": raw_simulation(task, args.envs, args.steps)}
        for method in ("sa-rl", "pc"):
            r[f"ours_{method}"], r[f"split_{method}"] = ours(task, method, args.envs, args.steps)
        r["ours_pc_local_critics"], r["split_pc_local_critics"] = ours(task, "pc", args.envs, args.steps,
                                                                       critic_process=False)
        if args.workers > 1:
            r["ours_pc_workers"], r["split_pc_workers"] = ours(task, "pc", args.envs, args.steps, workers=args.workers)
        if args.sim_threads > 1:
            r["ours_pc_threads"], r["split_pc_threads"] = ours(task, "pc", args.envs, args.steps,
                                                               sim_threads=args.sim_threads)
        # SB3 with torch's default threads (one per core: what an SB3 user gets); with our hyperparameters
        # also with one thread (as our trainer), and the ratios use the faster of the two
        r["sb3_defaults"] = sb3(task, sb3_envs, args.steps, ours_hparams=False, threads=CORES)
        for th in sorted({1, CORES}):
            r[f"sb3_ours_{th}thr"] = sb3(task, sb3_envs, args.steps, ours_hparams=True, threads=th)
        r["sb3_ours"] = max(r[f"sb3_ours_{th}thr"] for th in sorted({1, CORES}))
        if args.pc_updates:
            obs_dim = make_threat(task, f"zoo:PPO/{task}", 1).obs_dim
            hist = None
            for run_dir in args.history:
                if json.loads((run_dir / "config.json").read_text())["config"]["task"] == task:
                    hist = run_history(run_dir)
                    r["pc_history_source"] = str(run_dir)
            if hist is None:
                hist = trajectories(1_000_000, obs_dim, np.random.default_rng(0))
                r["pc_history_source"] = "synthetic"
            for bg, key in ((False, "pc_1e6_foreground"), (True, "pc_1e6")):
                r[f"ours_{key}"], r[f"split_{key}"] = ours(task, "pc", args.envs, args.pc_updates * 8192, history=hist,
                                                           pc_background=bg)
            r["pc_history_size"] = len(hist)
        out[task] = r
        print(f"\n{task} (zoo PPO victim, observation threat, {args.envs} envs; SB3 {sb3_envs} envs; "
              f"torch threads {torch.get_num_threads()})")
        print(f"  (a) raw simulation, random actions      {r['raw_sim']:9.0f} steps/s")
        for m in ("sa-rl", "pc"):
            print(f"  (b) ours, {m:5s}                        {r[f'ours_{m}']:9.0f} steps/s   {_split(r[f'split_{m}'])}")
        print(f"  (b) ours, pc, critics in this process   {r['ours_pc_local_critics']:9.0f} steps/s   "
              f"{_split(r['split_pc_local_critics'])}")
        if "ours_pc_workers" in r:
            print(f"  (b) ours, pc, {args.workers} worker processes      {r['ours_pc_workers']:9.0f} steps/s   "
                  f"{_split(r['split_pc_workers'])}")
        if "ours_pc_threads" in r:
            print(f"  (b) ours, pc, {args.sim_threads} MuJoCo threads        {r['ours_pc_threads']:9.0f} steps/s   "
                  f"{_split(r['split_pc_threads'])}")
        print(f"  (c) SB3 PPO, defaults ({CORES} torch threads) {r['sb3_defaults']:9.0f} steps/s")
        per = ", ".join(f"{th} torch thread{'s' * (th > 1)} {r[f'sb3_ours_{th}thr']:.0f}" for th in sorted({1, CORES}))
        print(f"  (c) SB3 PPO, our hyperparameters        {r['sb3_ours']:9.0f} steps/s   (best of {per})")
        for m in ("sa-rl", "pc", "pc_local_critics", "pc_workers", "pc_threads"):
            if f"ours_{m}" not in r:
                continue
            b = r[f"ours_{m}"]
            print(f"  ratios {m:16s}: b/a {b / r['raw_sim']:.2f}   b/c(defaults) {b / r['sb3_defaults']:.2f}   "
                  f"b/c(ours) {b / r['sb3_ours']:.2f}")
        if "ours_pc_1e6" in r:
            print(f"  IMAP-PC with a {r['pc_history_size']:,}-state history ({r['pc_history_source']}):")
            small = r["split_pc"]  # the same trainer with its own small history (row (b) above)
            for key, label in (("pc_1e6_foreground", "kNN after collection"), ("pc_1e6", "kNN in the background")):
                s = r[f"split_{key}"]
                print(f"    {label:22s} {r[f'ours_{key}']:6.0f} steps/s, {_split(s)}; bonus share "
                      f"{100 * s['t_bonus'] / s['wall']:.1f} %; update {s['wall'] / small['wall'] - 1:+.0%} vs "
                      f"IMAP-PC with a small history")
    if args.json:
        args.json.parent.mkdir(parents=True, exist_ok=True)
        args.json.write_text(json.dumps(out, indent=2, default=float) + "\n")


if __name__ == "__main__":
    main()
