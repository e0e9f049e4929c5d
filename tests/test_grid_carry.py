"""experiments/grid.py: an unfinished run survives a fresh checkout through its carried checkpoint."""
import csv
import importlib.util
import json
import shutil
import subprocess
import sys
from pathlib import Path

import torch

from imap_rl.attack import attack
from imap_rl.ppo import PPOConfig
from imap_rl.trainer import AttackConfig

GRID = Path(__file__).resolve().parents[1] / "experiments" / "grid.py"


def load_grid(tmp_path, monkeypatch):
    spec = importlib.util.spec_from_file_location("grid_under_test", GRID)
    grid = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(grid)
    monkeypatch.setattr(grid, "RUNS", tmp_path / "runs")
    monkeypatch.setattr(grid, "ROOT", tmp_path / "experiments")
    monkeypatch.setitem(grid.GRIDS, "t", [("pc-run", [])])
    return grid


def rows(path):
    with Path(path).open() as f:
        return list(csv.DictReader(f))


def test_carry_drops_histories_and_resumes_in_a_fresh_checkout(tmp_path, monkeypatch):
    grid = load_grid(tmp_path, monkeypatch)
    run_dir = tmp_path / "runs" / "t" / "pc-run"
    cfg = AttackConfig(method="pc", steps=1024 * 3, envs=8, steps_per_update=1024, eval_episodes=2, eval_envs=2,
                       checkpoint_every=1, ppo=PPOConfig(minibatch=256, epochs=2))
    attack(cfg, run_dir=run_dir)
    # make it look interrupted after update 2: checkpoint of update 2, one metrics row beyond it
    (run_dir / "evaluation.json").unlink()
    (run_dir / "adversary.pt").unlink()
    cfg2 = AttackConfig(**{**cfg.__dict__, "steps": 1024 * 2})
    attack(cfg2, run_dir=tmp_path / "two")
    (run_dir / "checkpoint.pt").write_bytes((tmp_path / "two" / "checkpoint.pt").read_bytes())
    full = torch.load(run_dir / "checkpoint.pt", weights_only=True)["state"]
    assert len(full["bonus"]["coverage.0"]["data"]) == 2048

    assert grid.save_carry("t", "pc-run")
    carry = tmp_path / "experiments" / "t" / "carry" / "pc-run"
    assert sorted(p.name for p in carry.iterdir()) == ["checkpoint.pt", "config.json", "metrics.csv"]
    light = torch.load(carry / "checkpoint.pt", weights_only=True)["state"]
    assert light["update"] == 2 and len(light["bonus"]["coverage.0"]["data"]) == 0
    assert int(light["bonus"]["coverage.0"]["total"]) == 2048
    assert all(torch.equal(light["actor"][k], v) for k, v in full["actor"].items())  # the learner is kept whole
    assert [r["update"] for r in rows(carry / "metrics.csv")] == ["1", "2"]  # cut back to the checkpoint
    assert not grid.save_carry("t", "pc-run")  # nothing newer

    # a fresh checkout: no run directory; the grid restores it and the run resumes at update 3
    shutil.rmtree(tmp_path / "runs")
    assert grid.restore_carry("t", "pc-run")
    assert not grid.restore_carry("t", "pc-run")  # never over an existing run directory
    result = attack(resume=run_dir).evaluation
    assert [r["update"] for r in rows(run_dir / "metrics.csv")] == ["1", "2", "3"]
    assert json.loads((run_dir / "evaluation.json").read_text())["results"]["adversary"]["returns"]
    grid.carry_all("t")  # finished: its record replaces the carry folder
    assert not carry.exists()
    record = tmp_path / "experiments" / "t" / "finished" / "pc-run"
    assert sorted(p.name for p in record.iterdir()) == ["adversary.pt", "config.json", "evaluation.json", "metrics.csv"]
    assert (record / "metrics.csv").read_bytes() == (run_dir / "metrics.csv").read_bytes()
    assert not grid.save_finished("t", "pc-run")  # nothing newer

    # a fresh checkout again: the run is not trained again; its row, curve and adversary come from the record
    grid.table("t")
    row = json.loads((tmp_path / "experiments" / "t" / "results.json").read_text())
    shutil.rmtree(tmp_path / "runs")
    (tmp_path / "experiments" / "t" / "results.json").unlink()
    assert "record in experiments/t/finished/pc-run" in grid.run_one("t", "pc-run", ["--method", "pc"])
    assert not (tmp_path / "runs" / "t" / "pc-run").exists()
    grid.table("t")
    assert json.loads((tmp_path / "experiments" / "t" / "results.json").read_text()) == row
    monkeypatch.setitem(grid.GRIDS, "t", [("pc-run", ["--method", "pc", "--steps", str(cfg.steps)])])
    grid.progress("t", quiet=True)
    assert "| pc-run | finished |" in (tmp_path / "experiments" / "t" / "progress.md").read_text()
    p = subprocess.run([sys.executable, "-m", "imap_rl", "evaluate", "--adversary", str(record), "--episodes", "2",
                        "--envs", "2", "--attack", "adversary", "--out", str(tmp_path / "again.json")],
                       capture_output=True, text=True, timeout=300)
    assert p.returncode == 0, p.stderr
    again = json.loads((tmp_path / "again.json").read_text())["results"]["adversary"]["returns"]
    assert again == result["results"]["adversary"]["returns"]  # the committed adversary replays the run's episodes


