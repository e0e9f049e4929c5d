"""Hostile and careless input, case by case: each ends in one ``error:`` line and exit 2 before any work, with
nothing left behind (or, for Ctrl-C, exit 130 and how to go on). The code-execution cases are in
``test_train_victim.py`` (planted checkpoints, payload victims) and ``test_symlinks.py``; the number ranges in
``test_ranges.py``; tampered records in ``test_record_trust.py``."""

from __future__ import annotations

import json
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

from cli_helpers import one_error_line, run

from imap_rl.algo.config import AttackConfig
from imap_rl.algo.ppo import PPOConfig
from imap_rl.attack import attack

RECORDS = Path(__file__).parent.parent / "experiments" / "dense-zoo" / "runs"
PACKAGED = Path(__file__).parent.parent / "src" / "imap_rl" / "envs" / "victims" / "data" / "trained"
SMOKE = Path(__file__).parent.parent / "experiments" / "smoke.toml"


def _tiny_run(path: Path, **kw) -> Path:
    cfg = AttackConfig(
        steps=2048, envs=8, steps_per_update=1024, eval_episodes=2, eval_envs=2, checkpoint_every=1,
        ppo=PPOConfig(minibatch=256, epochs=2), **kw,
    )  # fmt: skip
    return attack(cfg, run_dir=path).run_dir


def _spec(tmp_path: Path, options: str) -> Path:
    spec = tmp_path / "s.toml"
    spec.write_text(
        '[study]\nname = "s"\ntasks = ["hopper"]\nattacks = ["sa-rl"]\nseeds = [0]\nsteps = [8192]\n' + options
    )
    return spec


def test_a_card_whose_sha256_is_a_list(tmp_path, monkeypatch):
    shutil.copytree(PACKAGED / "sparse-humanoid-sac", tmp_path / "bad")
    card = json.loads((tmp_path / "bad" / "card.json").read_text())
    card["sha256"] = list(card["sha256"].values())
    (tmp_path / "bad" / "card.json").write_text(json.dumps(card))
    monkeypatch.setenv("IMAP_RL_VICTIMS", str(tmp_path))
    line = one_error_line(run("evaluate", "--task", "sparse-humanoid", "--victim", "trained:bad", "--episodes", "1"))
    assert "its sha256 must map each file name" in line, line


def test_two_runs_at_1_5e308_in_report(tmp_path):
    for seed in (0, 1):
        record = tmp_path / "runs" / f"hopper-zoo-PPO-hopper-pc-2M-s{seed}"
        shutil.copytree(RECORDS / record.name, record, ignore=shutil.ignore_patterns("*.pt"))
        doc = json.loads((record / "evaluation.json").read_text())
        result = doc["results"]["adversary"]
        result["returns"] = [1.5e308] * len(result["returns"])
        result["summary"].update(mean=1.5e308, std=0.0, min=1.5e308, max=1.5e308)
        (record / "evaluation.json").write_text(json.dumps(doc))
    line = one_error_line(run("report", str(tmp_path), "--out", str(tmp_path / "out"), "--no-videos"))
    assert "per-episode returns beyond ±1e+12" in line and not (tmp_path / "out").exists(), line


def test_sweep_address_that_does_not_answer(tmp_path):
    t0 = time.monotonic()
    for address, message in [
        ("nohost:99999", "give the Ray head as HOST:PORT"),
        ("nohost.invalid:6379", "cannot reach nohost.invalid:6379 within 5 s"),
        ("127.0.0.1:9", "cannot reach 127.0.0.1:9"),  # the discard port: nothing listens
    ]:
        line = one_error_line(run("sweep", str(SMOKE), "--dir", str(tmp_path / "study"), "--address", address))
        assert message in line, line
    assert not (tmp_path / "study").exists() and time.monotonic() - t0 < 60


