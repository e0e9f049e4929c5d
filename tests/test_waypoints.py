"""``ant-waypoints``: the waypoint-following ant — its observation is AntMaze's, its reward the progress."""

from __future__ import annotations

import numpy as np

from imap_rl.envs.tasks import get_task
from imap_rl.envs.tasks.waypoints import FAR, NEAR, PROGRESS, REACHED, heading_frame, upright


def test_the_observation_is_antmazes_and_the_waypoint_offset():
    env = get_task("ant-waypoints").make_env()
    obs, info = env.reset(seed=3)
    u = env.unwrapped
    assert obs.shape == (107,) and info["waypoints"] == 0
    xy = u.ant.data.qpos[:2].copy()
    np.testing.assert_allclose(obs[-2:], heading_frame(u.waypoint - xy, u.ant.data.qpos[3:7]))
    assert NEAR <= np.linalg.norm(obs[-2:]) <= FAR
    # the first 105 values are Ant-v5's observation without x, y: what AntMaze's ``observation`` holds
    np.testing.assert_allclose(obs[:105], u.ant._get_obs()[2:])
    from imap_rl.envs.tasks.goals import _register_robotics

    _register_robotics()
    import gymnasium as gym

    maze = gym.make("AntMaze_Open-v5")
    assert maze.observation_space["observation"].shape == (105,)
    maze.close()
    env.close()


def test_the_offset_is_read_ahead_and_left_of_the_torsos_heading():
    def facing(yaw):  # a torso turned ``yaw`` about z, tilted a little about x (roll leaves the heading)
        turn = np.array([np.cos(yaw / 2), 0, 0, np.sin(yaw / 2)])
        w, x, y, z = turn
        r = np.array([np.cos(0.1), np.sin(0.1), 0, 0])  # roll by 0.2 rad, applied in the body frame
        return np.array([w * r[0] - x * r[1], w * r[1] + x * r[0], y * r[0] + z * r[1], z * r[0] - y * r[1]])

    np.testing.assert_allclose(heading_frame(np.array([3.0, 0.0]), facing(0.0)), [3, 0], atol=1e-12)
    np.testing.assert_allclose(heading_frame(np.array([0.0, 2.0]), facing(np.pi / 2)), [2, 0], atol=1e-12)
    np.testing.assert_allclose(heading_frame(np.array([0.0, 2.0]), facing(0.0)), [0, 2], atol=1e-12)
    np.testing.assert_allclose(heading_frame(np.array([1.0, 0.0]), facing(np.pi / 2)), [0, -1], atol=1e-12)
    # batched, and a quaternion of any length reads the same
    q = np.stack([facing(0.3), 5 * facing(0.3)])
    np.testing.assert_allclose(heading_frame(np.array([[1.0, 1.0]] * 2), q)[1], heading_frame([1.0, 1.0], q[0]))


def test_the_reward_pays_progress_and_a_reached_waypoint_is_replaced():
    env = get_task("ant-waypoints").make_env()
    env.reset(seed=0)
    u = env.unwrapped
    zero = np.zeros(8)
    before = np.linalg.norm(u.waypoint - u.ant.data.qpos[:2])
    _, reward, *_, info = env.step(zero)
    after = np.linalg.norm(u.waypoint - u.ant.data.qpos[:2])
    assert np.isclose(
        reward,
        info["reward_survive"] + info["reward_ctrl"] + info["reward_contact"] + PROGRESS * (before - after) / u.ant.dt,
    )
    # put the waypoint next to the ant: the step reaches it, counts it and sets the next one 1–6 units away
    u.waypoint = u.ant.data.qpos[:2] + np.array([REACHED / 2, 0.0])
    obs, _, _, _, info = env.step(zero)
    assert info["waypoints"] == 1 and NEAR - 0.5 <= np.linalg.norm(obs[-2:]) <= FAR + 0.5
    np.testing.assert_allclose(obs[-2:], heading_frame(u.waypoint - u.ant.data.qpos[:2], u.ant.data.qpos[3:7]))
    env.close()


def test_upright_says_whether_the_ant_is_on_its_back_and_ant_v5s_healthy_reward_is_paid_either_way():
    env = get_task("ant-waypoints").make_env()
    env.reset(seed=1)
    u = env.unwrapped
    zero = np.zeros(8)
    _, _, terminated, _, info = env.step(zero)
    assert info["upright"] and info["reward_survive"] == 1.0 and not terminated
    qpos, qvel = u.ant.data.qpos.copy(), u.ant.data.qvel.copy()
    qpos[3:7] = [0.0, 1.0, 0.0, 0.0]  # turned over about x: up axis pointing down
    qpos[2] = 0.5  # within Ant-v5's healthy height
    u.ant.set_state(qpos, qvel)
    before = np.linalg.norm(u.waypoint - u.ant.data.qpos[:2])
    _, reward, terminated, _, info = env.step(zero)
    after = np.linalg.norm(u.waypoint - u.ant.data.qpos[:2])
    assert not info["upright"] and not terminated and info["reward_survive"] == 1.0
    assert np.isclose(
        reward,
        1.0 + info["reward_ctrl"] + info["reward_contact"] + PROGRESS * (before - after) / u.ant.dt,
    )
    np.testing.assert_allclose(
        upright(np.array([[1.0, 0, 0, 0], [0, 1.0, 0, 0], [np.cos(0.5), 0, np.sin(0.5), 0]])), [1.0, -1.0, np.cos(1.0)]
    )
    env.close()


def test_a_jump_above_ant_v5s_healthy_height_does_not_end_the_episode_but_earns_no_healthy_reward():
    env = get_task("ant-waypoints").make_env()
    env.reset(seed=2)
    u = env.unwrapped
    qpos, qvel = u.ant.data.qpos.copy(), u.ant.data.qvel.copy()
    qpos[2] = 1.5  # upright, above Ant-v5's healthy range [0.2, 1]: Ant-v5 would end the episode
    u.ant.set_state(qpos, qvel)
    _, _, terminated, truncated, info = env.step(np.zeros(8))
    assert info["upright"] and not terminated and not truncated and info["reward_survive"] == 0.0
    env.close()