def test_runs_finished_in_an_earlier_checkout_keep_their_rows(tmp_path, monkeypatch):
    grid = load_grid(tmp_path, monkeypatch)
    out = tmp_path / "experiments" / "t"
    out.mkdir(parents=True)
    row = {"name": "pc-run", "task": "hopper", "victim": "v", "method": "pc", "schedule": "const", "seed": 0,
           "steps": 1024, "clean": 10.0, "random": 9.0, "adversary": 5.0, "adversary_std": 1.0, "episodes": 2,
           "asr": {"none": None, "random": None, "adversary": None}, "asr_ci95": None, "train_minutes": 1.0}
    (out / "results.json").write_text(json.dumps([row]))
    assert "done before" in grid.run_one("t", "pc-run", ["--method", "pc"])  # not trained again
    assert not (tmp_path / "runs" / "t" / "pc-run").exists()
    grid.table("t")  # rebuilding the table keeps the committed row
    assert json.loads((out / "results.json").read_text()) == [row]
    assert "| pc-run |" in (out / "results.md").read_text()


def test_game_attack_and_its_learning_curve(tmp_path, monkeypatch, zoo):
    """`imap-rl attack` trains an IMAP-PC+BR opponent in YouShallNotPass (ξ-mixed bonus, win/lose reward),
    keeps snapshots, and the grid's --curve evaluates them once each into curve.json/md/svg."""
    import xml.etree.ElementTree as ET

    grid = load_grid(tmp_path, monkeypatch)
    args = ["--task", "you-shall-not-pass", "--method", "pc", "--steps", "1024"]
    monkeypatch.setitem(grid.GRIDS, "g", [("ysnp-pc-br-s0", args)])
    run_dir = tmp_path / "runs" / "g" / "ysnp-pc-br-s0"
    cfg = AttackConfig(task="you-shall-not-pass", method="pc", schedule="br", steps=1024, envs=4, steps_per_update=512,
                       eval_episodes=4, eval_envs=4, snapshot_every=1, ppo=PPOConfig(minibatch=256, epochs=1))
    result = attack(cfg, run_dir=run_dir).evaluation
    m = rows(run_dir / "metrics.csv")
    assert [int(r["step"]) for r in m] == [512, 1024] and all(0 <= float(r["asr"]) <= 1 for r in m if r["episodes"] != "0")
    assert float(m[-1]["r_in"]) != 0.0  # the coverage bonus reaches the adversary
    s = result["results"]["adversary"]["summary"]
    assert s["episodes"] == 4 and 0 <= s["asr"] <= 1 and set(result["results"]) == {"none", "random", "zoo", "adversary"}
    assert [p.name for p in (run_dir / "snapshots").iterdir()] == ["adversary-000000512.pt"]

    grid.curve("g", every=512, episodes=3, quiet=True)
    out = tmp_path / "experiments" / "g"
    curve = json.loads((out / "curve.json").read_text())
    assert [(r["milestone"], r["step"], r["episodes"]) for r in curve] == [(512, 512, 3), (1024, 1024, 4)]
    assert curve[1]["asr"] == s["asr"]  # the last point is the run's own evaluation
    ev = json.loads((tmp_path / "runs" / "g" / "curve" / "ysnp-pc-br-s0-000000512.json").read_text())
    assert list(ev["results"]) == ["adversary"] and ev["adversary_step"] == 512
    assert curve[0]["asr"] == ev["results"]["adversary"]["summary"]["asr"]
    assert "| 0.000512M |" in (out / "curve.md").read_text()
    assert ET.fromstring((out / "curve.svg").read_text()).tag.endswith("svg")

    def no_second_evaluation(*a, **k):
        raise AssertionError("evaluated twice")

    monkeypatch.setattr(grid.subprocess, "call", no_second_evaluation)
    grid.curve("g", every=512, episodes=3, quiet=True)
    assert json.loads((out / "curve.json").read_text()) == curve
