"""``imap-rl pack-victim``: a trained victim with its acting network only, acting as the full one does."""

from __future__ import annotations

import json
import zipfile

import numpy as np
import pytest
from cli_helpers import one_error_line, run

from imap_rl.envs.tasks import get_task
from imap_rl.envs.victims import load_victim


@pytest.mark.parametrize("algo", ["ppo", "sac"])
def test_a_packed_victim_acts_as_the_full_one_and_is_smaller(registry, tmp_path, algo):
    net = ["--net", "64,64"] + (["--critics", "2"] if algo == "sac" else [])
    trained = run("train-victim", "--algo", algo, "--steps", "200", "--eval-episodes", "2", *net, "--name", "v")
    assert trained.exit_code == 0, trained.output
    out = tmp_path / "packed"
    result = run("pack-victim", "v", "--out", str(out))
    assert result.exit_code == 0, result.output
    assert "packed trained:v: model.zip" in result.output and str(out / "v") in result.output.replace("\n", "")
    full, packed = registry / "v", out / "v"
    assert sorted(p.name for p in out.iterdir()) == ["v"]  # no staging folder left
    card, original = (json.loads((f / "card.json").read_text()) for f in (packed, full))
    assert card["packed"]["from_sha256"] == original["sha256"] and card["measured"] == original["measured"]
    assert card["sha256"]["vecnormalize.pkl"] == original["sha256"]["vecnormalize.pkl"]
    assert card["sha256"]["model.zip"] != original["sha256"]["model.zip"]
    with zipfile.ZipFile(packed / "model.zip") as z:
        assert sorted(z.namelist()) == ["_stable_baselines3_version", "data", "policy.pth"]
    kept = card["packed"]["kept"]
    if algo == "sac":  # the actor only: no critic, no target critic
        assert kept and all(k.startswith("actor.") for k in kept)
        # the critics and optimiser states are most of a SAC model: what is left is well under half
        assert (packed / "model.zip").stat().st_size < 0.4 * (full / "model.zip").stat().st_size
    else:
        assert "log_std" in kept and not any("value" in k for k in kept)
        assert (packed / "model.zip").stat().st_size < 0.8 * (full / "model.zip").stat().st_size
    # loaded through its card (sha256-verified), it acts as the full victim does
    task = get_task("hopper")
    a, b = load_victim("trained:v", task), load_victim(f"trained:{packed}", task)
    obs = np.random.default_rng(1).normal(size=(7, 11))
    np.testing.assert_array_equal(a.act(a.normalize(obs)), b.act(b.normalize(obs)))
    # the same victim packs to the same bytes
    assert run("pack-victim", "v", "--out", str(tmp_path / "again")).exit_code == 0
    assert (tmp_path / "again" / "v" / "model.zip").read_bytes() == (packed / "model.zip").read_bytes()
    # --init needs the critics and optimiser states a packed victim lacks
    line = one_error_line(run("train-victim", "--algo", algo, *net, "--init", f"trained:{packed}", "--name", "w"))
    assert "is a packed victim" in line and not (registry / "w").exists()


def test_pack_victim_refusals_write_nothing(registry, tmp_path):
    assert run("train-victim", "--steps", "200", "--eval-episodes", "2", "--name", "v").exit_code == 0
    out = tmp_path / "packed"
    assert run("pack-victim", "v", "--out", str(out)).exit_code == 0
    before = sorted(str(p.relative_to(tmp_path)) for p in tmp_path.rglob("*"))
    a_file = tmp_path / "a-file"
    a_file.write_text("x")
    before.append("a-file")
    cases = [
        (["nope", "--out", str(tmp_path / "o")], "no trained victim named 'nope'"),
        (["v", "--out", str(out)], "exists; refusing to overwrite it"),
        ([str(out / "v"), "--out", str(tmp_path / "o")], "is packed already"),
        (["v", "--out", str(a_file)], "is a file, not a folder"),
    ]
    for args, message in cases:
        assert message in one_error_line(run("pack-victim", *args)), args
    assert sorted(str(p.relative_to(tmp_path)) for p in tmp_path.rglob("*")) == sorted(before)
    assert "Missing option '--out'" in run("pack-victim", "v").output
    # a changed file is refused before anything is packed
    with open(registry / "v" / "model.zip", "ab") as f:
        f.write(b"\0")
    assert "does not match the sha256 on its card" in one_error_line(
        run("pack-victim", "v", "--out", str(tmp_path / "o"))
    )
    assert not (tmp_path / "o").exists()
