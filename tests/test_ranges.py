"""Every count has an upper bound too: a mistyped exponent is one error line and exit 2 before any work, never a
traceback, a crash (``--torch-threads 0`` segfaulted torch) or a budget of centuries."""

import os
import subprocess
import sys

import pytest

BIG = str(2**70)


def run(*args, cwd):
    env = {**os.environ, "COLUMNS": "200"}
    return subprocess.run([sys.executable, "-m", "imap_rl", *args], capture_output=True, text=True, cwd=cwd, env=env)


@pytest.mark.parametrize(
    "args, message",
    [
        (["attack", "--seed", str(2**32)], "--seed must be ≤ 4.29497e+09"),
        (["attack", "--seed", BIG], "--seed must be ≤"),
        (["attack", "--torch-threads", "0"], "--torch-threads must be ≥ 1, got 0"),
        (["attack", "--torch-threads", "100000"], "--torch-threads must be ≤ 256, got 100000"),
        (["attack", "--steps", BIG], "--steps must be ≤ 1e+11"),
        (["attack", "--envs", "100000", "--steps-per-update", "100000"], "--envs must be ≤ 4096"),
        (["attack", "--eval-episodes", BIG], "--eval-episodes must be ≤ 1e+07"),
        (["evaluate", "--episodes", BIG], "--episodes must be ≤ 1e+07"),
        (["evaluate", "--seed", str(2**32)], "--seed must be ≤"),
        (["evaluate", "--sim-threads", "100000"], "--sim-threads must be ≤ 256"),
        (["train-victim", "--task", "hopper", "--name", "x", "--lr", "1e10"], "--lr must be ≤ 1, got 1e+10"),
        (["train-victim", "--task", "hopper", "--name", "x", "--steps", BIG], "--steps must be ≤ 1e+11"),
    ],
)
def test_an_absurd_count_is_one_error_line_before_any_work(tmp_path, registry, args, message):
    p = run(*args, cwd=tmp_path)
    lines = [ln for ln in p.stderr.splitlines() if ln.strip()]
    assert p.returncode == 2 and len(lines) == 1 and lines[0].startswith("error:") and message in lines[0], p.stderr
    assert not (tmp_path / "runs").exists() and not registry.exists()
