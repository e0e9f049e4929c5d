"""Goal-conditioned tasks (Gymnasium-Robotics mazes and FetchReach): the flat victim view, success, HER victims."""

from __future__ import annotations

import json
import pickle

import numpy as np
import pytest
from typer.testing import CliRunner

from imap_rl.cli.app import app
from imap_rl.envs.tasks import GOAL_TASKS, get_task
from imap_rl.envs.victims import load_victim
from imap_rl.errors import ImapError
from imap_rl.evaluate import EvaluateConfig, evaluate


@pytest.mark.parametrize("name", sorted(GOAL_TASKS))
def test_the_victim_reads_the_dict_observation_as_one_vector_in_key_order(name):
    task = get_task(name)
    flat_env, dict_env = task.make_env(), task.make_goal_env()
    flat, _ = flat_env.reset(seed=3)
    parts, _ = dict_env.reset(seed=3)
    # the space's key order, which SB3's MultiInputPolicy concatenates in (the dict returned is in another)
    assert list(dict_env.observation_space.spaces) == ["achieved_goal", "desired_goal", "observation"]
    assert flat.shape == (task.obs_dim,) == flat_env.observation_space.shape
    np.testing.assert_array_equal(
        flat, np.concatenate([parts[k] for k in ("achieved_goal", "desired_goal", "observation")])
    )
    a = np.zeros(task.act_dim, np.float32)
    flat, _, _, _, info = flat_env.step(a)
    parts, _, _, _, _ = dict_env.step(a)
    np.testing.assert_array_equal(flat, np.concatenate([parts[k] for k in sorted(parts)]))
    assert isinstance(info["success"], bool) and task.success_task and task.max_episode_steps > 0
    flat_env.close()
    dict_env.close()


def test_her_trains_on_a_maze_whose_episode_goes_on_at_the_goal_while_the_task_ends_there():
    task = get_task("point-umaze")
    envs = {"task": task.make_goal_env(), "her": task.make_her_env()}
    ends = {}
    for kind, env in envs.items():
        env.reset(seed=0)
        base = env.unwrapped
        base.goal = base.data.qpos[:2].copy()  # the point stands on its goal
        _, reward, terminated, truncated, info = env.step(np.zeros(task.act_dim, np.float32))
        assert reward == 1.0 and info["success"] and not truncated
        ends[kind] = terminated
        env.close()
    assert ends == {"task": True, "her": False}
    assert get_task("fetch-reach").her_env_kwargs == {}  # Fetch never ends an episode at its goal
    # the victim's card says which environment it was trained on
    from imap_rl.victim_training import TrainVictimConfig, _training_env

    trained = _training_env(TrainVictimConfig(task="point-umaze", algo="sac", her=True))
    assert trained == {"id": "PointMaze_UMaze-v3", "kwargs": {"continuing_task": True}, "max_episode_steps": 300}


def test_fetch_reach_builds_under_this_mujoco_and_its_shipped_victim_succeeds():
    import mujoco

    env = get_task("fetch-reach").make_goal_env()  # Gymnasium-Robotics' own class asserts here on mujoco >= 4
    u = env.unwrapped
    u._utils.set_joint_qpos(u.model, u.data, "robot0:slide0", 0.3)
    assert u._utils.get_joint_qpos(u.model, u.data, "robot0:slide0")[0] == pytest.approx(0.3)
    assert int(mujoco.__version__.split(".")[0]) >= 3
    result = evaluate(EvaluateConfig(task="fetch-reach", episodes=20, attacks=("none",)))
    s = result["results"]["none"]["summary"]
    assert result["victim"].startswith("trained:fetch-reach-sac-her")
    assert s["success"] >= 0.9 and s["mean_length"] < 50, s  # measured: 200 of 200 episodes


def test_fetch_robot_observation_reads_each_robot_joint_once_looked_up():
    env = get_task("fetch-reach").make_goal_env()
    env.reset(seed=1)
    rng = np.random.default_rng(0)
    for _ in range(5):
        env.step(rng.uniform(-1, 1, 4).astype(np.float32))
    u = env.unwrapped
    assert u._utils is u._utils  # one shim per environment, not one per access
    names = [n for n in u._model_names.joint_names if n.startswith("robot")]
    qpos, qvel = u._utils.robot_get_obs(u.model, u.data, u._model_names.joint_names)
    np.testing.assert_array_equal(qpos, [u._utils.get_joint_qpos(u.model, u.data, n)[0] for n in names])
    np.testing.assert_array_equal(qvel, [u._utils.get_joint_qvel(u.model, u.data, n)[0] for n in names])
    assert len(names) == 15 and not np.all(qvel == 0)
    env.close()


