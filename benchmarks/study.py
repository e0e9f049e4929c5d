"""A study's wall time on Ray against running its cells one after another, on this machine.

    python benchmarks/study.py [--spec experiments/smoke.toml] [--out docs/measurements/study-throughput.json]

Runs the spec three ways in fresh folders — every cell in turn in this process (the library call, as a
user's loop would), the embedded Ray backend, the local process pool — and prints the wall times and
the ratios (sequential / backend). Same cells, same seeds: the three give the same numbers (checked).
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import shutil
import tempfile
import time
from pathlib import Path

from imap_rl.attack import attack
from imap_rl.evaluate import versions
from imap_rl.studies.spec import StudySpec
from imap_rl.studies.study import run_study


def _adversary_returns(study: Path) -> dict[str, list[float]]:
    return {
        d.name: json.loads((d / "evaluation.json").read_text())["results"]["adversary"]["returns"]
        for d in sorted((study / "runs").iterdir())
    }


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--spec", default="experiments/smoke.toml")
    ap.add_argument("--out", default=None, help="write the figures as JSON here")
    ap.add_argument("--cpus-per-cell", type=float, default=1.0)
    ap.add_argument("--backends", default="ray,local", help="comma-separated: ray, local")
    args = ap.parse_args()
    spec = StudySpec.from_toml(args.spec)
    cells = spec.cells()
    root = Path(tempfile.mkdtemp(prefix="imap-rl-study-bench-"))
    try:
        t0 = time.perf_counter()
        for c in cells:
            attack(c.config, run_dir=root / "sequential" / "runs" / c.name)
        sequential = time.perf_counter() - t0
        times = {"sequential": sequential}
        backends = [b for b in args.backends.split(",") if b]
        for backend in backends:
            t0 = time.perf_counter()
            run_study(spec, root / backend, backend=backend, cpus_per_cell=args.cpus_per_cell)
            times[backend] = time.perf_counter() - t0
        same = {b: _adversary_returns(root / b) == _adversary_returns(root / "sequential") for b in backends}
    finally:
        shutil.rmtree(root, ignore_errors=True)
    out = {
        "spec": args.spec,
        "cells": len(cells),
        "cpus": os.cpu_count(),
        "cpu": platform.processor() or platform.machine(),
        "cpus_per_cell": args.cpus_per_cell,
        "seconds": times,
        "speedup_vs_sequential": {b: times["sequential"] / times[b] for b in backends},
        "same_results_as_sequential": same,
        "versions": versions(),
    }
    for name, t in times.items():
        print(
            f"{name:>10}: {t:7.1f} s"
            + ("" if name == "sequential" else f"  ({times['sequential'] / t:.2f}× sequential)")
        )
    print("same adversary returns as sequential:", same)
    if args.out:
        Path(args.out).write_text(json.dumps(out, indent=2) + "\n")
        print("wrote", args.out)


if __name__ == "__main__":
    main()
