"""A published table beside ours: the reference file's checks, the comparison's arithmetic, the CLI."""

import json
import subprocess
import sys

import pytest

from imap_rl.comparison import compare, load_reference, render_markdown
from imap_rl.errors import ImapError
from imap_rl.report import Row


def ref_doc(rows=None):
    rows = rows or [
        {"task": "hopper", "victim": "zoo:X/hopper", "attack": a, "mean": m, "std": 1.0}
        for a, m in (("none", 2000), ("sa-rl", 1000), ("pc", 500))
    ]
    return {"format": "imap-rl/reference-table", "version": 1, "source": "paper", "steps": 5000000, "rows": rows}


def row(attack, values, steps=2_000_000):
    return Row("hopper", "observation", 0.075, "linf", "zoo:X/hopper", attack, steps, "return", values, ["d"])


def test_fractions_best_target_and_verdicts(tmp_path):
    p = tmp_path / "ref.json"
    p.write_text(json.dumps(ref_doc()))
    ref = load_reference(p)
    rows = [row("none", [1000.0], None), row("sa-rl", [700.0, 720.0]), row("pc", [400.0, 420.0]), row("r", [900.0])]
    comp = compare(rows, ref)
    (ln,) = comp["lines"]
    assert ln["clean"] == 1000 and ln["paper_clean"] == 2000
    assert ln["attacks"]["pc"]["fraction"] == pytest.approx(0.41) and ln["attacks"]["pc"]["paper_fraction"] == 0.25
    assert ln["best"] == "pc" and ln["paper_best"] == "pc" and ln["target_met"] is False  # 41 % > 25 %
    assert ln["imap_best"] == "pc" and ln["imap_vs_sa_rl"] == "win"  # [400, 420] wholly below [700, 720]
    assert comp["summary"] == {"imap_vs_sa_rl": {"win": 1, "tie": 0, "loss": 0}, "target_met": 0, "target_rows": 1}
    # overlapping intervals, or means within 1 % of the clean return: level
    assert (
        compare([row("none", [1000.0], None), row("sa-rl", [700.0, 720.0]), row("pc", [690.0, 760.0])], ref)["lines"][
            0
        ]["imap_vs_sa_rl"]
        == "tie"
    )
    assert (
        compare([row("none", [1000.0], None), row("sa-rl", [700.0, 700.0]), row("pc", [695.0, 696.0])], ref)["lines"][
            0
        ]["imap_vs_sa_rl"]
        == "tie"
    )
    loss = compare([row("none", [1000.0], None), row("sa-rl", [300.0, 320.0]), row("pc+br", [600.0, 620.0])], ref)
    assert loss["lines"][0]["imap_best"] == "pc+br" and loss["lines"][0]["imap_vs_sa_rl"] == "loss"
    md = render_markdown(comp)
    assert "| zoo:X/hopper | 2,000,000 |" in md and "410 (41 %) · 500 (25 %)" in md and "not met" in md


def test_a_success_reference_with_any_victim_meets_our_sparse_rows_only(tmp_path):
    doc = ref_doc(
        [
            {"task": "sparse-hopper", "victim": "*", "attack": a, "mean": m, "std": 0.1}
            for a, m in (("none", 0.95), ("sa-rl", 0.01), ("r", -0.03))
        ]
    )
    p = tmp_path / "ref.json"
    p.write_text(json.dumps({**doc, "metric": "success"}))
    ref = load_reference(p)

    def sparse(attack, values, steps=2_000_000, metric="success"):
        return Row(
            "sparse-hopper", "observation", 0.075, "linf", "zoo:PPO/hopper", attack, steps, metric, values, ["d"]
        )

    rows = [sparse("none", [1.0], None), sparse("sa-rl", [0.5, 0.6]), sparse("r", [0.1, 0.2])]
    (ln,) = compare(rows, ref)["lines"]
    assert ln["victim"] == "zoo:PPO/hopper" and ln["paper_clean"] == 0.95 and ln["best"] == "r"
    assert ln["attacks"]["r"]["fraction"] == pytest.approx(0.15) and ln["imap_vs_sa_rl"] == "win"
    md = render_markdown(compare(rows, ref))
    assert "0.15 (15 %) · -0.03 (-3 %)" in md and "mean success rate" in md
    # rows of another metric (a return) are never set beside it
    assert compare([sparse(r.attack, r.values, r.steps, "return") for r in rows], ref)["lines"] == []


@pytest.mark.parametrize(
    "text, message",
    [
        ("{", "not readable JSON"),
        (json.dumps({"format": "other"}), "not a reference table"),
        (json.dumps({**ref_doc(), "rows": []}), '"rows" must be a non-empty list'),
        (json.dumps(ref_doc([{"task": "hopper", "victim": "v", "attack": "pc", "mean": float("nan")}])), "finite"),
        (json.dumps(ref_doc([{"task": "hopper", "victim": "v", "attack": "pc", "mean": "1"}])), "finite"),
        (json.dumps(ref_doc([{"task": "hopper", "attack": "pc", "mean": 1}])), 'string "task", "victim"'),
        (json.dumps(ref_doc([{"task": "h", "victim": "v", "attack": "pc", "mean": 1}] * 2)), "repeats"),
        (json.dumps({**ref_doc(), "steps": -5}), "positive integer"),
        (json.dumps({**ref_doc(), "metric": "reward"}), '"metric" must be one of return, success, asr'),
    ],
)
def test_bad_reference_files_are_one_clear_error(tmp_path, text, message):
    p = tmp_path / "ref.json"
    p.write_text(text)
    with pytest.raises(ImapError, match=message):
        load_reference(p)


def test_cli_report_with_a_bad_reference_is_one_error_line_and_writes_nothing(tmp_path):
    (tmp_path / "ref.json").write_text("{not json")
    out = tmp_path / "report"
    for ref in (tmp_path / "ref.json", tmp_path / "missing.json"):
        r = subprocess.run(
            [sys.executable, "-m", "imap_rl", "report", str(tmp_path), "--out", str(out), "--reference", str(ref)],
            capture_output=True,
            text=True,
            timeout=120,
        )
        assert r.returncode == 2, r.stderr
        lines = r.stderr.strip().splitlines()
        assert len(lines) == 1 and lines[0].startswith("error: --reference"), r.stderr
        assert not out.exists()


def test_report_of_the_committed_dense_zoo_records_sets_the_paper_beside_them(tmp_path):
    from pathlib import Path

    from imap_rl.report import report

    root = Path(__file__).parent.parent / "experiments" / "dense-zoo"
    rep = report([root], tmp_path, videos=False, plots=False, reference=root / "paper.json")
    names = {p.name for p in rep.files}
    assert {"comparison.md", "comparison.json", "table.json", "index.html"} <= names
    comp = json.loads((tmp_path / "comparison.json").read_text())
    hopper = next(ln for ln in comp["lines"] if ln["victim"] == "zoo:ATLA-PPO/hopper")
    assert hopper["paper_clean"] == 2559 and hopper["attacks"]["pc"]["paper_mean"] == 639
    assert hopper["attacks"]["pc"]["seeds"] == 2 and 0 < hopper["attacks"]["pc"]["fraction"] < 1
    assert "Beside the reference" in (tmp_path / "index.html").read_text()
