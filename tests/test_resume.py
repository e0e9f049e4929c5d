"""Exact resume: an attack killed (SIGKILL) after a checkpoint and resumed gives the numbers of the same attack
run without interruption — every update's metrics and the final evaluation — in single-agent tasks and games
(recurrent victims included); and the numbers do not depend on how the caller set up numpy's BLAS threads."""

import csv
import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from imap_rl.algo.bonuses.coverage import PolicyCoverage

#: metrics.csv columns that measure time or memory, not the training
CLOCK = {"time_s", "fps", "t_collect", "t_bonus", "t_learn", "rss_mb"}


def _rows(run: Path) -> list[dict[str, str]]:
    with (run / "metrics.csv").open() as f:
        return [{k: v for k, v in r.items() if k not in CLOCK} for r in csv.DictReader(f)]


def _returns(run: Path) -> dict[str, list[float]]:
    return {k: v["returns"] for k, v in json.loads((run / "evaluation.json").read_text())["results"].items()}


def _attack(args: list[str]) -> subprocess.Popen:
    return subprocess.Popen(
        [sys.executable, "-m", "imap_rl", "attack", *args], stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True
    )


# a game (LSTM victim, two bodies) with -m slow; the single-agent case in the default suite
@pytest.mark.parametrize(
    "task, updates", [("hopper", 6), ("sparse-hopper", 6), pytest.param("kick-and-defend", 4, marks=pytest.mark.slow)]
)
def test_a_killed_attack_resumes_to_the_uninterrupted_numbers(tmp_path, zoo, task, updates):
    """Hopper (built-in MLP victim, direct MuJoCo stepping), SparseHopper (the zoo PPO victim; episodes end at the
    goal) and KickAndDefend (the zoo's LSTM kicker): IMAP-PC, killed while training after its second checkpoint,
    resumed; the resumed run continues the same episodes."""
    args = [
        "--task",
        task,
        "--method",
        "pc",
        "--envs",
        "8",
        "--steps-per-update",
        "1024",
        "--minibatch",
        "256",
        "--epochs",
        "2",
        "--steps",
        str(1024 * updates),
        "--eval-episodes",
        "2",
        "--checkpoint-every",
        "1",
    ]
    full, part = tmp_path / "full", tmp_path / "part"
    p = _attack([*args, "--run-dir", str(full)])
    assert p.wait(timeout=600) == 0, p.stderr.read()
    p = _attack([*args, "--run-dir", str(part)])
    info, deadline = part / "checkpoint.json", time.time() + 600
    while time.time() < deadline and not (info.exists() and json.loads(info.read_text() or "{}").get("update", 0) >= 2):
        time.sleep(0.02)
    p.send_signal(signal.SIGKILL)
    p.wait()
    assert not (part / "evaluation.json").exists()
    q = _attack(["--resume", str(part)])
    assert q.wait(timeout=600) == 0, q.stderr.read()
    assert _rows(part) == _rows(full)
    assert _returns(part) == _returns(full)


def test_the_pc_index_is_restored_as_it_was():
    """A restored IMAP-PC history with its IVF index (float32 and float16 lists) answers every later batch as
    the original does, through a retraining; a checkpoint without the index (older imap-rl) retrains it."""
    rng = np.random.default_rng(0)
    batches = [rng.normal(size=(4096, 11)).astype(np.float32) + 0.05 * i for i in range(14)]
    for lists in ("float32", "float16"):
        a = PolicyCoverage(11, capacity=30_000, exact_below=10_000, lists=lists)
        for b in batches[:8]:
            a(b)
        state = a.state_dict()
        assert a.index.backend == "ivf" and state["index"] is not None
        b = PolicyCoverage(11, capacity=30_000, exact_below=10_000, lists=lists)
        b.load_state_dict(state)
        trainings = a.index.trainings
        for x in batches[8:]:
            assert np.array_equal(a(x), b(x))
        assert a.index.trainings == b.index.trainings > trainings  # a retraining happened after the restore
        old = {k: v for k, v in state.items() if k != "index"}
        c = PolicyCoverage(11, capacity=30_000, exact_below=10_000, lists=lists)
        c.load_state_dict(old)
        assert c.index.backend == "ivf"


