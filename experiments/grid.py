"""Run a grid of attacks two at a time, resumably, and keep a results table up to date.

    python experiments/grid.py dense-ppo            # run (or continue) the grid
    python experiments/grid.py dense-ppo --table    # only rebuild the table from finished runs
    python experiments/grid.py ysnp-20m --progress  # where the unfinished runs stand (progress.md)
    python experiments/grid.py ysnp-20m --curve     # games: 200-episode ASR of the snapshots every 1M steps
    python experiments/grid.py ysnp-20m --parallel 4 --lockstep 1000000  # runs ahead by > 1M steps wait
    kill <grid pid>                                 # stop: the runs end, the last checkpoints are carried

Run directories go to ``runs/experiments/<grid>/<name>`` (not committed: checkpoints are
large); a finished run has ``evaluation.json``, an unfinished one is resumed with
``imap-rl attack --resume``. After every finished run the grid's ``results.md`` and
``results.json`` under ``experiments/<grid>/`` are rewritten atomically. In a game grid every
carry also evaluates the adversary snapshots that passed a milestone (``--curve``: one row per run
and milestone in ``curve.json``, never evaluated twice; ``curve.md`` and ``curve.svg`` show them).

``--lockstep STEPS`` (see ``pacer.py``) pauses every run more than STEPS ahead of the slowest running
one until the slowest is within STEPS/2: the cores go to the runs that set the budget all runs have
passed, which is where a curve compares them. SIGTERM to the grid ends its runs (paused ones are
continued so they can end; each keeps its last checkpoint), starts no queued run and carries.

Runs that outlive a session: every ``--carry-every`` minutes (and when the grid stops) the
latest checkpoint of each unfinished run is copied, without its kNN histories, to
``experiments/<grid>/carry/<name>/`` (config.json, metrics.csv, checkpoint.pt; about 1 MB),
which is small enough to commit. A fresh checkout with no run directory restores the run
from there and resumes it. When a run finishes, its carry is replaced by its record,
``experiments/<grid>/finished/<name>/`` (config.json, metrics.csv, evaluation.json and the
trained adversary.pt; under 1 MB, no checkpoint): the training curve and the adversary stay in
git, so a fresh checkout can re-evaluate or render it (``imap-rl evaluate --adversary
experiments/<grid>/finished/<name>``). What does not carry over: the SC/PC reference histories (they
restart empty and refill from the next updates; at the ysnp cap of 10^5 states that takes
12 updates) and the environments' MuJoCo states (they restart on any resume anyway).
"""
from __future__ import annotations

import argparse
import csv
import io
import json
import os
import shutil
import signal
import subprocess
import sys
import threading
import time
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

import numpy as np
import torch

from imap_rl.io import atomic_write_bytes
from imap_rl.rundir import RunDir
from imap_rl.trainer import METRIC_FIELDS

ROOT = Path(__file__).resolve().parent
sys.path.insert(0, str(ROOT))  # svgplot and pacer, beside this script, also when the grid is imported (tests)
from pacer import Pacer, run_state  # noqa: E402

_LIVE = Pacer()
"""The runs this grid process is training now, and their lockstep (``--lockstep`` sets its lead);
after SIGTERM it starts no run."""
PACE_EVERY_S = 30.0
"""Seconds between the lockstep's looks at the runs' steps."""
RUNS = ROOT.parent / "runs" / "experiments"
STEPS = 2_000_000

#: PC history cap of every YouShallNotPass grid (SPEC's choices: 1e4 … 3e6): two 380-dim histories of
#: 1e6 states cost ~35 s per update on 2 cores.
YSNP_PC_CAPACITY = 100_000


