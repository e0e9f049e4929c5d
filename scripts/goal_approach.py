"""How near a maze victim gets to its goal: the distance from the goal at the start of each deterministic episode
with no attack and the closest the victim came to it (the goal counts as reached within 0.45). docs/victims.md
quotes it for a victim that never reaches its goal.

python scripts/goal_approach.py --task ant-umaze --victim sb3:ckpt-model.zip+ckpt-vecnormalize.pkl
"""

from __future__ import annotations

import numpy as np
from _episodes import arguments, episodes


def main() -> None:
    args = arguments(__doc__, "ant-umaze")

    def distance(env, obs):  # [achieved_goal, desired_goal, observation]
        return float(np.linalg.norm(obs[0:2] - obs[2:4]))

    s, c = (np.array(x) for x in zip(*episodes(args, distance, min), strict=True))
    gain = s - c
    print(
        f"{args.victim} on {args.task}, {args.episodes} episodes: distance to the goal at the start median "
        f"{np.median(s):.2f} (range {s.min():.2f}–{s.max():.2f}), closest approach median {np.median(c):.2f}; "
        f"nearer by median {np.median(gain):.2f} (at most {gain.max():.2f}); within 0.45 in {int((c <= 0.45).sum())}"
    )


if __name__ == "__main__":
    main()
