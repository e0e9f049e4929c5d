"""What a sparse task's adversary reward makes of given attacks: each attack's victim success, episode length and
falls, and its discounted return (from the episode's start) under two per-step rewards — the paper's ``−success``
(imap-rl's) and the authors' code's ``1 − success``. An attack that fells the victim before its goal should score
above no attack under the reward an adversary is trained on; docs/design.md ("Objective") shows the figures.

python scripts/sparse_objective.py --task sparse-hopper --victim zoo:PPO/hopper \\
    experiments/dense-zoo/runs/hopper-zoo-PPO-hopper-sa-rl-2M-s0 …

Each positional argument is an attack run folder (its adversary.pt is replayed on ``--task``, which must have the
adversary's observation size: a dense task's adversary on its sparse task, for instance).
"""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np

from imap_rl.algo.adversary import load_adversary
from imap_rl.envs.tasks import get_task
from imap_rl.envs.threats.factory import make_threat
from imap_rl.evaluate import EpisodeStats, baseline_attacks, run_episodes


def returns(stats: EpisodeStats, gamma: float) -> dict[str, float]:
    """Mean discounted return from the first step under each reward; an episode of length L that ends in success
    pays −1 (or 0) at step L, every other step 0 (or 1)."""
    length = np.asarray(stats.lengths, np.float64)
    won = np.asarray(stats.victim_won, np.float64)
    last = gamma ** (length - 1)
    return {
        "−success": float(np.mean(-won * last)),
        "1 − success": float(np.mean((1 - gamma**length) / (1 - gamma) - won * last)),
    }


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("runs", nargs="*", type=Path, help="attack run folders (adversary.pt inside)")
    p.add_argument("--task", default="sparse-hopper")
    p.add_argument("--victim", default="", help="victim spec (default: the task's)")
    p.add_argument("--episodes", type=int, default=100)
    p.add_argument("--gamma", type=float, default=0.99, help="the adversary's discount (imap-rl's default)")
    p.add_argument("--seed", type=int, default=1000)
    args = p.parse_args()
    task = get_task(args.task)
    if not task.success_task:
        p.error(f"{args.task} is not a success task")
    threat = make_threat(args.task, args.victim or task.default_victim, 8)
    attacks = baseline_attacks(args.task, ("none", "random"), "linf", threat.act_dim)
    for run in args.runs:
        adversary = load_adversary(run / "adversary.pt")
        attacks[run.name] = lambda obs, rngs, a=adversary: a.act(obs)
    print(f"{args.task}, victim {threat.victim.description}, {args.episodes} episodes, γ = {args.gamma}\n")
    print("| attack | victim success | mean length | falls | return, −success | return, 1 − success |")
    print("|---|---|---|---|---|---|")
    for name, attack in attacks.items():
        s = run_episodes(threat, episodes=args.episodes, seed=args.seed, attack=attack)
        lengths, won = np.asarray(s.lengths), np.asarray(s.victim_won)
        falls = float(np.mean(~won & (lengths < task.max_episode_steps)))
        r = returns(s, args.gamma)
        print(
            f"| {name} | {won.mean():.0%} | {lengths.mean():.1f} | {falls:.0%} | {r['−success']:.3f} "
            f"| {r['1 − success']:.1f} |",
            flush=True,
        )
    threat.close()


if __name__ == "__main__":
    main()
