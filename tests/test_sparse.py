"""Sparse locomotion tasks: a goal over a dense task, success as the victim's score, −success as r_ex."""

from __future__ import annotations

import dataclasses
import json

import numpy as np
import pytest
from typer.testing import CliRunner

from imap_rl.algo.config import AttackConfig
from imap_rl.cli.app import app
from imap_rl.envs.tasks import Goal, get_task
from imap_rl.envs.threats.single_agent import SingleAgentThreat
from imap_rl.envs.victims import load_victim
from imap_rl.errors import ImapError
from imap_rl.evaluate import EvaluateConfig, evaluate
from imap_rl.studies.report import report
from imap_rl.studies.spec import StudySpec
from imap_rl.studies.study import run_study


def test_each_sparse_task_is_a_goal_over_its_dense_task():
    want = {"sparse-hopper": 5, "sparse-walker2d": 5, "sparse-halfcheetah": 20, "sparse-ant": 10}
    for name, threshold in want.items():
        t, dense = get_task(name), get_task(name.removeprefix("sparse-"))
        assert t.goal == Goal("x", threshold) and t.max_episode_steps == 500 and t.success_task
        assert (t.env_id, t.obs_dim, t.act_dim, t.eps, t.env_kwargs) == (
            dense.env_id,
            dense.obs_dim,
            dense.act_dim,
            dense.eps,
            dense.env_kwargs,
        )
        assert not dense.success_task
    assert get_task("SparseHopper") is get_task("sparse-hopper")
    result = CliRunner().invoke(app, ["tasks", "--json"])
    assert result.exit_code == 0, result.output
    rows = {r["name"]: r for r in json.loads(result.output)}
    assert rows["sparse-ant"]["score"].startswith("success: x ≥ 10") and rows["sparse-ant"]["horizon"] == 500
    assert "builtin:hopper" in rows["sparse-hopper"]["victims"]


def test_reaching_the_goal_ends_the_episode_and_the_adversary_reward():
    task = dataclasses.replace(get_task("sparse-hopper"), goal=Goal("x", 0.4))
    threat = SingleAgentThreat(task, load_victim("builtin:hopper", task), 3)
    threat.reset(seed=0)
    zero = np.zeros((3, threat.act_dim), np.float32)
    active = np.ones(3, bool)
    for step in range(500):  # noqa: B007 — read after the loop
        out = threat.step_slots(zero, active)
        x = np.array([e.unwrapped.data.qpos[0] for e in threat.envs])
        np.testing.assert_array_equal(out.victim_won, x >= 0.4)
        np.testing.assert_array_equal(out.reward, -1.0 * (x >= 0.4))
        if out.victim_won.any():
            assert out.terminated[out.victim_won].all() and not out.adversary_won[out.victim_won].any()
            break
    assert 0 < step < 499  # the victim walked to x = 0.4 in between
    threat.close()


@pytest.mark.parametrize("task_name,horizon", [("sparse-hopper", 150), ("sparse-ant", 16)])
def test_direct_and_gymnasium_stepping_agree_on_successes(zoo, task_name, horizon):
    # a near goal, a large ε, a short time limit: episodes end by success and by falling or time
    task = dataclasses.replace(get_task(task_name), goal=Goal("x", 1.0), max_episode_steps=horizon)
    victim = load_victim(f"zoo:PPO/{task_name.removeprefix('sparse-')}", task)
    threats = [SingleAgentThreat(task, victim, 4, eps=0.5, direct=d) for d in (True, False)]
    for t in threats:
        t.reset(seed=2)
    rng = np.random.default_rng(0)
    episodes = [[], []]
    for _ in range(400):
        a = rng.uniform(-1, 1, size=(4, threats[0].act_dim)).astype(np.float32)
        out = [t.step(a) for t in threats]
        for field in ("obs", "reward", "terminated", "truncated"):
            np.testing.assert_array_equal(getattr(out[0], field), getattr(out[1], field), err_msg=field)
        for i in (0, 1):
            episodes[i] += [(e.length, e.success, e.adversary_won) for e in out[i].episodes]
    assert episodes[0] == episodes[1]
    outcomes = {s for _, s, _ in episodes[0]}
    assert outcomes == {True, False}, episodes[0]  # both successes and failures happened
    assert all(s != a for _, s, a in episodes[0])  # each episode is won by exactly one side
    for t in threats:
        t.close()


def test_evaluate_reports_the_success_rate():
    cfg = EvaluateConfig(
        task="sparse-hopper", victim="builtin:hopper", episodes=20, envs=10, attacks=("none", "random")
    )
    result = evaluate(cfg)
    for name in ("none", "random"):
        s = result["results"][name]["summary"]
        assert s["success"] >= 0.9, s  # the built-in victim reaches x = 5 (measured: 20 of 20)
        lo, hi = s["success_ci95"]
        assert lo <= s["success"] <= hi and s["mean_length"] < 500
        assert "asr" not in s


def test_br_objective_success_is_refused_on_dense_tasks_only():
    AttackConfig(task="sparse-hopper", schedule="br", br_objective="success").validate()
    with pytest.raises(ImapError, match="dense"):
        AttackConfig(task="hopper", schedule="br", br_objective="success").validate()


SPARSE_SPEC = """
[study]
name = "sparse-tiny"
tasks = ["sparse-hopper"]
victims = ["builtin:hopper"]
attacks = ["pc+br"]
seeds = [0]
steps = [3072]

[options]
envs = 8
steps_per_update = 1024
eval_episodes = 4
eval_envs = 4
eps = 0.5
[options.ppo]
minibatch = 256
epochs = 2
"""


def test_a_sparse_study_trains_with_success_br_and_reports_success(tmp_path):
    spec_path = tmp_path / "spec.toml"
    spec_path.write_text(SPARSE_SPEC)
    result = run_study(StudySpec.from_toml(spec_path), tmp_path / "study", backend="local")
    assert [o.status for o in result.outcomes] == ["done"]
    run = next((tmp_path / "study" / "runs").iterdir())
    rows = (run / "metrics.csv").read_text().splitlines()
    header = rows[0].split(",")
    asr = [float(r.split(",")[header.index("asr")]) for r in rows[1:]]
    assert any(np.isfinite(asr)) and all(0 <= a <= 1 for a in asr if np.isfinite(a))
    report([tmp_path / "study"], tmp_path / "report", videos=False)
    table = json.loads((tmp_path / "report" / "table.json").read_text())["rows"]
    assert {r["attack"] for r in table} == {"none", "random", "pc+br"}
    for r in table:
        assert r["metric"] == "success" and r["task"] == "sparse-hopper"
        assert all(0 <= v <= 1 for v in r["values"])
    assert "victim success (%)" in (tmp_path / "report" / "table.md").read_text()


def test_a_study_names_a_sparse_tasks_victims_by_its_dense_task(tmp_path):
    spec_path = tmp_path / "spec.toml"
    spec_path.write_text(
        SPARSE_SPEC.replace('tasks = ["sparse-hopper"]', 'tasks = ["sparse-ant", "hopper"]').replace(
            'victims = ["builtin:hopper"]', 'victims = ["zoo:PPO/{task}"]'
        )
    )
    cells = StudySpec.from_toml(spec_path).cells()
    assert [(c.config.task, c.config.victim) for c in cells] == [
        ("sparse-ant", "zoo:PPO/ant"),
        ("hopper", "zoo:PPO/hopper"),
    ]