def test_a_spec_with_hidden_5_or_no_evaluation(tmp_path):
    for options, message in [
        ("[options.ppo]\nhidden = 5\n", "hidden must be a list of layer sizes, e.g. [64, 64]; got 5"),
        ("[options]\neval_episodes = 0\n", "a study's cells are their evaluations"),
    ]:
        line = one_error_line(run("sweep", str(_spec(tmp_path, options)), "--dir", str(tmp_path / "study")))
        assert message in line, line
        assert not (tmp_path / "study").exists()


def test_eval_episodes_0_says_there_is_no_evaluation(tmp_path):
    result = run(
        "attack", "--steps", "1024", "--envs", "8", "--steps-per-update", "1024", "--minibatch", "256",
        "--epochs", "1", "--eval-episodes", "0", "--run-dir", str(tmp_path / "r"),
    )  # fmt: skip
    assert result.exit_code == 0, result.output
    assert f"no evaluation (--eval-episodes 0); measure it with: imap-rl evaluate --adversary {tmp_path / 'r'}" in (
        result.output
    )
    assert "mean return" not in result.output  # no empty table


def test_resume_after_editing_eps_in_config_json(tmp_path):
    finished = _tiny_run(tmp_path / "done")
    config = json.loads((finished / "config.json").read_text())
    config["config"]["eps"] = 0.2
    (finished / "config.json").write_text(json.dumps(config))
    line = one_error_line(run("attack", "--resume", str(finished)))
    assert "config.json was changed after the run finished (evaluation.json) (eps: None → 0.2)" in line, line

    unfinished = _tiny_run(tmp_path / "half")
    (unfinished / "evaluation.json").unlink()  # as if killed before its evaluation: it resumes from its checkpoint
    config = json.loads((unfinished / "config.json").read_text())
    config["config"]["eps"] = 0.2
    (unfinished / "config.json").write_text(json.dumps(config))
    line = one_error_line(run("attack", "--resume", str(unfinished)))
    assert "config.json was changed after its checkpoint checkpoint.pt was written (eps: None → 0.2)" in line, line
    assert not (unfinished / "evaluation.json").exists()


def test_ctrl_c_says_how_to_resume(tmp_path):
    out = tmp_path / "r"
    p = subprocess.Popen(
        [sys.executable, "-m", "imap_rl", "attack", "--steps", "4096000", "--envs", "8", "--steps-per-update",
         "1024", "--minibatch", "256", "--epochs", "1", "--run-dir", str(out)],
        stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True,
        preexec_fn=lambda: signal.signal(signal.SIGINT, signal.SIG_DFL),  # a background job ignores SIGINT
    )  # fmt: skip
    deadline = time.time() + 120
    while not (out / "checkpoint.pt").exists() and time.time() < deadline:
        time.sleep(0.1)
    p.send_signal(signal.SIGINT)
    _, err = p.communicate(timeout=60)
    assert p.returncode == 130, err
    last = err.strip().splitlines()[-1]
    assert last == f"interrupted; to go on from the last checkpoint: imap-rl attack --resume {out}", err
    assert "Traceback" not in err


def test_evaluate_out_in_proc_fails_before_the_evaluation():
    t0 = time.monotonic()
    line = one_error_line(run("evaluate", "--episodes", "50", "--out", "/proc/x.json"))
    assert "--out /proc/x.json: nothing can be written in /proc" in line, line
    assert time.monotonic() - t0 < 20  # before 150 episodes, not after


def test_no_lock_file_is_left_behind(tmp_path):
    """A finished or failed command removes its lock file; a second holder still cannot take a held one."""
    import pytest

    from imap_rl.errors import ImapError
    from imap_rl.io import exclusive_lock

    lock = tmp_path / ".lock"
    with exclusive_lock(lock, "the thing"):
        assert lock.exists()
        with pytest.raises(ImapError, match="the thing is in use by pid"):
            with exclusive_lock(lock, "the thing"):
                pass
        assert lock.exists()  # the refused second holder leaves the first's file alone
    assert not lock.exists()
    with pytest.raises(RuntimeError), exclusive_lock(lock, "the thing"):
        raise RuntimeError("failed")
    assert not lock.exists()
    run_dir = _tiny_run(tmp_path / "r")
    assert not (run_dir / ".lock").exists()
