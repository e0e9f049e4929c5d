"""Print the no-attack (and optionally random-attack) returns of the zoo victims as a Markdown table.

python scripts/measure_zoo.py --episodes 50 [--random] [--methods RADIAL WocaR-PPO ATLA-LSTM-SAPPO]
python scripts/measure_zoo.py --episodes 100 --released    # each victim that has one: under its released attacker

Each cell is ``imap-rl evaluate --task T --victim zoo:M/T --episodes N``; a victim the zoo does not have
(RADIAL and WocaR-PPO have no Ant) is shown as "—".
"""

from __future__ import annotations

import argparse

from imap_rl.envs.zoo import attacker_aliases, victim_aliases
from imap_rl.evaluate import EvaluateConfig, evaluate

METHODS = ("PPO", "ATLA-PPO", "SA-PPO", "ATLA-LSTM-SAPPO", "RADIAL", "WocaR-PPO")
TASKS = ("hopper", "walker2d", "halfcheetah", "ant")


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--episodes", type=int, default=50)
    p.add_argument("--random", action="store_true", help="also evaluate the random ε-attack")
    p.add_argument("--methods", nargs="+", default=list(METHODS), choices=METHODS, help="victim rows (default: all)")
    p.add_argument("--released", action="store_true", help="one row per victim: clean, random, released attacker")
    args = p.parse_args()
    if args.released:
        return released_rows(args.methods, args.episodes)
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


def released_rows(methods: list[str], episodes: int) -> None:
    """``imap-rl evaluate --adversary released:M/T --episodes N`` for every victim with a released attacker."""
    print("| victim | clean | random | released attacker | fraction of clean |\n|---|---|---|---|---|")
    known = attacker_aliases()
    for m in methods:
        for t in TASKS:
            if f"{m}/{t}" not in known:
                continue
            cfg = EvaluateConfig(
                task=t,
                victim=f"zoo:{m}/{t}",
                adversary=f"released:{m}/{t}",
                attacks=("none", "random", "adversary"),
                episodes=episodes,
            )
            s = {a: r["summary"] for a, r in evaluate(cfg)["results"].items()}
            cells = [f"{s[a]['mean']:.0f} ± {s[a]['std']:.0f}" for a in ("none", "random", "adversary")]
            frac = s["adversary"]["mean"] / s["none"]["mean"]
            print(f"| {m}/{t} | " + " | ".join(cells) + f" | {frac:.2f} |", flush=True)


if __name__ == "__main__":
    main()