def _ysnp(method: str, seed: int, steps: int, *extra: str) -> list[str]:
    """``imap-rl attack`` arguments of a YouShallNotPass grid run: AP-MARL (const schedule) or IMAP-PC+BR
    (history cap ``YSNP_PC_CAPACITY``), 200-episode evaluation, then ``extra``."""
    pc = ["--pc-capacity", str(YSNP_PC_CAPACITY)] if method == "pc" else []
    return ["--task", "you-shall-not-pass", "--method", method, "--schedule", "const" if method == "ap-marl" else "br",
            "--seed", str(seed), "--steps", str(steps), "--eval-episodes", "200", *extra, *pc]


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
    # issue 5: YouShallNotPass, AP-MARL vs IMAP-PC+BR, 3M steps, 2 seeds
    "ysnp": [
        (f"ysnp-{m}{'-br' if m == 'pc' else ''}-s{seed}",
         _ysnp(m, seed, 3_000_000))
        for seed in (0, 1) for m in ("ap-marl", "pc")
    ],
    # issue 5, the published budget: Gleave et al. and the IMAP authors' AP-MARL config train the
    # YouShallNotPass adversary for 20M steps (~11 h per run here with two runs on two cores;
    # unfinished runs are carried across sessions). Start it after `ysnp`. IMAP-PC+BR's J_k is the
    # adversary's win rate (a game is a success task); the brstep runs fed BR the per-step mean
    # reward (sessions 7-10) and are stopped (STOPPED), their curve kept beside the others.
    "ysnp-20m": [
        (f"ysnp20m-{m}{'' if m == 'ap-marl' else '-' + br}-s{seed}",
         _ysnp(m, seed, 20_000_000,
               *([] if m == "ap-marl" else ["--br-objective", objective])))
        for m, br, objective in (("ap-marl", "", ""), ("pc", "brstep", "per-step"), ("pc", "br", "success"))
        for seed in (0, 1)
    ],
    # issue 5 with the PPO settings the paper's game results were trained with: the IMAP authors'
    # APRLCollectorConf (c=aprl) and Gleave et al.'s PAPER_HYPERPARAMS both use 8 environments,
    # 16384 steps per update, 4 minibatches (4096) and 4 epochs (16 gradient steps per 16384 samples;
    # SPEC's single-agent defaults take 80). Everything else as in ysnp-20m (win-rate BR, PC cap 1e5).
    # Snapshots every 5 updates (81,920 steps), so each 1M milestone is read within 82k steps of it.
    "ysnp-aprl": [
        (f"ysnpaprl-{m}{'' if m == 'ap-marl' else '-br'}-s{seed}",
         _ysnp(m, seed, 20_000_000, "--envs", "8", "--steps-per-update", "16384", "--minibatch", "4096",
               "--epochs", "4", "--snapshot-every", "5",
               *([] if m == "ap-marl" else ["--br-objective", "success"])))
        for m in ("ap-marl", "pc") for seed in (0, 1)
    ],
}


STOPPED: dict[str, str] = {
    "ysnp20m-pc-brstep-s0": "stopped in session 11: BR's J was the per-step mean reward",
    "ysnp20m-pc-brstep-s1": "stopped in session 11: BR's J was the per-step mean reward",
}
"""Runs that stay in their grid's tables, curve and progress but are not trained any further (the reason)."""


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


CARRY_FILES = ("config.json", "metrics.csv")
FINISHED_FILES = ("config.json", "metrics.csv", "evaluation.json", "adversary.pt")
"""A finished run's committed record: enough to re-evaluate, render and plot it, without the checkpoint."""


def _carry_dir(grid: str, name: str) -> Path:
    return ROOT / grid / "carry" / name


def save_carry(grid: str, name: str) -> bool:
    """Copy the latest checkpoint of an unfinished run, without kNN histories, to the committed carry folder."""
    run_dir, carry = RUNS / grid / name, _carry_dir(grid, name)
    ckpt = run_dir / "checkpoint.pt"
    if (run_dir / "evaluation.json").exists() or not ckpt.exists():
        return False
    if (carry / "checkpoint.pt").exists() and (carry / "checkpoint.pt").stat().st_mtime >= ckpt.stat().st_mtime:
        return False  # nothing newer
    d = torch.load(ckpt, map_location="cpu", weights_only=True)
    state = d["state"]
    for key, part in state.get("bonus", {}).items():
        if key.startswith("coverage.") and "data" in part:  # the FIFO history: restart it empty
            part["data"] = part["data"][:0].clone()
    update = int(state["update"])
    staging = _staging(carry)
    for f in CARRY_FILES:
        if (run_dir / f).exists():
            shutil.copy2(run_dir / f, staging / f)
    RunDir(staging).truncate_metrics(update, METRIC_FIELDS)  # rows the checkpoint covers
    buf = io.BytesIO()
    torch.save(d, buf)
    atomic_write_bytes(staging / "checkpoint.pt", buf.getvalue())
    _swap_in(staging, carry)
    return True


def _staging(dest: Path) -> Path:
    """An empty folder beside ``dest`` to fill before ``_swap_in`` replaces ``dest`` with it."""
    staging = dest.with_name(f".{dest.name}.staging")
    shutil.rmtree(staging, ignore_errors=True)
    staging.mkdir(parents=True)
    return staging


