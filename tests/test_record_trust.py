"""A record is a result only if it is consistent: its summary is what its episodes say; one cell counts once."""

import json
import shutil
from pathlib import Path

import pytest

from imap_rl.errors import ImapError
from imap_rl.studies.report import find_runs, report

RUNS = Path(__file__).parent.parent / "experiments" / "dense-zoo" / "runs"
RECORD = RUNS / "hopper-zoo-PPO-hopper-pc-2M-s0"


def _copy(tmp_path, name="runs"):
    run = tmp_path / name / RECORD.name
    shutil.copytree(RECORD, run, ignore=shutil.ignore_patterns("*.pt"))
    return run


def _edit(run, change):
    doc = json.loads((run / "evaluation.json").read_text())
    change(doc["results"]["adversary"])
    (run / "evaluation.json").write_text(json.dumps(doc))


@pytest.mark.parametrize(
    "change, message",
    [
        (lambda r: r["summary"].update(mean=5.0), "its summary mean 5.0 is not what its 100 episodes give"),
        (lambda r: r.update(returns=r["returns"][:50]), "its summary mean .* is not what its 50 episodes give"),
        (lambda r: r.update(returns=[*r["returns"][:-1], "x"]), "no per-episode returns of finite numbers"),
        (lambda r: r.pop("returns"), "no per-episode returns of finite numbers"),
        (lambda r: r["summary"].update(episodes=300), "its summary episodes 300 is not what"),
    ],
)
def test_a_tampered_record_is_refused_naming_its_file_and_nothing_is_written(tmp_path, change, message):
    run = _copy(tmp_path)
    _edit(run, change)
    with pytest.raises(ImapError, match=f"{run / 'evaluation.json'}: result 'adversary'.*{message}"):
        report([tmp_path / "runs"], tmp_path / "out", videos=False, plots=False)
    assert not (tmp_path / "out").exists()


def test_every_committed_record_is_consistent():
    experiments = RUNS.parent.parent
    folders = sorted({p.parent.parent for p in experiments.glob("**/runs/*/evaluation.json")})
    assert len(folders) >= 5
    runs, _ = find_runs(folders)
    records = list(experiments.glob("**/runs/*/evaluation.json"))
    cells = {json.dumps(json.loads((e.parent / "config.json").read_text())["config"], sort_keys=True) for e in records}
    assert len(runs) == len(cells) < len(records)  # dense-zoo commits the IMAP ablation's PPO cells again: once


def test_the_same_cell_seen_twice_counts_once_and_two_versions_of_it_are_refused(tmp_path):
    _copy(tmp_path, "study/runs")
    _copy(tmp_path, "records")
    runs, _ = find_runs([tmp_path / "study", tmp_path / "records"])
    assert len(runs) == 1
    r = report([tmp_path / "study", tmp_path / "records"], tmp_path / "out", videos=False, plots=False)
    assert {row.attack: len(row.values) for row in r.rows}["pc"] == 1  # one seed, not two

    def another_evaluation(res):  # consistent in itself, but not the other copy's
        res["returns"][0] += 1.0
        res["summary"]["mean"] = sum(res["returns"]) / len(res["returns"])

    _edit(tmp_path / "records" / RECORD.name, another_evaluation)
    with pytest.raises(ImapError, match="are the same cell with different evaluations"):
        find_runs([tmp_path / "study", tmp_path / "records"])
