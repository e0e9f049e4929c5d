"""``imap-rl attack --method search``: trials on Ray Tune's ASHA within one budget, the winner evaluated, the
same search after a SIGKILL; bad input refused before anything is written."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time

import pytest
from cli_helpers import one_error_line, run

from imap_rl.studies.search import SearchSpace, own_settings, trial_settings

SMALL_SPACE = """\
methods = ["sa-rl", "pc"]
minibatch = [256, 64]
rollout = [[8, 1024]]
trial_fraction = 0.25
eta = 2
rungs = 2
max_trials = 20
"""
SMALL = ["--envs", "8", "--steps-per-update", "1024", "--minibatch", "256", "--epochs", "2", "--eval-episodes", "4",
         "--eval-envs", "4", "--checkpoint-every", "1"]  # fmt: skip


def search(tmp_path, out, *extra):
    space = tmp_path / "space.toml"
    space.write_text(SMALL_SPACE)
    return run("attack", "--method", "search", "--steps", "32768", "--space", str(space), "--run-dir", str(out),
               *SMALL, *extra)  # fmt: skip


def test_bad_searches_are_one_error_line_and_write_nothing(tmp_path):
    out = tmp_path / "s"
    space = tmp_path / "space.toml"
    cases = [
        (["--steps", "100000"], [], "a search needs at least 884,736 steps"),
        (["--space", str(space)], ["colour = 3"], "search space: unknown key 'colour'"),
        (["--space", str(space)], ["methods = []"], "search space: methods is empty"),
        (["--space", str(space)], ['methods = ["pc+br"]'], "methods are plain attacks"),
        (["--space", str(tmp_path / "none.toml")], [], "does not exist"),
        (["--task", "sparse-hopper"], [], "is not a dense-reward task"),
        (["--schedule", "br"], [], "--method search trains constant-τ attacks"),
        (["--resume", str(tmp_path)], [], "resumes by running the same command"),
    ]
    for args, lines, message in cases:
        space.write_text("\n".join(lines) + "\n")
        line = one_error_line(run("attack", "--method", "search", "--run-dir", str(out), *args))
        assert message in line, (args, line)
    assert "--space is for --method search" in one_error_line(run("attack", "--space", str(space)))
    assert not out.exists()


def test_trials_are_drawn_from_the_seed_and_start_from_the_commands_settings():
    from imap_rl.algo.config import AttackConfig

    space = SearchSpace()
    first = trial_settings(space, 3, 40)
    assert first == trial_settings(space, 3, 40) != trial_settings(space, 4, 40)
    assert {t["method"] for t in first} == set(space.methods) and {t["minibatch"] for t in first} == {2048, 512, 64}
    reference = own_settings(AttackConfig(), space)
    assert reference == {"method": "pc", "lr": 3e-4, "ent_coef": 0.0, "clip": 0.2, "minibatch": 2048,
                         "rollout": (64, 8192)}  # fmt: skip


def test_a_search_stops_losing_trials_evaluates_its_winner_and_records_it(tmp_path):
    out = tmp_path / "s"
    result = search(tmp_path, out)
    assert result.exit_code == 0, result.output
    record = json.loads((out / "search.json").read_text())
    trials = record["trials"]
    finished = [t for t in trials if t["status"] == "finished"]
    stopped = [t for t in trials if t["status"] == "stopped"]
    assert finished and stopped and trials[0]["settings"]["minibatch"] == 256  # trial 0: the command's settings
    assert all(t["steps"] == record["trial_steps"] == 8192 for t in finished)
    assert all(t["steps"] < 8192 for t in stopped)  # ASHA stopped them at a rung (grace 2048, then 4096)
    assert record["spent_steps"] == sum(t["steps"] for t in trials) >= 32768 - 8192
    assert record["winner"] == min(finished, key=lambda t: t["victim_return_recent"])
    evaluation = json.loads((out / "evaluation.json").read_text())
    winner = json.loads((out / "trials" / record["winner"]["trial"] / "evaluation.json").read_text())
    assert evaluation["results"] == winner["results"] and evaluation["search"]["winner"] == record["winner"]["trial"]
    assert f"spent {record['spent_steps']:,} steps" in result.output
    again = run("evaluate", "--adversary", str(out), "--attack", "adversary")  # the winner, from the search's top
    assert again.exit_code == 0, again.output
    # its record keeps the trials; the report shows it as the attack "search", beside the others of a study
    assert run("records", str(out), "--out", str(tmp_path / "rec")).exit_code == 0
    assert json.loads((tmp_path / "rec" / "s" / "search.json").read_text()) == record
    shown = run("report", str(tmp_path / "rec"), "--out", str(tmp_path / "report"), "--no-videos")
    assert shown.exit_code == 0, shown.output
    table = json.loads((tmp_path / "report" / "table.json").read_text())
    assert [r["attack"] for r in table["rows"]] == ["none", "random", "search"], table


@pytest.mark.slow
def test_a_killed_search_resumes_to_the_same_search(tmp_path):
    whole = tmp_path / "whole"
    assert search(tmp_path, whole).exit_code == 0
    killed = tmp_path / "killed"
    space = tmp_path / "space.toml"
    args = [sys.executable, "-m", "imap_rl", "attack", "--method", "search", "--steps", "32768", "--space",
            str(space), "--run-dir", str(killed), *SMALL]  # fmt: skip
    p = subprocess.Popen(args, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, start_new_session=True)
    deadline = time.time() + 600
    while not (killed / "trials" / "trial-00002" / "checkpoint.json").exists() and time.time() < deadline:
        time.sleep(0.5)
    os.killpg(p.pid, signal.SIGKILL)
    p.wait()
    assert not (killed / "search.json").exists()
    assert subprocess.run(args, capture_output=True).returncode == 0
    a, b = (json.loads((d / "search.json").read_text()) for d in (whole, killed))
    keep = ("trial", "settings", "steps", "victim_return_recent", "status")
    assert [{k: t[k] for k in keep} for t in a["trials"]] == [{k: t[k] for k in keep} for t in b["trials"]]
    assert a["winner"]["trial"] == b["winner"]["trial"]
    assert (
        json.loads((whole / "evaluation.json").read_text())["results"]
        == json.loads((killed / "evaluation.json").read_text())["results"]
    )


@pytest.mark.slow
def test_ctrl_c_interrupts_a_search_and_says_how_to_go_on(tmp_path):
    out = tmp_path / "s"
    (tmp_path / "space.toml").write_text(SMALL_SPACE)
    args = [sys.executable, "-m", "imap_rl", "attack", "--method", "search", "--steps", "32768", "--space",
            str(tmp_path / "space.toml"), "--run-dir", str(out), *SMALL]  # fmt: skip
    p = subprocess.Popen(args, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True,
                         preexec_fn=lambda: signal.signal(signal.SIGINT, signal.SIG_DFL))  # fmt: skip
    deadline = time.time() + 600
    while not (out / "trials" / "trial-00001").exists() and time.time() < deadline:
        time.sleep(0.5)
    p.send_signal(signal.SIGINT)
    _, err = p.communicate(timeout=120)
    assert p.returncode == 130, err
    assert err.strip().splitlines()[-1].startswith("interrupted; to go on from the last checkpoint: imap-rl attack")
    assert not (out / "search.json").exists() and not (out / "evaluation.json").exists()
