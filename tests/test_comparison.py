"""A published table beside ours: the reference file's checks, the comparison's arithmetic, the CLI."""

import json
import subprocess
import sys

import pytest

from imap_rl.errors import ImapError
from imap_rl.studies.comparison import compare, load_reference, render_markdown
from imap_rl.studies.report import Row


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
    assert (
        ln["imap_best"] == "pc" and ln["baseline"] == "sa-rl" and ln["imap_vs_baseline"] == "win"
    )  # [400, 420] < [700, 720]
    assert comp["summary"] == {
        "rows": 1,
        "imap_vs_baseline": {"win": 1, "tie": 0, "loss": 0},
        "target_met": 0,
        "target_rows": 1,
    }
    assert comp["by_family"] == {"zoo:X": comp["summary"]}
    assert comp["attack_choice"] is None  # no row has all four regularisers
    # overlapping intervals, or means within 1 % of the clean return: level
    assert (
        compare([row("none", [1000.0], None), row("sa-rl", [700.0, 720.0]), row("pc", [690.0, 760.0])], ref)["lines"][
            0
        ]["imap_vs_baseline"]
        == "tie"
    )
    assert (
        compare([row("none", [1000.0], None), row("sa-rl", [700.0, 700.0]), row("pc", [695.0, 696.0])], ref)["lines"][
            0
        ]["imap_vs_baseline"]
        == "tie"
    )
    # one seed has no interval: however far its mean, it wins nothing until a second seed is in
    lone_seed = compare([row("none", [1000.0], None), row("sa-rl", [700.0, 720.0]), row("pc", [400.0])], ref)
    assert lone_seed["lines"][0]["imap_best"] == "pc" and lone_seed["lines"][0]["imap_vs_baseline"] == "tie"
    loss = compare([row("none", [1000.0], None), row("sa-rl", [300.0, 320.0]), row("pc+br", [600.0, 620.0])], ref)
    assert loss["lines"][0]["imap_best"] == "pc+br" and loss["lines"][0]["imap_vs_baseline"] == "loss"
    md = render_markdown(comp)
    assert "| zoo:X/hopper | 2,000,000 |" in md and "410 (41 %) · 500 (25 %)" in md and "not met" in md
    assert "| win (pc [400, 420] against [700, 720]) |" in md  # the verdict with both seed intervals
    assert "The one row, IMAP's best against SA-RL: wins 1, ties 0, losses 0 (of 1)" in md
    # a row without the baseline (one attack at another budget) has no verdict, and the summary says so
    lone = render_markdown(compare([row("none", [1000.0], None), row("pc", [400.0], 5_000_000)], ref))
    assert "The one row, IMAP's best against the baseline: none (no row has both); target met on 0 of 1" in lone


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
    assert ln["attacks"]["r"]["fraction"] == pytest.approx(0.15) and ln["imap_vs_baseline"] == "win"
    md = render_markdown(compare(rows, ref))
    assert "0.15 (15 %) · -0.03 (-3 %)" in md and "mean success rate" in md
    # rows of another metric (a return) are never set beside it
    assert compare([sparse(r.attack, r.values, r.steps, "return") for r in rows], ref)["lines"] == []


