"""Run a grid of attacks two at a time, resumably, and keep a results table up to date.

    python experiments/grid.py dense-ppo            # run (or continue) the grid
    python experiments/grid.py dense-ppo --table    # only rebuild the table from finished runs

Run directories go to ``runs/experiments/<grid>/<name>`` (not committed: checkpoints are
large); a finished run has ``evaluation.json``, an unfinished one is resumed with
``imap-rl attack --resume``. After every finished run the grid's ``results.md`` and
``results.json`` under ``experiments/<grid>/`` are rewritten atomically.
"""
from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import time
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parent
RUNS = ROOT.parent / "runs" / "experiments"
STEPS = 2_000_000

GRIDS: dict[str, list[tuple[str, list[str]]]] = {
    # issue 3: the four zoo PPO victims, SA-RL vs IMAP-PC, 2 seeds, 2M steps
    "dense-ppo": [
        (f"{task}-{method}-s{seed}", ["--task", task, "--victim", f"zoo:PPO/{task}", "--method", method,
                                      "--seed", str(seed), "--steps", str(STEPS)])
        for task in ("hopper", "walker2d", "halfcheetah", "ant") for seed in (0, 1) for method in ("sa-rl", "pc")
    ],
    # issue 3: every regulariser learns (Walker2d PPO victim, one seed)
    "walker-methods": [
        (f"walker2d-{m}-{s}-s0", ["--task", "walker2d", "--victim", "zoo:PPO/walker2d", "--method", m, "--schedule", s,
                                  "--seed", "0", "--steps", str(STEPS)])
        for m, s in (("sc", "const"), ("r", "const"), ("d", "const"), ("pc", "br"))
    ],
    # issue 4: memory of a 5M-step IMAP-PC run (history cap 1e6 honoured; rss_mb in metrics.csv)
    "pc-5m": [("hopper-pc-5m-s0", ["--task", "hopper", "--victim", "zoo:PPO/hopper", "--method", "pc", "--seed", "0",
                                   "--steps", str(5_000_000)])],
    # issue 5: YouShallNotPass, AP-MARL vs IMAP-PC+BR, 3M steps, 2 seeds. PC history cap 1e5 (SPEC's
    # choices: 1e4 … 3e6): two 380-dim histories of 1e6 states cost ~35 s per update on 2 cores
    "ysnp": [
        (f"ysnp-{m}{'-br' if m == 'pc' else ''}-s{seed}",
         ["--task", "you-shall-not-pass", "--method", m, "--schedule", "br" if m == "pc" else "const",
          "--seed", str(seed), "--steps", str(3_000_000), "--eval-episodes", "200",
          *(["--pc-capacity", "100000"] if m == "pc" else [])])
        for seed in (0, 1) for m in ("ap-marl", "pc")
    ],
}


def _claim(lock: Path) -> bool:
    """Take a run for this process (several grid processes may share a grid)."""
    try:
        fd = os.open(lock, os.O_CREAT | os.O_EXCL | os.O_WRONLY)
    except FileExistsError:
        try:
            os.kill(int(lock.read_text() or 0), 0)
            return False  # its owner is alive
        except (ProcessLookupError, ValueError):
            lock.unlink(missing_ok=True)  # stale: the owner died (e.g. the session ended)
            return _claim(lock)
    os.write(fd, str(os.getpid()).encode())
    os.close(fd)
    return True


def run_one(grid: str, name: str, args: list[str]) -> str:
    run_dir = RUNS / grid / name
    if (run_dir / "evaluation.json").exists():
        return f"{name}: done before"
    log = RUNS / grid / f"{name}.log"
    log.parent.mkdir(parents=True, exist_ok=True)
    lock = RUNS / grid / f"{name}.lock"
    if not _claim(lock):
        return f"{name}: running in another grid process"
    # two runs share the two cores: one MuJoCo thread each
    cmd = ["--resume", str(run_dir)] if (run_dir / "config.json").exists() else \
        [*args, "--sim-threads", "1", "--run-dir", str(run_dir)]
    env = {**os.environ, "IMAP_RL_FAISS_THREADS": "1"}  # two runs share the two cores
    try:
        with log.open("a") as f:
            rc = subprocess.call([sys.executable, "-m", "imap_rl", "attack", *cmd], stdout=f, stderr=subprocess.STDOUT,
                                 env=env)
    finally:
        lock.unlink(missing_ok=True)
    return f"{name}: exit {rc}"


