"""Attack-training throughput on this machine, side by side in ONE run.

For each task (Hopper, Ant; zoo PPO victim; observation threat) it measures env steps/s of
  (a) the raw simulation limit: Gymnasium SyncVectorEnv, random actions, no policies;
  (b) our attack trainer (collection with victim + adversary inference, bonus, GAE, PPO) as a
      user runs it (AttackConfig's defaults: 2 MuJoCo threads, the critics fitted in their own
      process), for SA-RL and IMAP-PC; IMAP-PC also with 1 MuJoCo thread and with the critics
      in the trainer's process (and with ``--workers N``, the environments in N processes);
  (c) Stable-Baselines3 PPO (MlpPolicy, same n_envs) on our threat model wrapped as a
      Gymnasium env, with SB3's defaults (torch's default threads, one per core) and with our
      hyperparameters (8192 steps per update, minibatch 2048, 10 epochs) with 1 and with the
      default torch threads — per round the faster of the two is the reference;
and prints the ratios b/a and b/c and the time split of one update (collect / bonus / learn).

This machine's speed drifts by 10-20 % within minutes, so every configuration is built once
and then timed in ``--rounds`` rounds, each timing every configuration in turn: the ratios are
taken within each round and their median is reported (SB3 with its defaults, whose single
update is 131k steps and whose ratio is far from the target, is timed in the first round only).

With a full 10^6-state history (the PC cap; synthetic trajectories, or with ``--history
RUN_DIR`` the real history of a finished PC run on the same task) IMAP-PC is timed with the
kNN search after collection and in the background worker (the default: it searches while the
simulation runs and updates the index during the PPO update); printed: the bonus's share of
the update (the time the update waits for it) and the update against a small history.

    python benchmarks/throughput.py --history runs/hist/hopper-pc runs/hist/ant-pc   # ~15 min per task
    python benchmarks/throughput.py --tasks hopper --rounds 2 --pc-updates 0        # quick look
"""

from __future__ import annotations

import argparse
import contextlib
import functools
import json
import os
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np
import torch
from _states import run_history, trajectories

from imap_rl.algo.bonuses import BonusConfig
from imap_rl.algo.config import AttackConfig
from imap_rl.algo.trainer import Trainer
from imap_rl.blas import one_blas_thread
from imap_rl.envs.tasks import get_task
from imap_rl.envs.threats import build_training_threat, make_threat

SPLIT = ("t_collect", "t_bonus", "t_learn")
CORES = os.cpu_count() or 1


