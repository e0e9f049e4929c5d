"""An adversary is evaluated against the victim it was trained against (same file contents), and every
evaluation records the victim's files with their sha256."""

import hashlib
import json
import os
import shutil
import subprocess
import sys
from pathlib import Path

RUNS = Path(__file__).parent.parent / "experiments" / "dense-zoo" / "runs"
RECORD = RUNS / "hopper-zoo-PPO-hopper-pc-2M-s0"
WITH_FILES = RUNS / "hopper-zoo-RADIAL-hopper-d-2M-s0"  # its config.json records the victim's files


def run(*args, cwd=None):
    env = {**os.environ, "COLUMNS": "200"}
    return subprocess.run([sys.executable, "-m", "imap_rl", *args], capture_output=True, text=True, cwd=cwd, env=env)


def test_a_run_replayed_against_its_victim_records_its_files(tmp_path, zoo):
    out = tmp_path / "e.json"
    p = run("evaluate", "--adversary", str(RECORD), "--episodes", "1", "--attack", "adversary", "--out", str(out))
    assert p.returncode == 0, p.stderr
    (digest,) = json.loads(out.read_text())["victim_files"].values()
    assert digest == hashlib.sha256((zoo / "mujoco_robust/PPO/model-ppo-hopper.model").read_bytes()).hexdigest()


def test_a_swapped_victim_file_is_refused_before_any_episode_and_nothing_written(tmp_path, zoo):
    copy = tmp_path / WITH_FILES.name
    shutil.copytree(WITH_FILES, copy)
    header = json.loads((copy / "config.json").read_text())
    header["files"] = {path: "0" * 64 for path in header["files"]}  # trained against other bytes than today's
    (copy / "config.json").write_text(json.dumps(header))
    out = tmp_path / "e.json"
    p = run("evaluate", "--adversary", str(copy), "--episodes", "1", "--out", str(out), cwd=tmp_path)
    lines = [ln for ln in p.stderr.splitlines() if ln.strip()]
    assert p.returncode == 2 and len(lines) == 1 and "refusing to evaluate it against another victim" in lines[0]
    assert not out.exists() and not list(copy.glob("evaluation-*.json"))


def test_evaluate_records_the_victims_files(tmp_path, zoo):
    out = tmp_path / "e.json"
    p = run("evaluate", "--victim", "zoo:SA-PPO/hopper", "--episodes", "1", "--attack", "none", "--out", str(out))
    assert p.returncode == 0, p.stderr
    files = json.loads(out.read_text())["victim_files"]
    assert list(files.values()) == [
        hashlib.sha256((zoo / "mujoco_robust/SAPPO/model-sappo-convex-hopper.model").read_bytes()).hexdigest()
    ]