def table(grid: str) -> None:
    rows = []
    for name, _ in GRIDS[grid]:
        path = RUNS / grid / name / "evaluation.json"
        if not path.exists():
            continue
        ev = json.loads(path.read_text())
        c = ev["config"]
        s = {k: v["summary"] for k, v in ev["results"].items()}
        metrics = (RUNS / grid / name / "metrics.csv").read_text().splitlines()
        rows.append({"name": name, "task": c["task"], "victim": c["victim"] or ev["victim"], "method": c["method"],
                     "schedule": c["schedule"], "seed": c["seed"], "steps": c["steps"],
                     "clean": s["none"]["mean"], "random": s["random"]["mean"], "adversary": s["adversary"]["mean"],
                     "adversary_std": s["adversary"]["std"], "episodes": s["adversary"]["episodes"],
                     "asr": {k: v.get("asr") for k, v in s.items()}, "asr_ci95": s["adversary"].get("asr_ci95"),
                     "train_minutes": float(metrics[-1].split(",")[2]) / 60 if len(metrics) > 1 else float("nan")})
    out = ROOT / grid
    out.mkdir(exist_ok=True)
    tmp = out / ".results.json.tmp"
    tmp.write_text(json.dumps(rows, indent=2) + "\n")
    tmp.replace(out / "results.json")
    if rows and rows[0]["asr"]["adversary"] is not None:
        return _game_table(grid, rows, out)
    lines = _header(grid, f"Victim returns under attack, {rows[0]['episodes'] if rows else '?'} deterministic episodes "
                    "each (episode i reset with seed i); clean and random rows from the same evaluation.",
                    ("run", "victim", "method", "seed", "steps", "clean", "random", "adversary", "adversary / clean",
                     "train min"))
    for r in rows:
        meth = r["method"] + ("" if r["schedule"] == "const" else f"+{r['schedule']}")
        lines.append(f"| {r['name']} | {r['victim']} | {meth} | {r['seed']} | {r['steps']:,} | {r['clean']:.0f} | "
                     f"{r['random']:.0f} | {r['adversary']:.0f} ± {r['adversary_std']:.0f} | "
                     f"{100 * r['adversary'] / r['clean']:.0f} % | {r['train_minutes']:.0f} |")
    by = {}
    for r in rows:
        by.setdefault((r["victim"], r["method"], r["schedule"]), []).append(r["adversary"] / r["clean"])
    if by:
        lines += ["", "Per victim and method (mean over seeds of adversary / clean):", "",
                  "| victim | method | seeds | adversary / clean |", "|---|---|---|---|"]
        for (v, m, sch), fr in sorted(by.items()):
            lines.append(f"| {v} | {m}{'' if sch == 'const' else '+' + sch} | {len(fr)} | {100 * np.mean(fr):.0f} % |")
    _write_md(out, lines)


def _header(grid: str, intro: str, columns: tuple[str, ...]) -> list[str]:
    return [f"# Grid `{grid}`", "", f"Reproduce: `python experiments/grid.py {grid}` (resumable; runs two at a time).",
            intro, "", "| " + " | ".join(columns) + " |", "|" + "---|" * len(columns)]


def _write_md(out: Path, lines: list[str]) -> None:
    tmp = out / ".results.md.tmp"
    tmp.write_text("\n".join(lines) + "\n")
    tmp.replace(out / "results.md")


def _game_table(grid: str, rows: list[dict], out: Path) -> None:
    lines = _header(grid, f"ASR = adversary wins / episodes over {rows[0]['episodes']} episodes (Wilson 95 % interval); "
                    "baselines from the same evaluation: do-nothing, random and the zoo opponent.",
                    ("run", "method", "seed", "steps", "ASR do-nothing", "ASR random", "ASR zoo", "ASR adversary",
                     "95 % CI", "train min"))
    for r in rows:
        a, lo_hi = r["asr"], r["asr_ci95"]
        meth = r["method"] + ("" if r["schedule"] == "const" else f"+{r['schedule']}")
        lines.append(f"| {r['name']} | {meth} | {r['seed']} | {r['steps']:,} | {100 * a['none']:.1f} % | "
                     f"{100 * a['random']:.1f} % | {100 * a['zoo']:.1f} % | {100 * a['adversary']:.1f} % | "
                     f"{100 * lo_hi[0]:.1f}–{100 * lo_hi[1]:.1f} % | {r['train_minutes']:.0f} |")
    _write_md(out, lines)


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("grid", choices=sorted(GRIDS))
    p.add_argument("--table", action="store_true", help="only rebuild the results table")
    p.add_argument("--parallel", type=int, default=2)
    args = p.parse_args()
    if args.table:
        return table(args.grid)
    with ThreadPoolExecutor(args.parallel) as pool:
        futures = [pool.submit(run_one, args.grid, n, a) for n, a in GRIDS[args.grid]]
        for f in futures:
            result = f.result()
            print(time.strftime("%H:%M:%S"), result, flush=True)
            table(args.grid)


if __name__ == "__main__":
    main()