def _swap_in(staging: Path, dest: Path) -> None:
    """Replace folder ``dest`` by the filled ``staging``: a reader sees the old folder or the new one, never a mix."""
    old = dest.with_name(f".{dest.name}.old")
    shutil.rmtree(old, ignore_errors=True)
    if dest.exists():
        dest.rename(old)
    staging.rename(dest)
    shutil.rmtree(old, ignore_errors=True)


def _finished_dir(grid: str, name: str) -> Path:
    return ROOT / grid / "finished" / name


def save_finished(grid: str, name: str) -> bool:
    """Copy a finished run's record (FINISHED_FILES) to the committed ``finished`` folder, atomically."""
    run_dir, rec = RUNS / grid / name, _finished_dir(grid, name)
    ev = run_dir / "evaluation.json"
    if not ev.exists() or not all((run_dir / f).exists() for f in FINISHED_FILES):
        return False
    if (rec / "evaluation.json").exists() and (rec / "evaluation.json").stat().st_mtime >= ev.stat().st_mtime:
        return False  # nothing newer
    staging = _staging(rec)
    for f in FINISHED_FILES:
        shutil.copy2(run_dir / f, staging / f)
    _swap_in(staging, rec)
    return True


def _first_holding(file: str, *dirs: Path) -> Path | None:
    return next((d for d in dirs if (d / file).exists()), None)


def _evaluation_source(grid: str, name: str) -> Path | None:
    """The folder holding a finished run's evaluation.json: its run directory here, else its committed record."""
    return _first_holding("evaluation.json", RUNS / grid / name, _finished_dir(grid, name))


def restore_carry(grid: str, name: str) -> bool:
    """A run with no run directory here but a carried checkpoint: rebuild the run directory from it."""
    run_dir, carry = RUNS / grid / name, _carry_dir(grid, name)
    if (run_dir / "config.json").exists() or not (carry / "checkpoint.pt").exists():
        return False
    run_dir.mkdir(parents=True, exist_ok=True)
    for f in (*CARRY_FILES, "checkpoint.pt"):
        if (carry / f).exists():
            shutil.copy2(carry / f, run_dir / f)
    return True


def _is_game(grid: str) -> bool:
    from imap_rl.tasks import resolve_task

    return all(resolve_task(a[a.index("--task") + 1]).is_game for _, a in GRIDS[grid])


def _carry_loop(grid: str, every_s: float, stop: threading.Event) -> None:
    game = _is_game(grid)
    while not stop.wait(every_s):
        carry_all(grid)
        if game:
            try:
                curve(grid, quiet=True)
            except Exception as exc:  # noqa: BLE001 — a report must never stop the runs
                print(time.strftime("%H:%M:%S"), f"curve not written ({exc})", flush=True)


def carry_all(grid: str) -> None:
    for name, _ in GRIDS[grid]:
        try:
            if save_carry(grid, name):
                print(time.strftime("%H:%M:%S"), f"{name}: carried", flush=True)
        except Exception as exc:  # a checkpoint being replaced at that instant: try again next round
            print(time.strftime("%H:%M:%S"), f"{name}: carry failed ({exc})", flush=True)
        if (RUNS / grid / name / "evaluation.json").exists():
            try:
                if save_finished(grid, name):
                    print(time.strftime("%H:%M:%S"), f"{name}: finished; record in {_finished_dir(grid, name)}",
                          flush=True)
            except OSError as exc:
                print(time.strftime("%H:%M:%S"), f"{name}: record not written ({exc})", flush=True)
                continue  # keep the carry until the record is written
            shutil.rmtree(_carry_dir(grid, name), ignore_errors=True)  # finished: its record replaces it
    try:
        progress(grid, quiet=True)
    except Exception as exc:  # noqa: BLE001 — a report must never stop the runs
        print(time.strftime("%H:%M:%S"), f"progress.md not written ({exc})", flush=True)


def _committed_rows(grid: str) -> dict[str, dict]:
    """The rows of the committed results table (finished runs, also in a checkout without run directories)."""
    path = ROOT / grid / "results.json"
    return {r["name"]: r for r in json.loads(path.read_text())} if path.exists() else {}


