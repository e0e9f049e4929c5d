"""``waypoints:SPEC``: an AntMaze victim made of a waypoint-following ant and a shortest-path planner."""

from __future__ import annotations

import numpy as np
import pytest

from imap_rl.envs.tasks import get_task
from imap_rl.envs.tasks.waypoints import heading_frame
from imap_rl.envs.victims.base import ObsNormalizer
from imap_rl.envs.victims.waypoints import MazeGeometry, WaypointVictim, load_waypoint_victim
from imap_rl.errors import ImapError

U_MAZE = [[1, 1, 1, 1, 1], [1, 0, 0, 0, 1], [1, 1, 1, 0, 1], [1, 0, 0, 0, 1], [1, 1, 1, 1, 1]]


def test_the_geometry_is_gymnasium_robotics_own():
    env = get_task("ant-4rooms").make_goal_env()
    maze = env.unwrapped.maze
    geometry = MazeGeometry.of_map(maze.maze_map, maze.maze_size_scaling)
    rows, cols = geometry.free.shape
    rng = np.random.default_rng(0)
    for _ in range(200):
        i, j = int(rng.integers(rows)), int(rng.integers(cols))
        if not geometry.free[i, j]:
            continue
        np.testing.assert_allclose(geometry.centres(np.array([i * cols + j]))[0], maze.cell_rowcol_to_xy([i, j]))
        xy = maze.cell_rowcol_to_xy([i, j]) + rng.uniform(-0.49, 0.49, 2) * maze.maze_size_scaling
        assert tuple(maze.cell_xy_to_rowcol(xy)) == divmod(int(geometry.cells(xy[None])[0]), cols)
    env.close()


def test_the_waypoints_follow_the_shortest_path_round_the_wall():
    g = MazeGeometry.of_map(U_MAZE, 4.0)
    cols = 5
    start, goal = g.centres(np.array([3 * cols + 1])), g.centres(np.array([1 * cols + 1]))  # the U's two ends
    path, here = [], start
    for _ in range(10):
        w = g.waypoints(here, goal)
        path.append(divmod(int(g.cells(w)[0]), cols))
        if np.allclose(w, goal):
            break
        here = w
    assert path == [(3, 2), (3, 3), (2, 3), (1, 3), (1, 2), (1, 1)]
    near = goal + 0.7  # in the goal's cell: the goal itself
    np.testing.assert_allclose(g.waypoints(near, goal), goal)
    # a position inside a wall (or perturbed off the map) counts as the nearest free cell
    assert divmod(int(g.cells(np.array([[0.0, 0.0]]))[0]), cols) in {(1, 2), (3, 2), (2, 3)}
    assert divmod(int(g.cells(np.array([[-100.0, 100.0]]))[0]), cols) == (1, 1)


class _Ant:
    """A stand-in ant-waypoints victim that records what it reads."""

    obs_dim, act_dim, obs_clip, description = 107, 8, 10.0, "test ant"

    def __init__(self):
        rng = np.random.default_rng(1)
        self.normalizer = ObsNormalizer(rng.normal(size=107), rng.uniform(0.5, 2.0, 107), 10.0)
        self.seen = None

    def reset(self, done):
        pass

    def act(self, nobs, deterministic=True, rng=None):
        self.seen = nobs
        return np.zeros((len(nobs), 8), np.float32)


def test_the_ant_reads_its_observation_and_the_waypoints_offset_normalised():
    ant = _Ant()
    g = MazeGeometry.of_map(U_MAZE, 4.0)
    victim = WaypointVictim(ant, g, "waypoints:test ant")
    assert (victim.obs_dim, victim.act_dim) == (109, 8)
    rng = np.random.default_rng(2)
    position, goal = g.centres(np.array([16, 6])) + rng.uniform(-1, 1, (2, 2))
    obs = np.concatenate([position, goal, rng.normal(size=105)])[None]
    victim.act(victim.normalize(obs))
    offset = g.waypoints(position[None], goal[None]) - position
    assert not np.allclose(offset, goal - position)  # the goal is round the wall: the ant heads for a waypoint
    offset = heading_frame(offset, obs[0, 5:9])  # observation[1:5]: the torso's orientation
    mean, scale = ant.normalizer.mean, ant.normalizer.scale
    np.testing.assert_allclose(ant.seen[0, :105], np.clip((obs[0, 4:] - mean[:105]) / scale[:105], -10, 10), rtol=1e-5)
    np.testing.assert_allclose(ant.seen[0, 105:], (offset[0] - mean[105:]) / scale[105:], rtol=1e-5)


def test_a_waypoints_victim_needs_a_maze_task():
    with pytest.raises(ImapError, match=r"sparse-hopper is not an ant maze \(ant-umaze, ant-4rooms are\)"):
        load_waypoint_victim("builtin:hopper", get_task("sparse-hopper"))
    with pytest.raises(ImapError, match="point-umaze is not an ant maze"):  # a maze, but the planner steers ants
        load_waypoint_victim("trained:ant-waypoints-sac-port", get_task("point-umaze"))
    with pytest.raises(ImapError, match="expects 11-dim observations, but task ant-waypoints gives 107"):
        load_waypoint_victim("builtin:hopper", get_task("ant-umaze"))


def test_the_shipped_waypoint_ant_reaches_the_goal_of_both_mazes(tmp_path, monkeypatch):
    """The AntMaze tasks' default victim (the packed ant of docs/victims.md, sha256-checked through its card)
    walks to its goal: 86.5 % of 200 U-maze and 63.5 % of 200 four-rooms episodes as measured; a still ant
    reaches none."""
    from cli_helpers import clean_evaluation

    from imap_rl.envs.victims.trained import verified

    monkeypatch.setenv("IMAP_RL_VICTIMS", str(tmp_path / "empty"))  # the package's copy, not a registry's
    folder, card = verified("ant-waypoints-sac-port", get_task("ant-waypoints"))
    assert "packed" in card and folder.parts[-3:-1] == ("data", "trained")
    for task, episodes, least in (("ant-umaze", 20, 0.6), ("ant-4rooms", 10, 0.3)):
        summary = clean_evaluation(task, episodes, tmp_path / f"{task}.json")["results"]["none"]["summary"]
        assert summary["success"] >= least, (task, summary)
