"""Print the no-attack (and optionally random-attack) returns of the zoo victims as a Markdown table.

python scripts/measure_zoo.py --episodes 50 [--random]
"""

from __future__ import annotations

import argparse

from imap_rl.evaluate import EvaluateConfig, evaluate

METHODS = ("PPO", "ATLA-PPO", "SA-PPO")
TASKS = ("hopper", "walker2d", "halfcheetah", "ant")


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--episodes", type=int, default=50)
    p.add_argument("--random", action="store_true", help="also evaluate the random ε-attack")
    args = p.parse_args()
    attacks = ("none", "random") if args.random else ("none",)
    for attack in attacks:
        print(f"\n{attack}:\n\n| victim | " + " | ".join(TASKS) + " |\n|---|" + "---|" * len(TASKS))
        for m in METHODS:
            cells = []
            for t in TASKS:
                r = evaluate(EvaluateConfig(task=t, victim=f"zoo:{m}/{t}", attacks=(attack,), episodes=args.episodes))
                s = r["results"][attack]["summary"]
                cells.append(f"{s['mean']:.0f} ± {s['std']:.0f}")
            print(f"| {m} | " + " | ".join(cells) + " |", flush=True)


if __name__ == "__main__":
    main()
