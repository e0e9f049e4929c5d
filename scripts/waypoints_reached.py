"""How an ant-waypoints victim walks: the waypoints it reaches in each deterministic episode of up to 1000 steps
with no attack, and how many steps of each it spends on its back (the torso's up axis below the horizontal).
docs/victims.md quotes it for the ants trained there.

python scripts/waypoints_reached.py --victim trained:ant-waypoints-ppo --episodes 10
"""

from __future__ import annotations

import numpy as np
from _episodes import arguments

from imap_rl.tasks import get_task
from imap_rl.victims import load_victim


def main() -> None:
    args = arguments(__doc__, "ant-waypoints")
    task = get_task(args.task)
    victim = load_victim(args.victim, task)
    env = task.make_env()
    reached, on_back = [], []
    try:
        for episode in range(args.episodes):
            obs, _ = env.reset(seed=episode)
            victim.reset(np.array([True]))
            back = 0
            while True:
                obs, _, terminated, truncated, info = env.step(victim.act(victim.normalize(obs[None]))[0])
                back += not info["upright"]
                if terminated or truncated:
                    break
            reached.append(info["waypoints"])
            on_back.append(back)
    finally:
        env.close()
    r, b = np.array(reached), np.array(on_back)
    print(
        f"{args.victim} on {args.task}, {args.episodes} episodes: waypoints reached {r.sum()} in all, per episode "
        f"{', '.join(map(str, r))} (median {np.median(r):.0f}); none in {int((r == 0).sum())} episodes; "
        f"steps on its back per episode {', '.join(map(str, b))}"
    )


if __name__ == "__main__":
    main()