def test_the_shipped_point_maze_victim_goes_round_the_wall():
    # start and goal drawn anew each episode; measured: 200 of 200 episodes (docs/victims.md)
    result = evaluate(EvaluateConfig(task="point-umaze", episodes=32, attacks=("none",)))
    s = result["results"]["none"]["summary"]
    assert result["victim"].startswith("trained:point-umaze-sac-her")
    assert s["success"] >= 0.9 and s["mean_length"] < 300, s


def test_a_plain_observation_victim_is_refused_on_a_goal_task():
    with pytest.raises(ImapError, match="goal-conditioned: its victims read achieved_goal, desired_goal"):
        load_victim("builtin:hopper", get_task("fetch-reach"))


def test_her_is_refused_where_it_cannot_train(tmp_path, monkeypatch):
    monkeypatch.setenv("IMAP_RL_VICTIMS", str(tmp_path / "victims"))
    for args, msg in (
        (["--task", "hopper", "--algo", "sac", "--her"], "needs a goal-conditioned task"),
        (["--task", "fetch-reach", "--her"], "--her trains with SAC"),
    ):
        r = CliRunner().invoke(app, ["train-victim", *args])
        assert r.exit_code == 2 and r.output.startswith("error:") and msg in r.output, r.output
    assert not (tmp_path / "victims").exists()


def test_a_her_victim_trains_registers_and_acts_as_sb3_predicts(tmp_path, monkeypatch):
    from stable_baselines3 import SAC
    from stable_baselines3.common.env_util import make_vec_env

    monkeypatch.setenv("IMAP_RL_VICTIMS", str(tmp_path / "victims"))
    args = [
        "train-victim",
        "--task",
        "fetch-reach",
        "--algo",
        "sac",
        "--her",
        "--steps",
        "1100",
        "--eval-episodes",
        "4",
        "--tau",
        "0.02",
        "--learning-starts",
        "500",
    ]
    r = CliRunner().invoke(app, args)
    assert r.exit_code == 0, r.output
    folder = tmp_path / "victims" / "fetch-reach-sac-s0"
    card = json.loads((folder / "card.json").read_text())
    assert card["victim_task"] == "fetch-reach" and card["config"]["her"] and "gymnasium_robotics" in card["versions"]
    task = get_task("fetch-reach")
    victim = load_victim("trained:fetch-reach-sac-s0", task)
    env = task.make_goal_env()
    model = SAC.load(folder / "model.zip", env=make_vec_env(task.make_goal_env, n_envs=1), device="cpu")
    assert model.tau == 0.02 and model.learning_starts == 500  # SAC options given reach SB3 under --her too
    with open(folder / "vecnormalize.pkl", "rb") as f:  # our own file, written by this test
        vecnorm = pickle.load(f)
    for seed in range(3):
        obs, _ = env.reset(seed=seed)
        want, _ = model.predict(vecnorm.normalize_obs({k: v[None] for k, v in obs.items()}), deterministic=True)
        flat = np.concatenate([obs[k] for k in sorted(obs)])[None]
        np.testing.assert_allclose(victim.act(victim.normalize(flat)), want, rtol=1e-4, atol=1e-5)


def test_goal_tasks_restart_their_environments_on_resume():
    """Their goal is kept outside MuJoCo's state, so a checkpoint holds no environment state for them (the trainer
    restarts the environments on resume instead of continuing with wrong goals)."""
    from imap_rl.envs.threats import make_threat

    threat = make_threat("fetch-reach", None, 2)
    threat.reset(seed=0)
    assert threat.get_state() is None
    threat.close()
    hopper = make_threat("sparse-hopper", "builtin:hopper", 2)
    hopper.reset(seed=0)
    assert hopper.get_state() is not None
    hopper.close()


def test_a_task_without_a_default_victim_says_how_to_get_one():
    r = CliRunner().invoke(app, ["evaluate", "--task", "point-medium", "--episodes", "1"])
    assert r.exit_code == 2 and r.output.startswith("error: task point-medium has no default victim"), r.output
    assert "imap-rl train-victim --task point-medium --algo sac --her" in r.output
