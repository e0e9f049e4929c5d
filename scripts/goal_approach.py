"""How near a maze victim gets to its goal: the distance from the goal at the start of each deterministic episode
with no attack and the closest the victim came to it (the goal counts as reached within 0.45). docs/victims.md
quotes it for a victim that never reaches its goal.

python scripts/goal_approach.py --task ant-umaze --victim sb3:ckpt-model.zip+ckpt-vecnormalize.pkl
"""

from __future__ import annotations

import argparse

import numpy as np

from imap_rl.tasks import get_task
from imap_rl.victims import load_victim


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--task", default="ant-umaze")
    p.add_argument("--victim", required=True, help="victim spec, e.g. trained:ant-umaze-sac-her")
    p.add_argument("--episodes", type=int, default=20)
    args = p.parse_args()
    task = get_task(args.task)
    victim = load_victim(args.victim, task)
    env = task.make_env()
    start, closest = [], []
    for episode in range(args.episodes):
        obs, _ = env.reset(seed=episode)
        victim.reset(np.array([True]))
        first = float(np.linalg.norm(obs[0:2] - obs[2:4]))  # [achieved_goal, desired_goal, observation]
        best = first
        while True:
            action = victim.act(victim.normalize(obs[None]))[0]
            obs, _, terminated, truncated, _ = env.step(action)
            best = min(best, float(np.linalg.norm(obs[0:2] - obs[2:4])))
            if terminated or truncated:
                break
        start.append(first)
        closest.append(best)
    env.close()
    s, c = np.asarray(start), np.asarray(closest)
    gain = s - c
    print(
        f"{args.victim} on {args.task}, {args.episodes} episodes: distance to the goal at the start median "
        f"{np.median(s):.2f} (range {s.min():.2f}–{s.max():.2f}), closest approach median {np.median(c):.2f}; "
        f"nearer by median {np.median(gain):.2f} (at most {gain.max():.2f}); within 0.45 in {int((c <= 0.45).sum())}"
    )


if __name__ == "__main__":
    main()