def test_numbers_do_not_depend_on_the_callers_blas_threads(tmp_path, zoo):
    """numpy imported before imap_rl with OPENBLAS_NUM_THREADS=2, or imap_rl first with the default: the same
    metrics (imap-rl limits BLAS to one thread at run time, imap_rl.blas). KickAndDefend: its 380-dim victim
    network is where two OpenBLAS threads changed the last bits (from the first update on)."""
    code = """
import sys
{first}
from imap_rl import AttackConfig, PPOConfig, attack
attack(AttackConfig(task="kick-and-defend", method="pc", envs=8, steps_per_update=1024, steps=2048, eval_episodes=2,
                    eval_envs=2, ppo=PPOConfig(minibatch=256, epochs=2)), run_dir=sys.argv[1])
"""
    for name, first, threads in (("numpy-first", "import numpy", "2"), ("default", "", None)):
        env = {k: v for k, v in os.environ.items() if k != "OPENBLAS_NUM_THREADS"}
        if threads:
            env["OPENBLAS_NUM_THREADS"] = threads
        r = subprocess.run(
            [sys.executable, "-c", code.format(first=first), str(tmp_path / name)],
            env=env,
            capture_output=True,
            text=True,
            timeout=600,
        )
        assert r.returncode == 0, r.stderr
    assert _rows(tmp_path / "numpy-first") == _rows(tmp_path / "default")
    assert _returns(tmp_path / "numpy-first") == _returns(tmp_path / "default")


@pytest.mark.slow
def test_twenty_kills_at_random_moments_resume_to_the_uninterrupted_run(tmp_path):
    """SIGKILL at ≥ 20 random moments of one IMAP-PC attack (during training, checkpoints and the final
    evaluation), resuming after each: metrics.csv has every update exactly once, no file is half-written, the
    final evaluation is written once, and every number equals the uninterrupted run's."""
    rng = np.random.default_rng(7)
    updates = 24
    args = [
        "--method",
        "pc",
        "--envs",
        "8",
        "--steps-per-update",
        "512",
        "--minibatch",
        "256",
        "--epochs",
        "2",
        "--steps",
        str(512 * updates),
        "--eval-episodes",
        "4",
        "--checkpoint-every",
        "1",
    ]
    full, run = tmp_path / "full", tmp_path / "run"
    p = _attack([*args, "--run-dir", str(full)])
    assert p.wait(timeout=600) == 0, p.stderr.read()

    def rows_done() -> int:
        try:
            return max(0, len((run / "metrics.csv").read_text().splitlines()) - 1)
        except OSError:
            return 0

    kills = 0
    while kills < 40 and not (run / "evaluation.json").exists():
        before = rows_done()
        p = _attack(["--resume", str(run)] if (run / "config.json").exists() else [*args, "--run-dir", str(run)])
        deadline = time.time() + 300
        # let it make progress (a new update, or the evaluation once training is done), then kill it at a random moment
        while time.time() < deadline and p.poll() is None and rows_done() <= before and not (before >= updates):
            time.sleep(0.01)
        time.sleep(rng.uniform(0.0, 0.6 if before < updates else 2.0))
        if p.poll() is not None:
            assert p.returncode == 0, p.stderr.read()
            break
        p.send_signal(signal.SIGKILL)
        p.wait()
        kills += 1
        for name in ("config.json", "checkpoint.json"):  # every JSON file is whole at every moment
            if (run / name).exists():
                json.loads((run / name).read_text())
    assert kills >= 20
    if not (run / "evaluation.json").exists():
        p = _attack(["--resume", str(run)])
        assert p.wait(timeout=600) == 0, p.stderr.read()
    written = (run / "evaluation.json").stat().st_mtime_ns
    p = _attack(["--resume", str(run)])  # a finished run: nothing trained or evaluated again
    assert p.wait(timeout=300) == 0
    assert (run / "evaluation.json").stat().st_mtime_ns == written
    assert [int(r["update"]) for r in _rows(run)] == list(range(1, updates + 1))
    assert not list(run.rglob("*.tmp")) and not list(run.rglob(".*.tmp"))
    assert _rows(run) == _rows(full)
    assert _returns(run) == _returns(full)
