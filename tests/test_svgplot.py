"""experiments/svgplot.py and the grid's plot style: one colour per method, one marker per seed."""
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
    assert style == {"ysnp20m-ap-marl-s0": (0, "circle"), "ysnp20m-pc-br-s0": (1, "circle"),
                     "ysnp20m-ap-marl-s1": (0, "square"), "ysnp20m-pc-br-s1": (1, "square")}
    dense = {n: grid._style("dense-ppo", n) for n, _ in grid.GRIDS["dense-ppo"]}
    assert len(set(dense.values())) == 16 and dense["ant-pc-s1"] == (7, "square")