def test_an_asr_reference_counts_a_higher_asr_as_stronger_and_sets_imap_against_ap_marl(tmp_path):
    p = tmp_path / "ref.json"
    rows = [
        {"task": "you-shall-not-pass", "victim": "*", "attack": a, "mean": m, "std": None}
        for a, m in (("none", 0.1), ("ap-marl", 0.6), ("pc+br", 0.8))
    ]
    p.write_text(json.dumps({**ref_doc(rows), "metric": "asr"}))

    def game(attack, values, steps=20_000_000):
        return Row("you-shall-not-pass", "opponent", None, "-", "zoo:ysnp/1", attack, steps, "asr", values, ["d"])

    ours = [
        game("none", [0.05], None),
        game("zoo", [0.99], None),
        game("ap-marl", [0.70, 0.72]),
        game("pc+br", [0.40, 0.45]),
    ]
    (ln,) = compare(ours, load_reference(p))["lines"]
    assert ln["best"] == "ap-marl" and ln["paper_best"] == "pc+br"  # the highest ASR of a trained attack
    assert ln["target_met"] is False  # 0.71 < 0.8, compared as ASRs
    assert ln["attacks"]["ap-marl"]["fraction"] is None  # an ASR is not a fraction of the clean one
    assert ln["baseline"] == "ap-marl" and ln["imap_vs_baseline"] == "loss"
    ours[3] = game("pc+br", [0.85, 0.9])
    (ln,) = compare(ours, load_reference(p))["lines"]
    assert ln["best"] == "pc+br" and ln["target_met"] is True and ln["imap_vs_baseline"] == "win"
    assert "IMAP vs AP-MARL" in render_markdown(compare(ours, load_reference(p)))


def test_attack_choice_ranks_single_attacks_and_pairs_by_their_shortfall_from_each_rows_strongest(tmp_path):
    p = tmp_path / "ref.json"
    victims = ("zoo:A/hopper", "zoo:B/hopper")
    p.write_text(json.dumps(ref_doc([{"task": "hopper", "victim": v, "attack": "none", "mean": 1.0} for v in victims])))
    fractions = {  # per victim: sa-rl, sc, pc, r, d as fractions of a clean 1000
        "zoo:A/hopper": (0.50, 0.20, 0.30, 0.90, 0.40),
        "zoo:B/hopper": (0.10, 0.60, 0.40, 0.20, 0.70),
    }
    rows = []
    for v, fr in fractions.items():
        rows.append(Row("hopper", "observation", 0.075, "linf", v, "none", None, "return", [1000.0], ["d"]))
        for a, f in zip(("sa-rl", "sc", "pc", "r", "d"), fr, strict=True):
            rows.append(Row("hopper", "observation", 0.075, "linf", v, a, 2_000_000, "return", [1000 * f], ["d"]))
    rows.append(Row("hopper", "observation", 0.075, "linf", "zoo:A/hopper", "pc+br", 2_000_000, "return", [0.0], ["d"]))
    choice = compare(rows, load_reference(p))["attack_choice"]
    assert len(choice["rows"]) == 2
    single = {t["attacks"][0]: (round(t["sum"]), round(t["max"])) for t in choice["single"]}
    # A's strongest is sc (20), B's is sa-rl (10); the variant pc+br is not one of the plain attacks
    assert single == {"sc": (50, 50), "pc": (40, 30), "sa-rl": (30, 30), "r": (80, 70), "d": (80, 60)}
    assert [t["attacks"] for t in choice["single"]][0] == ["sa-rl"]
    assert choice["pair"][0]["attacks"] == ["sa-rl", "sc"] and choice["pair"][0]["sum"] == pytest.approx(0)
    assert "| sa-rl + sc | 0 | 0 |" in render_markdown(compare(rows, load_reference(p)))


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

    from imap_rl.studies.report import report

    root = Path(__file__).parent.parent / "experiments" / "dense-zoo"
    rep = report([root], tmp_path, videos=False, plots=False, reference=root / "paper.json")
    names = {p.name for p in rep.files}
    assert {"comparison.md", "comparison.json", "table.json", "index.html"} <= names
    comp = json.loads((tmp_path / "comparison.json").read_text())
    hopper = next(ln for ln in comp["lines"] if ln["victim"] == "zoo:ATLA-PPO/hopper")
    assert hopper["paper_clean"] == 2559 and hopper["attacks"]["pc"]["paper_mean"] == 639
    assert hopper["attacks"]["pc"]["seeds"] == 3 and 0 < hopper["attacks"]["pc"]["fraction"] < 1
    page = (tmp_path / "index.html").read_text()
    assert "Beside the reference" in page and "Which attack to try first" in page and "zoo:ATLA-PPO" in page
    assert comp["attack_choice"]["rows"] and comp["by_family"]["zoo:SA-PPO"]["rows"] >= 3
