"""Print the no-attack (and optionally random-attack) returns of the zoo victims as a Markdown table.

python scripts/measure_zoo.py --episodes 50 [--random] [--methods RADIAL WocaR-PPO ATLA-LSTM-SAPPO]

Each cell is ``imap-rl evaluate --task T --victim zoo:M/T --episodes N``; a victim the zoo does not have
(RADIAL and WocaR-PPO have no Ant) is shown as "—".
"""

from __future__ import annotations

import argparse

from imap_rl.evaluate import EvaluateConfig, evaluate
from imap_rl.zoo import victim_aliases

METHODS = ("PPO", "ATLA-PPO", "SA-PPO", "ATLA-LSTM-SAPPO", "RADIAL", "WocaR-PPO")
TASKS = ("hopper", "walker2d", "halfcheetah", "ant")


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--episodes", type=int, default=50)
    p.add_argument("--random", action="store_true", help="also evaluate the random ε-attack")
    p.add_argument("--methods", nargs="+", default=list(METHODS), choices=METHODS, help="victim rows (default: all)")
    args = p.parse_args()
    attacks = ("none", "random") if args.random else ("none",)
    known = victim_aliases()
    for attack in attacks:
        print(f"\n{attack}:\n\n| victim | " + " | ".join(TASKS) + " |\n|---|" + "---|" * len(TASKS))
        for m in args.methods:
            cells = []
            for t in TASKS:
                if f"{m}/{t}" not in known:
                    cells.append("—")
                    continue
                r = evaluate(EvaluateConfig(task=t, victim=f"zoo:{m}/{t}", attacks=(attack,), episodes=args.episodes))
                s = r["results"][attack]["summary"]
                cells.append(f"{s['mean']:.0f} ± {s['std']:.0f}")
            print(f"| {m} | " + " | ".join(cells) + " |", flush=True)


if __name__ == "__main__":
    main()