class Raw:
    """(a): Gymnasium's SyncVectorEnv stepped with random actions."""

    def __init__(self, task_name: str, n_envs: int):
        import gymnasium as gym

        task = get_task(task_name)
        self.env = gym.vector.SyncVectorEnv([task.make_env for _ in range(n_envs)])
        self.env.reset(seed=0)
        self.env.action_space.seed(0)
        self.n_envs = n_envs

    def measure(self, steps: int) -> tuple[float, dict[str, float]]:
        t0 = time.perf_counter()
        for _ in range(steps // self.n_envs):
            self.env.step(self.env.action_space.sample())
        return steps // self.n_envs * self.n_envs / (time.perf_counter() - t0), {}

    def close(self) -> None:
        self.env.close()


class Ours:
    """(b): our trainer (AttackConfig defaults unless told); ``history`` prefills the PC history."""

    def __init__(self, task_name: str, method: str, n_envs: int, *, history: np.ndarray | None = None, **cfg_kw):
        bonus = BonusConfig(pc_background=cfg_kw.pop("pc_background", True))
        self.cfg = AttackConfig(
            task=task_name,
            victim=f"zoo:PPO/{task_name}",
            method=method,
            envs=n_envs,
            steps=10**9,
            eval_episodes=0,
            bonus=bonus,
            **cfg_kw,
        )
        self.threat = build_training_threat(self.cfg)
        self.trainer = Trainer(self.cfg, self.threat)
        self.trainer.train_update()  # warm-up: first reset, allocator, faiss, the critics' process
        self.trainer.train_update()  # … and the first streamed PC batch
        self.coverage = [est for _, _, est in getattr(self.trainer.bonus, "coverage", [])]
        if history is not None:
            (pc,) = self.coverage
            pc.wait()
            pc.history.add(history[-pc.history.capacity :])
            pc.index.sync(pc.history, history[:0])  # the (re)training is amortised: see benchmarks/knn.py
            self.trainer.train_update()  # the first batch after the prefill (its states are new to the history)
            pc.wait()

    def measure(self, steps: int) -> tuple[float, dict[str, float]]:
        """Wall-clock steps/s over the updates, including the wait for the last update's background
        index update (PC), so work moved off the critical path is still counted; and the mean split."""
        for est in self.coverage:
            est.wait()
        t0 = time.perf_counter()
        rows = [self.trainer.train_update() for _ in range(max(1, steps // self.cfg.steps_per_update))]
        for est in self.coverage:
            est.wait()
        wall = time.perf_counter() - t0
        split = {k: sum(r[k] for r in rows) / len(rows) for k in SPLIT}
        split["wall"] = wall / len(rows)
        return len(rows) * self.cfg.steps_per_update / wall, split

    def close(self) -> None:
        self.threat.close()
        self.trainer.close()


class Sb3:
    """(c): SB3 PPO on our threat model wrapped as a Gymnasium env (``DummyVecEnv``), as an SB3 user attacks."""

    def __init__(self, task_name: str, n_envs: int, ours_hparams: bool, threads: int):
        from stable_baselines3 import PPO
        from stable_baselines3.common.vec_env import DummyVecEnv

        from imap_rl.envs.threats.gym_adapter import AdversaryEnv

        def factory():
            return AdversaryEnv(lambda: make_threat(task_name, f"zoo:PPO/{task_name}", 1))

        self.threads = threads
        self.venv = DummyVecEnv([factory] * n_envs)
        kwargs = dict(n_steps=8192 // n_envs, batch_size=2048, n_epochs=10) if ours_hparams else {}
        with self._threads():
            self.model = PPO("MlpPolicy", self.venv, seed=0, verbose=0, device="cpu", **kwargs)
            self.n_steps = self.model.n_steps * n_envs
            self.model.learn(self.n_steps)  # warm-up update

    @contextlib.contextmanager
    def _threads(self):
        before = torch.get_num_threads()
        torch.set_num_threads(self.threads)
        try:
            yield
        finally:
            torch.set_num_threads(before)

    def measure(self, steps: int) -> tuple[float, dict[str, float]]:
        n = max(self.n_steps, steps // self.n_steps * self.n_steps)
        with self._threads():
            t0 = time.perf_counter()
            self.model.learn(n, reset_num_timesteps=False)
            return n / (time.perf_counter() - t0), {}

    def close(self) -> None:
        self.venv.close()


def cpu_model() -> str:
    """The processor's name (ratios between runs differ with the host this VM lands on)."""
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                return line.split(":", 1)[1].strip()
    except OSError:
        pass
    import platform

    return platform.processor() or "unknown"


def _split(s: dict[str, float]) -> str:
    tot = s["wall"]
    return (
        f"update {tot:.2f} s: collect {100 * s['t_collect'] / tot:.0f} % / bonus {100 * s['t_bonus'] / tot:.0f} % "
        f"/ learn {100 * s['t_learn'] / tot:.0f} %"
    )


LABELS = {
    "raw": "(a) raw simulation, random actions",
    "sa-rl": "(b) ours, SA-RL",
    "pc": "(b) ours, IMAP-PC",
    "pc_1_sim_thread": "(b) ours, IMAP-PC, 1 MuJoCo thread",
    "pc_local_critics": "(b) ours, IMAP-PC, critics in the trainer's process",
    "pc_workers": "(b) ours, IMAP-PC, worker processes",
    "sb3_defaults": "(c) SB3 PPO, its defaults",
    "sb3_ours_1thr": "(c) SB3 PPO, our hyperparameters, 1 torch thread",
    f"sb3_ours_{CORES}thr": f"(c) SB3 PPO, our hyperparameters, {CORES} torch threads",
    "pc_1e6_foreground": "IMAP-PC, 10^6-state history, kNN after collection",
    "pc_1e6": "IMAP-PC, 10^6-state history, kNN in the background",
}


def configurations(task: str, args: argparse.Namespace, hist: np.ndarray | None) -> dict[str, Callable[[], Any]]:
    """Name -> constructor of each timed configuration (our rows use AttackConfig's defaults:
    2 MuJoCo threads, critics in their own process, the kNN worker in the background)."""
    sb3_envs = args.sb3_envs or args.envs
    c: dict[str, Callable[[], Any]] = {
        "raw": lambda: Raw(task, args.envs),
        "sa-rl": lambda: Ours(task, "sa-rl", args.envs),
        "pc": lambda: Ours(task, "pc", args.envs),
        "pc_1_sim_thread": lambda: Ours(task, "pc", args.envs, sim_threads=1),
        "pc_local_critics": lambda: Ours(task, "pc", args.envs, critic_process=False),
    }
    if args.workers > 1:
        c["pc_workers"] = lambda: Ours(task, "pc", args.envs, workers=args.workers, sim_threads=1)
    c["sb3_defaults"] = lambda: Sb3(task, sb3_envs, ours_hparams=False, threads=CORES)
    for th in sorted({1, CORES}):
        c[f"sb3_ours_{th}thr"] = functools.partial(Sb3, task, sb3_envs, True, th)
    if hist is not None:
        c["pc_1e6_foreground"] = lambda: Ours(task, "pc", args.envs, history=hist, pc_background=False)
        c["pc_1e6"] = lambda: Ours(task, "pc", args.envs, history=hist)
    return c


@one_blas_thread  # as imap_rl.attack runs: numpy's and faiss's OpenBLAS on one thread
def main() -> None:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--tasks", nargs="+", default=["hopper", "ant"])
    p.add_argument("--steps", type=int, default=8192 * 6, help="measured steps per configuration and round")
    p.add_argument(
        "--rounds",
        type=int,
        default=3,
        help="rounds; each times every configuration once, in turn (medians and per-round ratios reported)",
    )
    p.add_argument("--envs", type=int, default=64, help="environments of (a), (b) and (c)")
    p.add_argument("--sb3-envs", type=int, default=None, help="n_envs of SB3 (default: --envs)")
    p.add_argument(
        "--pc-updates", type=int, default=3, help="timed IMAP-PC updates per round with a 10^6-state history (0: skip)"
    )
    p.add_argument(
        "--history",
        type=Path,
        nargs="+",
        default=[],
        metavar="RUN_DIR",
        help="prefill the PC history from these IMAP-PC run dirs (each for its own task)",
    )
    p.add_argument("--workers", type=int, default=1, help="also time our trainer with the envs in N processes")
    p.add_argument(
        "--only",
        nargs="+",
        default=None,
        metavar="NAME",
        help=f"time only these configurations (ratios need raw, sb3_defaults and sb3_ours_*): {', '.join(LABELS)}",
    )
    p.add_argument("--json", type=Path, default=None, help="also write the figures here")
    args = p.parse_args()
    if args.only and (unknown := set(args.only) - set(LABELS)):
        p.error(f"--only: unknown configuration(s) {', '.join(sorted(unknown))}; choose from {', '.join(LABELS)}")
    out: dict[str, Any] = {"cpu": f"{cpu_model()}, {CORES} cores"}
    print(f"CPU: {out['cpu']}", flush=True)
    for task in args.tasks:
        hist, source = None, None
        if args.pc_updates:
            for run_dir in args.history:
                if json.loads((run_dir / "config.json").read_text())["config"]["task"] == task:
                    hist, source = run_history(run_dir), str(run_dir)
            if hist is None:
                obs_dim = make_threat(task, f"zoo:PPO/{task}", 1).obs_dim
                hist, source = trajectories(1_000_000, obs_dim, np.random.default_rng(0)), "synthetic"
        runs = {
            name: make()
            for name, make in configurations(task, args, hist).items()
            if args.only is None or name in args.only
        }
        per_round: dict[str, list[float]] = {name: [] for name in runs}
        splits: dict[str, list[dict[str, float]]] = {name: [] for name in runs}
        for rnd in range(args.rounds):
            for name, run in runs.items():
                if name == "sb3_defaults" and rnd > 0:
                    continue  # one SB3-defaults update is 131k steps; its ratio is far from the target
                steps = args.pc_updates * 8192 if name.startswith("pc_1e6") else args.steps
                sps, split = run.measure(steps)
                per_round[name].append(sps)
                splits[name].append(split)
            last = ", ".join(f"{k} {v[-1]:.0f}" for k, v in per_round.items())
            print(f"{task} round {rnd + 1}/{args.rounds}: {last}", flush=True)
        for run in runs.values():
            run.close()
        sb3_ours = [
            max(v)
            for v in zip(*(per_round.get(f"sb3_ours_{th}thr", [np.nan] * args.rounds) for th in sorted({1, CORES})))
        ]
        r: dict[str, Any] = {
            "rounds": per_round,
            "sb3_ours_best": sb3_ours,
            "pc_history_source": source,
            "pc_history_size": None if hist is None else len(hist),
        }
        r["median"] = {k: float(np.median(v)) for k, v in per_round.items()}
        r["split"] = {
            k: {f: float(np.median([s[f] for s in v])) for f in (*SPLIT, "wall")}
            for k, v in splits.items()
            if v and v[0]
        }
        ratios = {}
        for m in ("sa-rl", "pc", "pc_1_sim_thread", "pc_local_critics", "pc_workers"):
            if m in per_round and {"raw", "sb3_defaults"} <= set(per_round):
                b = np.array(per_round[m])
                ratios[m] = {
                    "b/a": float(np.median(b / np.array(per_round["raw"]))),
                    "b/c defaults": float(np.median(b) / per_round["sb3_defaults"][0]),
                    "b/c ours": float(np.median(b / np.array(sb3_ours))),
                    "b/c ours per round": [float(x) for x in b / np.array(sb3_ours)],
                }
        r["ratios"] = ratios
        out[task] = r
        print(
            f"\n{task} (zoo PPO victim, observation threat, {args.envs} envs; SB3 {args.sb3_envs or args.envs} envs; "
            f"{args.rounds} rounds of {args.steps} steps; medians, per-round figures in brackets)"
        )
        for name, vals in per_round.items():
            split = f"   {_split(r['split'][name])}" if name in r["split"] else ""
            print(
                f"  {LABELS[name]:54s} {np.median(vals):7.0f} steps/s  [{', '.join(f'{v:.0f}' for v in vals)}]{split}"
            )
        for m, q in ratios.items():
            print(
                f"  ratios {m:16s}: b/a {q['b/a']:.2f}   b/c(defaults) {q['b/c defaults']:.2f}   "
                f"b/c(ours, faster SB3 thread count per round) {q['b/c ours']:.2f} "
                f"[{', '.join(f'{x:.2f}' for x in q['b/c ours per round'])}]"
            )
        if "pc_1e6" in per_round and "pc" in per_round:
            small = r["split"]["pc"]  # the same configuration with its own small history
            print(f"  IMAP-PC with a {r['pc_history_size']:,}-state history ({source}):")
            for key in [k for k in ("pc_1e6_foreground", "pc_1e6") if k in per_round]:
                q = r["split"][key]
                print(
                    f"    {LABELS[key]:54s} bonus share {100 * q['t_bonus'] / q['wall']:.1f} % of the update; update "
                    f"{q['wall'] / small['wall'] - 1:+.0%} vs IMAP-PC with a small history"
                )
    if args.json:
        args.json.parent.mkdir(parents=True, exist_ok=True)
        args.json.write_text(json.dumps(out, indent=2, default=float) + "\n")


if __name__ == "__main__":
    main()
