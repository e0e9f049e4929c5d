"""Direct vectorised stepping of the v4 tasks equals Gymnasium's env.step bit for bit."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from imap_rl.envs.tasks import get_task
from imap_rl.envs.threats.single_agent import SingleAgentThreat
from imap_rl.envs.victims import load_victim


@pytest.mark.parametrize("task_name", ["hopper", "walker2d", "halfcheetah", "ant"])
@pytest.mark.parametrize("kind", ["observation", "action"])
def test_direct_stepping_matches_gymnasium(zoo, task_name, kind):
    # a short time limit exercises truncation, a large ε terminations
    task = dataclasses.replace(get_task(task_name), max_episode_steps=100)
    victim = load_victim(f"zoo:PPO/{task_name}", task)
    threats = [SingleAgentThreat(task, victim, 5, kind=kind, eps=1.0, direct=d) for d in (True, False)]
    assert threats[0]._direct is not None and threats[1]._direct is None
    obs = [t.reset(seed=3) for t in threats]
    np.testing.assert_array_equal(*obs)
    rng = np.random.default_rng(0)
    ends = {"terminated": 0, "truncated": 0}
    episodes = [[], []]
    for _ in range(300):
        a = rng.uniform(-1, 1, size=(5, threats[0].act_dim)).astype(np.float32)
        out = [t.step(a) for t in threats]
        for field in ("obs", "next_obs", "victim_next_obs", "reward", "terminated", "truncated"):
            np.testing.assert_array_equal(getattr(out[0], field), getattr(out[1], field), err_msg=field)
        for i in (0, 1):
            episodes[i] += [(e.victim_return, e.length) for e in out[i].episodes]
        ends["terminated"] += int(out[0].terminated.sum())
        ends["truncated"] += int(out[0].truncated.sum())
    assert episodes[0] == episodes[1] and episodes[0]
    assert ends["truncated"] > 0
    if task_name in ("hopper", "ant") and kind == "observation":
        assert ends["terminated"] > 0, ends
    for t in threats:
        t.close()


@pytest.mark.parametrize(
    "task_name,joint,value",
    [("walker2d", 1, 0.5), ("walker2d", 2, 1.5), ("hopper", 2, 0.5), ("hopper", 1, 0.3), ("ant", 2, 1.5)],
)
def test_direct_termination_rules_match_gymnasium(zoo, task_name, joint, value):
    """Each unhealthy condition (height, angle) ends the episode in both implementations."""
    task = get_task(task_name)
    victim = load_victim(f"zoo:PPO/{task_name}", task)
    threats = [SingleAgentThreat(task, victim, 2, direct=d) for d in (True, False)]
    for t in threats:
        t.reset(seed=0)
        data = t.envs[0].unwrapped.data
        data.qpos[joint] = value
    a = np.zeros((2, threats[0].act_dim), np.float32)
    out = [t.step(a) for t in threats]
    for field in ("next_obs", "reward", "terminated", "truncated"):
        np.testing.assert_array_equal(getattr(out[0], field), getattr(out[1], field), err_msg=field)
    assert out[0].terminated.tolist() == [True, False]


def test_simulation_threads_do_not_change_results(zoo):
    task = get_task("ant")
    victim = load_victim("zoo:PPO/ant", task)
    n = 13  # 7 chunks of DirectStepper.chunk = 2 environments, the last one partial
    threats = [SingleAgentThreat(task, victim, n, sim_threads=k) for k in (1, 3)]
    assert threats[1]._direct.threads == 3 and threats[1]._direct.chunk == 2
    for t in threats:
        t.reset(seed=1)
    rng = np.random.default_rng(1)
    for _ in range(20):
        a = rng.uniform(-1, 1, size=(n, threats[0].act_dim)).astype(np.float32)
        out = [t.step(a) for t in threats]
        np.testing.assert_array_equal(out[0].next_obs, out[1].next_obs)
        np.testing.assert_array_equal(out[0].reward, out[1].reward)
    for t in threats:
        t.close()
