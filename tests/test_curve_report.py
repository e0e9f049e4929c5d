"""The grid's learning-curve report: curve.md (a mean column per method) and curve.svg (svgplot.py: one colour per
method, one marker per seed)."""
import importlib.util
import sys
import xml.etree.ElementTree as ET
from pathlib import Path

import pytest

EXPERIMENTS = Path(__file__).resolve().parents[1] / "experiments"
sys.path.insert(0, str(EXPERIMENTS))
import svgplot  # noqa: E402


def load_grid():
    spec = importlib.util.spec_from_file_location("grid_for_style", EXPERIMENTS / "grid.py")
    grid = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(grid)
    return grid


def points(svg: str) -> list[tuple[str, str]]:
    """(tag, fill) of every data point and legend marker: circles, squares and polygons."""
    ns = "{http://www.w3.org/2000/svg}"
    root = ET.fromstring(svg)
    return [(e.tag[len(ns):], e.get("fill")) for e in root.iter()
            if e.tag in (ns + "circle", ns + "polygon") or (e.tag == ns + "rect" and e.get("fill") not in ("white", "none"))]


def test_markers_have_their_shape_and_colour():
    series = [svgplot.Series(f"s{k}", [1.0, 2.0], [0.2, 0.4], colour=1, marker=m) for k, m in enumerate(svgplot.MARKERS)]
    got = points(svgplot.line_plot(series, title="t", xlabel="x", ylabel="y"))
    # each series: two data points and one legend marker, all in COLOURS[1]
    assert got == [(tag, svgplot.COLOURS[1]) for tag in ("circle", "rect", "polygon", "polygon") for _ in range(3)]


def test_an_unknown_marker_is_refused():
    with pytest.raises(ValueError, match="unknown marker 'star'"):
        svgplot.line_plot([svgplot.Series("s", [1.0], [0.5], marker="star")], title="t", xlabel="x", ylabel="y")


def test_grid_runs_share_a_colour_per_method_and_a_marker_per_seed():
    grid = load_grid()
    style = {n: grid._style("ysnp-20m", n) for n, _ in grid.GRIDS["ysnp-20m"]}
    assert style == {"ysnp20m-ap-marl-s0": (0, "circle"), "ysnp20m-pc-brstep-s0": (1, "circle"),
                     "ysnp20m-pc-br-s0": (2, "circle"), "ysnp20m-ap-marl-s1": (0, "square"),
                     "ysnp20m-pc-brstep-s1": (1, "square"), "ysnp20m-pc-br-s1": (2, "square")}
    dense = {n: grid._style("dense-ppo", n) for n, _ in grid.GRIDS["dense-ppo"]}
    assert len(set(dense.values())) == 16 and dense["ant-pc-s1"] == (7, "square")


def test_curve_md_has_a_mean_column_per_seeded_method(tmp_path, monkeypatch):
    grid = load_grid()
    monkeypatch.setattr(grid, "ROOT", tmp_path / "experiments")
    monkeypatch.setattr(grid, "RUNS", tmp_path / "runs")
    steps = ["--steps", "2000"]
    monkeypatch.setitem(grid.GRIDS, "m", [(n, steps) for n in ("a-s0", "b-s0", "a-s1", "b-s1", "c-s0")])
    (tmp_path / "experiments" / "m").mkdir(parents=True)

    def row(name, milestone, asr):
        return {"name": name, "milestone": milestone, "step": milestone, "episodes": 200, "asr": asr,
                "asr_ci95": [asr / 2, (1 + asr) / 2]}

    grid._write_curve("m", [row("a-s0", 1000, 0.10), row("a-s1", 1000, 0.30), row("b-s0", 1000, 0.50),
                            row("a-s0", 2000, 0.40), row("b-s0", 2000, 0.60), row("b-s1", 2000, 0.20),
                            row("c-s0", 2000, 0.90)])
    md = (tmp_path / "experiments" / "m" / "curve.md").read_text().splitlines()
    header = next(line for line in md if line.startswith("| milestone"))
    assert header == "| milestone | a-s0 | b-s0 | a-s1 | b-s1 | c-s0 | a mean | b mean |"  # c has one seed: no mean
    rows = [[c.strip() for c in line.split("|")[1:-1]] for line in md if line.startswith("| 0.00")]
    cells = {c[0]: c[1:] for c in rows}
    assert cells["0.001M"][-2:] == ["20.0 %", ""]  # b-s1 lacks 1M: no mean for b there
    assert cells["0.002M"][-2:] == ["", "40.0 %"]  # a-s1 lacks 2M


def one_run_grid(tmp_path, monkeypatch, args):
    """Grid "p" with one run "a-s0" (one update logged in its run directory): the grid module, the run
    directory, and a reader of the run's state cell in a freshly written progress.md."""
    grid = load_grid()
    monkeypatch.setattr(grid, "ROOT", tmp_path / "experiments")
    monkeypatch.setattr(grid, "RUNS", tmp_path / "runs")
    monkeypatch.setitem(grid.GRIDS, "p", [("a-s0", args)])
    (tmp_path / "experiments" / "p").mkdir(parents=True)
    run_dir = tmp_path / "runs" / "p" / "a-s0"
    run_dir.mkdir(parents=True)
    (run_dir / "metrics.csv").write_text("update,step,fps,asr,victim_return,episodes,tau\n1,8192,300,0.25,0,4,1\n")

    def row():
        grid.progress("p", quiet=True)
        return next(x for x in (tmp_path / "experiments" / "p" / "progress.md").read_text().splitlines()
                    if x.startswith("| a-s0"))

    return grid, run_dir, lambda: row().split("|")[2].strip(), row


def test_progress_md_tells_a_running_run_from_a_stopped_one(tmp_path, monkeypatch):
    import subprocess
    import time

    grid, run_dir, state, _ = one_run_grid(tmp_path, monkeypatch, ["--steps", "20000"])
    assert state() == "stopped here"  # its run directory is here, but nothing trains it (the grid was stopped)
    proc = subprocess.Popen(["bash", "-c", "sleep 30 & wait", str(run_dir)])  # the run dir as argument
    try:
        time.sleep(0.2)
        assert state() == "running here"
    finally:
        proc.kill()
        proc.wait()


def test_a_stopped_run_is_not_trained_and_progress_says_why(tmp_path, monkeypatch):
    args = ["--task", "hopper", "--steps", "20000"]
    grid, run_dir, state, row = one_run_grid(tmp_path, monkeypatch, args)
    monkeypatch.setitem(grid.STOPPED, "a-s0", "stopped for a test")
    assert grid.run_one("p", "a-s0", args) == "a-s0: not trained (stopped for a test)"
    assert sorted(p.name for p in (tmp_path / "runs" / "p").iterdir()) == ["a-s0"]  # no log, no lock
    assert sorted(p.name for p in run_dir.iterdir()) == ["metrics.csv"]
    assert state() == "stopped for a test" and "8,192 / 20,000" in row()
