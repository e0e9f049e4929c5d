"""``imap-rl attack --method auto``: a portfolio sharing one budget, the strongest named, resumable; refusals."""

from __future__ import annotations

import json
from pathlib import Path

from typer.testing import CliRunner

from imap_rl.cli.app import app
from imap_rl.studies.portfolio import GAME_PORTFOLIO, PORTFOLIO, portfolio_for

SMALL = ["--envs", "8", "--steps-per-update", "1024", "--minibatch", "256", "--epochs", "2", "--eval-episodes", "3"]


def run(*args):
    return CliRunner().invoke(app, list(args))


def test_auto_runs_the_portfolio_names_the_strongest_and_resumes(tmp_path):
    out = tmp_path / "auto"
    r = run("attack", "--method", "auto", "--steps", "4096", "--run-dir", str(out), *SMALL)
    assert r.exit_code == 0, r.output
    record = json.loads((out / "portfolio.json").read_text())
    ranking = record["ranking"]
    assert [x["attack"] for x in sorted(ranking, key=lambda x: x["attack"])] == sorted(PORTFOLIO)
    assert all(x["steps"] == 2048 for x in ranking) and record["budget"] == 4096
    assert ranking[0]["value"] <= ranking[1]["value"]  # the lowest victim return first
    for x in ranking:
        ev = json.loads((out / "runs" / x["run_dir"].split("/")[-1] / "evaluation.json").read_text())
        assert ev["results"]["adversary"]["summary"]["mean"] == x["value"]
    assert f"strongest: {ranking[0]['attack']}" in r.output
    again = run("attack", "--method", "auto", "--steps", "4096", "--run-dir", str(out), *SMALL)
    assert again.exit_code == 0 and json.loads((out / "portfolio.json").read_text())["ranking"] == ranking
    assert portfolio_for("you-shall-not-pass") == GAME_PORTFOLIO


def test_the_portfolio_is_one_of_the_committed_tables_best_pairs():
    """PORTFOLIO is chosen from the robust zoo table: its pair falls short of each row's strongest attack by a
    summed shortfall within one point of the best pair's, and one of its attacks is within one point of the best
    single attack (IMAP-SC and IMAP-PC tie within 0.01 points on the 13-row table)."""
    comparison = Path(__file__).parent.parent / "experiments" / "dense-zoo" / "report" / "comparison.json"
    choice = json.loads(comparison.read_text())["attack_choice"]
    pairs = {tuple(sorted(p["attacks"])): p["sum"] for p in choice["pair"]}
    assert len(choice["rows"]) >= 10 and len(pairs) == 10
    assert pairs[tuple(sorted(PORTFOLIO))] <= min(pairs.values()) + 1.0
    singles = {p["attacks"][0]: p["sum"] for p in choice["single"]}
    assert min(singles[a] for a in PORTFOLIO) <= min(singles.values()) + 1.0


def test_auto_refusals_are_one_error_line_and_write_nothing(tmp_path):
    out = tmp_path / "auto"
    cases = [
        (["--schedule", "br"], "--schedule: --method auto runs its own attacks"),
        (["--steps", "1024"], "leaves 512 each, less than one update"),
        (["--task", "nope"], "unknown task 'nope'"),
    ]
    for args, message in cases:
        r = run("attack", "--method", "auto", "--run-dir", str(out), *SMALL, *args)
        assert r.exit_code == 2 and r.output.startswith("error:") and message in r.output, r.output
    assert not out.exists()
