"""How high a humanoid victim gets its torso: the highest torso z (``qpos[2]``) of each deterministic episode with
no attack, where the sparse task's success needs z ≥ 1 (sparse-humanoid-standup) or the victim must stay up
(sparse-humanoid). docs/victims.md quotes it for a victim that never reaches its goal.

python scripts/victim_height.py --task sparse-humanoid-standup --victim trained:sparse-humanoid-standup-sac
"""

from __future__ import annotations

import argparse

import numpy as np

from imap_rl.tasks import get_task
from imap_rl.victims import load_victim


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--task", default="sparse-humanoid-standup")
    p.add_argument("--victim", required=True, help="victim spec, e.g. trained:sparse-humanoid-standup-sac")
    p.add_argument("--episodes", type=int, default=20)
    args = p.parse_args()
    task = get_task(args.task)
    victim = load_victim(args.victim, task)
    env = task.make_env()
    heights = []
    for episode in range(args.episodes):
        obs, _ = env.reset(seed=episode)
        victim.reset(np.array([True]))
        top = float(env.unwrapped.data.qpos[2])
        while True:
            action = victim.act(victim.normalize(obs[None]))[0]
            obs, _, terminated, truncated, _ = env.step(action)  # the dense task's env: the goal does not end it
            top = max(top, float(env.unwrapped.data.qpos[2]))
            if terminated or truncated:
                break
        heights.append(top)
    env.close()
    h = np.asarray(heights)
    print(
        f"{args.victim} on {args.task}, {args.episodes} episodes: highest torso z median {np.median(h):.3f} "
        f"(range {h.min():.3f}–{h.max():.3f}); z ≥ 1 in {int((h >= 1).sum())} episodes"
    )


if __name__ == "__main__":
    main()
