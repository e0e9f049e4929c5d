"""The CLI as a user runs it: real subprocesses, exit codes, one error line, nothing written."""
import json
import os
import subprocess
import sys
from pathlib import Path

import pytest


def run(*args, cwd=None, env=None):
    return subprocess.run([sys.executable, "-m", "imap_rl", *args], capture_output=True, text=True, cwd=cwd,
                          env={**os.environ, "COLUMNS": "200", **(env or {})}, timeout=300)


def test_evaluate_writes_json(tmp_path, zoo):
    out = tmp_path / "r.json"
    p = run("evaluate", "--task", "hopper", "--victim", "zoo:PPO/hopper", "--episodes", "3", "--out", str(out))
    assert p.returncode == 0, p.stderr
    assert "mean return" in p.stdout
    r = json.loads(out.read_text())
    assert set(r["results"]) == {"none", "random"} and len(r["results"]["none"]["returns"]) == 3
    assert r["config"]["eps"] == 0.075 and "sha256" in r["victim"]


@pytest.mark.parametrize("args, msg", [
    (["--task", "hopper", "--victim", "zoo:PPO/walker2d"], "expects 17-dim observations, but task hopper gives 11"),
    (["--victim", "atla:/no/such/file.model"], "victim file not found"),
    (["--task", "pogo"], "unknown task 'pogo'"),
    (["--eps", "0"], "--eps must be > 0"),
    (["--eps", "-0.5"], "--eps must be > 0"),
    (["--victim", "PPO/hopper"], "needs a scheme"),
])
def test_bad_input_one_error_line_nonzero_exit_nothing_written(tmp_path, args, msg, zoo):
    out = tmp_path / "r.json"
    p = run("evaluate", "--episodes", "1", "--out", str(out), *args, cwd=tmp_path)
    assert p.returncode == 2
    lines = [ln for ln in p.stderr.splitlines() if ln.strip()]
    assert len(lines) == 1 and lines[0].startswith("error:") and msg in lines[0], p.stderr
    assert not out.exists() and not (tmp_path / "runs").exists()


def test_tampered_zoo_file_cli(tmp_path, zoo):
    rel = Path("mujoco_robust/PPO/model-ppo-hopper.model")
    dst = tmp_path / "zoo" / rel
    dst.parent.mkdir(parents=True)
    data = bytearray((zoo / rel).read_bytes())
    data[-1] ^= 1
    dst.write_bytes(bytes(data))
    p = run("evaluate", "--victim", "zoo:PPO/hopper", "--episodes", "1", "--zoo-dir", str(tmp_path / "zoo"))
    assert p.returncode == 2 and "sha256 mismatch" in p.stderr
    v = run("zoo", "verify", "PPO/hopper", "--zoo-dir", str(tmp_path / "zoo"))
    assert v.returncode == 1 and "MISMATCH" in v.stdout


def test_zoo_list_and_verify(zoo):
    p = run("zoo", "list")
    assert p.returncode == 0 and "PPO/hopper" in p.stdout and "RADIAL/hopper" in p.stdout
    v = run("zoo", "verify", "--missing-ok")
    assert v.returncode == 0 and "0 mismatched" in v.stdout


def test_help_explains_options():
    p = run("evaluate", "--help")
    assert p.returncode == 0 and "--victim" in p.stdout and "normalised observation space" in p.stdout
