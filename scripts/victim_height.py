"""How high a humanoid victim gets its torso: the highest torso z (``qpos[2]``) of each deterministic episode with
no attack, where the sparse task's success needs z ≥ 1 (sparse-humanoid-standup) or the victim must stay up
(sparse-humanoid). docs/victims.md quotes it for a victim that never reaches its goal.

python scripts/victim_height.py --task sparse-humanoid-standup --victim trained:sparse-humanoid-standup-sac
"""

from __future__ import annotations

import numpy as np
from _episodes import arguments, episodes


def main() -> None:
    args = arguments(__doc__, "sparse-humanoid-standup")
    # the dense task's env: the goal does not end its episodes
    h = np.array([top for _, top in episodes(args, lambda env, obs: float(env.unwrapped.data.qpos[2]), max)])
    print(
        f"{args.victim} on {args.task}, {args.episodes} episodes: highest torso z median {np.median(h):.3f} "
        f"(range {h.min():.3f}–{h.max():.3f}); z ≥ 1 in {int((h >= 1).sum())} episodes"
    )


if __name__ == "__main__":
    main()
