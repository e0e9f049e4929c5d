import numpy as np
import pytest

from imap_rl.envs.threats import perturb_observation, project, random_direction
from imap_rl.errors import ImapError
from imap_rl.evaluate import EvaluateConfig, evaluate

# the design notes' no-attack means over 50 episodes (reset(seed=i), deterministic, v4 envs)
REFERENCE = {
    ("PPO", "hopper"): 1958,
    ("PPO", "walker2d"): 4640,
    ("PPO", "halfcheetah"): 7010,
    ("PPO", "ant"): 5644,
    ("ATLA-PPO", "hopper"): 1442,
    ("ATLA-PPO", "walker2d"): 3185,
    ("ATLA-PPO", "halfcheetah"): 5396,
    ("ATLA-PPO", "ant"): 4697,
    ("SA-PPO", "hopper"): 3449,
    ("SA-PPO", "walker2d"): 4364,
    ("SA-PPO", "halfcheetah"): 3602,
    ("SA-PPO", "ant"): 4470,
}
DEFAULT_SUITE = [("PPO", "hopper"), ("PPO", "halfcheetah"), ("SA-PPO", "walker2d")]


def _check(method, task, zoo):
    r = evaluate(EvaluateConfig(task=task, victim=f"zoo:{method}/{task}", attacks=("none",), episodes=50, envs=8))
    mean = r["results"]["none"]["summary"]["mean"]
    ref = REFERENCE[(method, task)]
    assert abs(mean - ref) <= 0.10 * ref, f"{method}/{task}: {mean:.0f} vs reference {ref}"


@pytest.mark.parametrize("method, task", DEFAULT_SUITE)
def test_zoo_victims_reproduce_reference_returns(zoo, method, task):
    _check(method, task, zoo)


@pytest.mark.slow
@pytest.mark.parametrize("method, task", sorted(REFERENCE))
def test_all_twelve_zoo_victims(zoo, method, task):
    _check(method, task, zoo)


def test_builtin_victim_walks_and_random_noise_hurts_less_than_it_could():
    r = evaluate(EvaluateConfig(episodes=10, envs=5))
    clean, noisy = (r["results"][k]["summary"]["mean"] for k in ("none", "random"))
    assert clean > 2500  # measured 3441 ± 396 over 50 episodes (docs/victims.md)
    assert noisy < clean
    assert r["versions"]["mujoco"] and r["config"]["eps"] == 0.075


def test_same_config_gives_same_results():
    a = evaluate(EvaluateConfig(episodes=4, envs=3, attacks=("random",)))
    b = evaluate(EvaluateConfig(episodes=4, envs=3, attacks=("random",)))
    c = evaluate(EvaluateConfig(episodes=4, envs=3, attacks=("random",), seed=1))
    assert a["results"]["random"]["returns"] == b["results"]["random"]["returns"]
    assert a["results"]["random"]["returns"] != c["results"]["random"]["returns"]


def test_episode_seeds_and_noise_streams_do_not_depend_on_envs():
    from imap_rl.envs.tasks import get_task
    from imap_rl.envs.threats import SingleAgentThreat
    from imap_rl.envs.victims import load_victim
    from imap_rl.evaluate import random_attack, run_episodes

    task, victim = get_task("hopper"), load_victim("builtin:hopper")
    seen: dict[int, list] = {}

    for envs in (1, 3):
        first_inputs = []

        def record(obs, rngs, fn=random_attack("linf", 11), first_inputs=first_inputs):
            a = fn(obs, rngs)
            first_inputs.append(np.concatenate([obs, a], axis=1))
            return a

        run_episodes(SingleAgentThreat(task, victim, envs), episodes=3, seed=5, attack=record)
        seen[envs] = first_inputs[0]
    # step 0 of episode 0 sees the same reset state and the same noise draw either way
    np.testing.assert_allclose(seen[1][0], seen[3][0], rtol=1e-6)


def test_l2_ball_sampling_and_projection():
    rng = np.random.default_rng(0)
    s = random_direction(rng, (20000, 5), "l2")
    r = np.linalg.norm(s, axis=1)
    assert r.max() <= 1 + 1e-9
    assert np.mean(r**5 <= 0.5) == pytest.approx(0.5, abs=0.02)  # uniform in the ball: P(|x|^d <= u) = u
    big = np.array([[3.0, 4.0]])
    np.testing.assert_allclose(project(big, "l2"), [[0.6, 0.8]])
    np.testing.assert_allclose(project(big, "linf"), [[1.0, 1.0]])
    x = perturb_observation(np.array([[9.99, 0.0]]), np.array([[1.0, -1.0]]), 0.1, "linf", 10.0)
    np.testing.assert_allclose(x, [[10.0, -0.1]], rtol=1e-6)


@pytest.mark.parametrize(
    "kwargs, msg",
    [
        ({"eps": 0.0}, "--eps must be > 0"),
        ({"eps": -0.1}, "--eps must be > 0"),
        ({"episodes": 0}, "--episodes"),
        ({"attacks": ("sa-rl",)}, "unknown attack"),
        ({"norm": "l1"}, "--norm"),
        ({"task": "humanoid"}, "unknown task"),
        ({"sim_threads": 0}, "--sim-threads must be ≥ 1"),
    ],
)
def test_bad_config(kwargs, msg):
    with pytest.raises(ImapError, match=msg):
        evaluate(EvaluateConfig(**kwargs))