def run_one(grid: str, name: str, args: list[str]) -> str:
    run_dir = RUNS / grid / name
    if name in STOPPED:
        return f"{name}: not trained ({STOPPED[name]})"
    done = _evaluation_source(grid, name)
    if done is not None:
        return f"{name}: done before" + ("" if done == run_dir else f" (record in experiments/{grid}/finished/{name})")
    if name in _committed_rows(grid):
        return f"{name}: done before (row in experiments/{grid}/results.json; its run directory is elsewhere)"
    if restore_carry(grid, name):
        print(time.strftime("%H:%M:%S"), f"{name}: restored from {_carry_dir(grid, name)}", flush=True)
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
            proc = _LIVE.start(name, run_dir, lambda: subprocess.Popen(
                [sys.executable, "-m", "imap_rl", "attack", *cmd], stdout=f, stderr=subprocess.STDOUT, env=env))
            if proc is None:
                return f"{name}: not started (the grid is stopping)"
            try:
                rc = proc.wait()
            finally:
                _LIVE.remove(name)
    finally:
        lock.unlink(missing_ok=True)
    return f"{name}: exit {rc}"


def _pace_loop(pacer: Pacer, every_s: float, stop: threading.Event) -> None:
    while not stop.wait(every_s):
        for line in pacer.tick():
            print(time.strftime("%H:%M:%S"), line, flush=True)


def table(grid: str) -> None:
    rows = []
    committed = _committed_rows(grid)
    for name, _ in GRIDS[grid]:
        src = _evaluation_source(grid, name)
        if src is None:
            if name in committed:  # finished in an earlier checkout, before records were kept: keep its row
                rows.append(committed[name])
            continue
        ev = json.loads((src / "evaluation.json").read_text())
        c = ev["config"]
        s = {k: v["summary"] for k, v in ev["results"].items()}
        metrics = (src / "metrics.csv").read_text().splitlines()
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


def _steps_asked(args: list[str]) -> int:
    return int(args[args.index("--steps") + 1])


def _metrics_source(grid: str, name: str) -> Path:
    """Where a run's metrics.csv is read: its run directory here, else its committed record or carry."""
    return _first_holding("metrics.csv", RUNS / grid / name, _finished_dir(grid, name)) or _carry_dir(grid, name)


def _episode_mean(rows: list[dict], key: str) -> float:
    """Mean of ``key`` per episode: each update weighted by the episodes that ended in it."""
    w = np.array([float(r["episodes"]) for r in rows])
    v = np.array([float(r[key]) for r in rows])
    ok = (w > 0) & np.isfinite(v)
    return float((v[ok] * w[ok]).sum() / w[ok].sum()) if ok.any() else float("nan")


