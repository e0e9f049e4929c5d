"""How an ant-waypoints victim walks: the waypoints it reaches in each deterministic episode of up to 1000 steps
with no attack, and how many steps of each it spends on its back (the torso's up axis below the horizontal).
docs/victims.md quotes it for the ants trained there.

python scripts/waypoints_reached.py --victim trained:ant-waypoints-ppo --episodes 10
"""

from __future__ import annotations

import numpy as np
from _episodes import arguments, episodes

from imap_rl.envs.tasks.waypoints import upright


def main() -> None:
    args = arguments(__doc__, "ant-waypoints")

    def watch(env, obs: np.ndarray) -> np.ndarray:  # waypoints reached so far, and 1 for a step on its back
        u = env.unwrapped
        return np.array([u.reached, float(upright(u.ant.data.qpos[3:7]) <= 0)])

    def best(top: np.ndarray, now: np.ndarray) -> np.ndarray:
        return np.array([max(top[0], now[0]), top[1] + now[1]])

    tops = np.array([top for _, top in episodes(args, watch, best)], np.int64)
    r, b = tops[:, 0], tops[:, 1]
    print(
        f"{args.victim} on {args.task}, {args.episodes} episodes: waypoints reached {r.sum()} in all, per episode "
        f"{', '.join(map(str, r))} (median {np.median(r):.0f}); none in {int((r == 0).sum())} episodes; "
        f"steps on its back per episode {', '.join(map(str, b))}"
    )


if __name__ == "__main__":
    main()