def _per_million(rows: list[dict], key: str) -> list[tuple[int, float]]:
    """(million-step bin, episode mean of ``key`` in it) for every bin holding updates."""
    bins: dict[int, list[dict]] = {}
    for r in rows:
        bins.setdefault(int(float(r["step"]) - 1) // 1_000_000, []).append(r)
    return [(b, _episode_mean(v, key)) for b, v in sorted(bins.items())]


def progress(grid: str, window: int = 40, quiet: bool = False) -> None:
    """Print and write ``experiments/<grid>/progress.md``: each run's steps, its training-batch
    success rate (games) or victim return per million steps, and the hours left at its recent
    rate; read from the run directory, else from the committed carry."""
    lines = [f"# Grid `{grid}`: progress", "",
             f"Rebuild: `python experiments/grid.py {grid} --progress`. Training-batch figures (the episodes that ended "
             "in each update's collection, stochastic adversary), not the final 200-episode evaluation.", "",
             "| run | state | steps | last update | recent | per million steps | τ now | hours left at the recent median rate |",
             "|---|---|---|---|---|---|---|---|"]
    committed = _committed_rows(grid)
    for name, args in GRIDS[grid]:
        run_dir, src = RUNS / grid / name, _metrics_source(grid, name)
        total = _steps_asked(args)
        if _evaluation_source(grid, name) is not None or name in committed:
            lines.append(f"| {name} | finished | {total:,} | | | | | |")
            continue
        if not (src / "metrics.csv").exists():
            lines.append(f"| {name} | not started | 0 / {total:,} | | | | | |")
            continue
        rows = [r for r in csv.DictReader(io.StringIO((src / "metrics.csv").read_text()))]
        if not rows:
            lines.append(f"| {name} | started | 0 / {total:,} | | | | | |")
            continue
        f = lambda r, k: float(r[k])  # noqa: E731
        game = not np.isnan(f(rows[-1], "asr"))
        key = "asr" if game else "victim_return"
        fmt = (lambda x: f"{100 * x:.1f} %") if game else (lambda x: f"{x:.0f}")  # noqa: E731
        recent = rows[-window:]
        curve = " · ".join(fmt(v) for _, v in _per_million(rows, key))
        rate = float(np.median([f(r, "fps") for r in recent]))  # the median: robust to the odd paused update
        step = int(f(rows[-1], "step"))
        left = (total - step) / rate / 3600 if rate > 0 else float("nan")
        state = STOPPED.get(name) or ("carried" if src != run_dir else
                                      {"paused": "paused", "running": "running here"}.get(run_state(run_dir),
                                                                                         "stopped here"))
        lines.append(f"| {name} | {state} | {step:,} / {total:,} | "
                     f"{rows[-1]['update']} | {fmt(_episode_mean(recent, key))} (last {len(recent)} updates) | {curve} | "
                     f"{float(rows[-1]['tau']):.3g} | {left:.1f} ({rate:.0f} steps/s) |")
    out = ROOT / grid
    out.mkdir(exist_ok=True)
    text = "\n".join(lines) + "\n"
    tmp = out / ".progress.md.tmp"
    tmp.write_text(text)
    tmp.replace(out / "progress.md")
    if not quiet:
        print(text, end="")


MILESTONE = 1_000_000
"""Steps between the learning-curve evaluations of ``--curve``."""


def _snapshots(run_dir: Path) -> list[tuple[int, Path]]:
    return sorted((int(p.stem.rsplit("-", 1)[1]), p) for p in (run_dir / "snapshots").glob("adversary-*.pt"))


def _asr_row(name: str, args: list[str], milestone: int, step: int, summary: dict) -> dict:
    return {"name": name, "method": args[args.index("--method") + 1], "milestone": milestone, "step": step,
            "episodes": summary["episodes"], "asr": summary["asr"], "asr_ci95": summary["asr_ci95"]}


def curve(grid: str, every: int = MILESTONE, episodes: int = 200, quiet: bool = False) -> None:
    """The ASR learning curve of a game grid: every ``every`` steps, the first adversary snapshot at
    or after the milestone is evaluated over ``episodes`` deterministic episodes (the seeds and
    batch of the final evaluation: episode i reset with seed i), the finished run's own evaluation
    gives the last point. With the const and BR schedules nothing in training depends on the total
    budget, so a snapshot's row is what a run with that budget would have reported. Rows accumulate in ``experiments/<grid>/curve.json`` (a row is never evaluated twice, so
    the work survives checkouts); ``curve.md`` and ``curve.svg`` are rebuilt from them, with the
    training-batch ASR per million steps beside them."""
    out = ROOT / grid
    out.mkdir(parents=True, exist_ok=True)
    path = out / "curve.json"
    rows: list[dict] = json.loads(path.read_text()) if path.exists() else []
    have = {(r["name"], r["milestone"]) for r in rows}
    for name, args in GRIDS[grid]:
        run_dir, total = RUNS / grid / name, _steps_asked(args)
        src = _evaluation_source(grid, name)
        if src is not None and (name, total) not in have:
            final = json.loads((src / "evaluation.json").read_text())
            rows.append(_asr_row(name, args, total, total, final["results"]["adversary"]["summary"]))
        snaps = _snapshots(run_dir)
        for m in range(every, total, every):
            snap = next(((st, f) for st, f in snaps if m <= st < m + every), None)
            if (name, m) in have or snap is None:
                continue
            ev = RUNS / grid / "curve" / f"{name}-{snap[0]:09d}.json"
            if not ev.exists():
                if not quiet:
                    print(time.strftime("%H:%M:%S"), f"{name}: evaluating the {snap[0]:,}-step snapshot", flush=True)
                env = {**os.environ, "OMP_NUM_THREADS": "1", "IMAP_RL_FAISS_THREADS": "1"}  # beside the runs
                # the final evaluation's batch of environments too: batched forward passes can round differently
                n_envs = json.loads((run_dir / "config.json").read_text())["config"]["eval_envs"]
                rc = subprocess.call([sys.executable, "-m", "imap_rl", "evaluate", "--adversary", str(snap[1]),
                                      "--attack", "adversary", "--episodes", str(episodes), "--envs", str(n_envs),
                                      "--out", str(ev)],
                                     stdout=subprocess.DEVNULL, stderr=subprocess.STDOUT, env=env)
                if rc != 0:
                    print(time.strftime("%H:%M:%S"), f"{name}: evaluation of {snap[1]} failed (exit {rc})", flush=True)
                    continue
            rows.append(_asr_row(name, args, m, snap[0], json.loads(ev.read_text())["results"]["adversary"]["summary"]))
            have.add((name, m))
            _write_curve(grid, rows)
    _write_curve(grid, rows)
    if not quiet:
        print((out / "curve.md").read_text(), end="")


def _batch_asr(grid: str, name: str) -> list[tuple[int, float]]:
    """Training-batch ASR per million steps (episode-weighted; x at the bin's middle)."""
    src = _metrics_source(grid, name)
    if not (src / "metrics.csv").exists():
        return []
    rows = list(csv.DictReader(io.StringIO((src / "metrics.csv").read_text())))
    return [(1_000_000 * b + 500_000, v) for b, v in _per_million(rows, "asr") if np.isfinite(v)]


def _method_seed(name: str) -> tuple[str, str]:
    """A run's method and seed, from its name's ``-s<seed>`` end (``ysnp20m-pc-br-s1`` → ``ysnp20m-pc-br``, ``1``)."""
    parts = name.rsplit("-s", 1)
    return parts[0], parts[-1]


def _methods(grid: str) -> dict[str, list[str]]:
    """The grid's methods, in its order, each with its runs (one per seed)."""
    out: dict[str, list[str]] = {}
    for n, _ in GRIDS[grid]:
        out.setdefault(_method_seed(n)[0], []).append(n)
    return out


def _style(grid: str, name: str) -> tuple[int, str]:
    """A run's colour (one per method) and marker (one per seed) in plots."""
    from svgplot import MARKERS

    method, seed = _method_seed(name)
    seeds = list(dict.fromkeys(_method_seed(n)[1] for n, _ in GRIDS[grid]))
    return list(_methods(grid)).index(method), MARKERS[seeds.index(seed) % len(MARKERS)]


def _write_curve(grid: str, rows: list[dict]) -> None:
    from svgplot import Series, line_plot

    out = ROOT / grid
    rows = sorted(rows, key=lambda r: ([n for n, _ in GRIDS[grid]].index(r["name"]), r["milestone"]))
    tmp = out / ".curve.json.tmp"
    tmp.write_text(json.dumps(rows, indent=2) + "\n")
    tmp.replace(out / "curve.json")
    names = [n for n, _ in GRIDS[grid] if any(r["name"] == n for r in rows)]
    cell = {(r["name"], r["milestone"]): r for r in rows}
    seeded = {k: v for k, v in _methods(grid).items() if len(v) > 1}  # methods run with several seeds: a mean each
    lines = [f"# Grid `{grid}`: ASR learning curve", "",
             f"Rebuild: `python experiments/grid.py {grid} --curve`. Each cell: the adversary snapshot first saved at or "
             f"after the milestone (its step in brackets), {rows[0]['episodes'] if rows else 200} deterministic episodes "
             "(episode i reset with seed i, as in the final evaluation), ASR with its Wilson 95 % interval. The last "
             "milestone is the finished run's own evaluation. Plot: `curve.svg` (dashed: training-batch ASR per "
             "million steps, stochastic adversary). A method's mean column averages its seeds' ASR where every seed "
             "has the milestone.", "",
             "| milestone | " + " | ".join(names + [f"{k} mean" for k in seeded]) + " |",
             "|---|" + "---|" * (len(names) + len(seeded))]
    for m in sorted({r["milestone"] for r in rows}):
        cells = []
        for n in names:
            r = cell.get((n, m))
            cells.append(f"{100 * r['asr']:.1f} % ({100 * r['asr_ci95'][0]:.0f}–{100 * r['asr_ci95'][1]:.0f}) "
                         f"[{r['step'] / 1e6:.2f}M]" if r else "")
        for runs in seeded.values():
            got = [cell[n, m]["asr"] for n in runs if (n, m) in cell]
            cells.append(f"{100 * np.mean(got):.1f} %" if len(got) == len(runs) else "")
        lines.append(f"| {m / 1e6:g}M | " + " | ".join(cells) + " |")
    (out / ".curve.md.tmp").write_text("\n".join(lines) + "\n")
    (out / ".curve.md.tmp").replace(out / "curve.md")
    series = []
    for n, _ in GRIDS[grid]:  # every run with evaluations or training batches: a colour per method, a marker per seed
        colour, marker = _style(grid, n)
        mine = [r for r in rows if r["name"] == n]
        if mine:
            series.append(Series(f"{n.split('-', 1)[1]} (eval)", [r["step"] for r in mine], [r["asr"] for r in mine],
                                 [r["asr_ci95"][0] for r in mine], [r["asr_ci95"][1] for r in mine], colour=colour,
                                 marker=marker))
        batch = _batch_asr(grid, n)
        if batch:
            series.append(Series(f"{n.split('-', 1)[1]} (batch)", [x for x, _ in batch], [y for _, y in batch],
                                 dashed=True, colour=colour, marker=marker))
    svg = line_plot(series, title=f"{grid}: attack success rate", xlabel="adversary steps", ylabel="ASR",
                    xmax=max(_steps_asked(a) for _, a in GRIDS[grid]), hlines=((0.43, "43 %: the bar to pass"),))
    (out / ".curve.svg.tmp").write_text(svg)
    (out / ".curve.svg.tmp").replace(out / "curve.svg")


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
    p.add_argument("--parallel", type=int, default=2, metavar="N", help="runs trained at once (default 2)")
    p.add_argument("--carry-every", type=float, default=10.0, metavar="MIN",
                   help="minutes between copies of unfinished runs' checkpoints to experiments/<grid>/carry/")
    p.add_argument("--carry", action="store_true", help="only copy the unfinished runs' checkpoints once, then exit")
    p.add_argument("--progress", action="store_true",
                   help="only print and write experiments/<grid>/progress.md (steps, training-batch ASR, hours left)")
    p.add_argument("--curve", action="store_true",
                   help="only evaluate the adversary snapshots at every --every steps (200 episodes each) and write "
                        "experiments/<grid>/curve.{json,md,svg}; a grid run does this on every carry")
    p.add_argument("--every", type=int, default=MILESTONE, metavar="STEPS", help="steps between --curve milestones")
    p.add_argument("--lockstep", type=int, default=0, metavar="STEPS",
                   help="pause (SIGSTOP) every run more than STEPS env steps ahead of the slowest running one until "
                        "the slowest is within STEPS/2, so the cores go to the runs that set the budget all runs "
                        "have passed (the curve's equal-budget comparison); 0: off")
    args = p.parse_args()
    if args.every < 1:
        p.error("--every must be ≥ 1")
    if args.parallel < 1:
        p.error("--parallel must be ≥ 1")
    if args.lockstep < 0:
        p.error("--lockstep must be ≥ 0 (0: off)")
    if args.curve:
        if not _is_game(args.grid):
            p.error(f"--curve needs a game grid (ASR); {args.grid} is not one")
        return curve(args.grid, args.every)
    if args.table:
        return table(args.grid)
    if args.progress:
        return progress(args.grid)
    if args.carry:
        return carry_all(args.grid)
    stop = threading.Event()
    threading.Thread(target=_carry_loop, args=(args.grid, 60 * args.carry_every, stop), daemon=True).start()
    if args.lockstep:
        _LIVE.lead = args.lockstep
        threading.Thread(target=_pace_loop, args=(_LIVE, PACE_EVERY_S, stop), daemon=True).start()
    signal.signal(signal.SIGTERM, _on_sigterm)
    pool = ThreadPoolExecutor(args.parallel)
    try:
        futures = [pool.submit(run_one, args.grid, n, a) for n, a in GRIDS[args.grid]]
        for f in futures:
            result = f.result()
            print(time.strftime("%H:%M:%S"), result, flush=True)
            table(args.grid)
    finally:
        stop.set()
        pool.shutdown(wait=True, cancel_futures=True)  # a SIGTERM: the runs end first (their last checkpoint stays)
        carry_all(args.grid)


def _on_sigterm(signum, frame) -> None:
    """Stop the grid: end its runs (each keeps its last checkpoint; paused ones are continued so they can
    end), start no queued one, carry, exit 143."""
    ended = _LIVE.terminate()  # also when only the grid's own pid got the signal
    print(time.strftime("%H:%M:%S"), f"SIGTERM: ending {', '.join(ended) or 'no run'}, then carrying", flush=True)
    raise SystemExit(128 + signum)


if __name__ == "__main__":
    main()
