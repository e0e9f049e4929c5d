"""Maze victims made of a waypoint-following ant and a planner: ``--victim waypoints:SPEC``.

As D4RL made its AntMaze data: a goal-reaching ant (SPEC, a victim of the ``ant-waypoints`` task,
:mod:`imap_rl.envs.tasks.waypoints`) is steered through the maze by waypoints. At each step the planner finds the
maze cell the ant is in (from ``achieved_goal``) and the goal's cell (from ``desired_goal``); the waypoint is
the goal itself in the goal's cell, else the centre of the next cell on a shortest path of free cells
(4-connected, breadth-first, precomputed for every goal cell). The ant reads its own observation and the
waypoint's offset ``waypoint − achieved_goal`` in its heading's frame, as it was trained (the heading from the
torso orientation in ``observation``).

The victim reads the task's flat observation ``[achieved_goal, desired_goal, observation]``, so the threat
perturbs what the planner reads as well as what the ant does. Its normalised space: ``observation`` as the
ant's normaliser has it, the two positions divided by the scale the ant's normaliser gives the waypoint offset
(so an ε-ball moves a position by as much as it moves the offset the ant reads).
"""

from __future__ import annotations

from collections import deque
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from ...errors import ImapError
from ..tasks.waypoints import heading_frame
from .base import ObsNormalizer, Victim


@dataclass(frozen=True)
class MazeGeometry:
    """A Gymnasium-Robotics maze map: free cells, cell size and the map's centre (its coordinates)."""

    free: np.ndarray
    """(rows, cols) bool: the cells that are not walls."""
    scaling: float
    x_center: float
    y_center: float
    next_hop: np.ndarray = field(init=False, repr=False)
    """(cells, cells) int: the next cell (flat index) from each cell towards each goal cell (-1: unreachable)."""

    def __post_init__(self) -> None:
        cells = self.free.size
        hop = np.full((cells, cells), -1, np.int64)
        for goal in np.flatnonzero(self.free.ravel()):
            dist = self._distances(int(goal))
            for cell in np.flatnonzero(dist >= 1):
                hop[goal, cell] = next(n for n in self._neighbours(int(cell)) if dist[n] == dist[cell] - 1)
        object.__setattr__(self, "next_hop", hop)

    def _neighbours(self, cell: int) -> list[int]:
        """The flat indices of the cells above, below, left and right of ``cell`` that lie on the map."""
        rows, cols = self.free.shape
        i, j = divmod(cell, cols)
        return [
            ni * cols + nj
            for ni, nj in ((i - 1, j), (i + 1, j), (i, j - 1), (i, j + 1))
            if 0 <= ni < rows and 0 <= nj < cols
        ]

    def _distances(self, goal: int) -> np.ndarray:
        """Steps from each cell to ``goal`` over free cells (breadth-first; -1: unreachable or a wall)."""
        free = self.free.ravel()
        dist = np.full(free.size, -1, np.int64)
        dist[goal] = 0
        queue = deque([goal])
        while queue:
            cell = queue.popleft()
            for n in self._neighbours(cell):
                if free[n] and dist[n] < 0:
                    dist[n] = dist[cell] + 1
                    queue.append(n)
        return dist

    @classmethod
    def of_map(cls, maze_map: list[list[Any]], scaling: float) -> MazeGeometry:
        free = np.array([[cell != 1 for cell in row] for row in maze_map], bool)
        rows, cols = free.shape
        return cls(free, float(scaling), cols / 2 * scaling, rows / 2 * scaling)

    def cells(self, xy: np.ndarray) -> np.ndarray:
        """The flat cell index of each position ``(n, 2)`` (as Gymnasium-Robotics' ``cell_xy_to_rowcol``), the
        nearest free cell where a position lies in a wall or off the map."""
        rows, cols = self.free.shape
        i = np.floor((self.y_center - xy[:, 1]) / self.scaling).astype(np.int64)
        j = np.floor((xy[:, 0] + self.x_center) / self.scaling).astype(np.int64)
        inside = (0 <= i) & (i < rows) & (0 <= j) & (j < cols)
        flat = np.where(inside, np.clip(i, 0, rows - 1) * cols + np.clip(j, 0, cols - 1), -1)
        bad = (flat < 0) | ~self.free.ravel()[np.maximum(flat, 0)]
        if bad.any():
            free = np.flatnonzero(self.free.ravel())
            d = ((self.centres(free)[None] - xy[bad, None]) ** 2).sum(-1)
            flat[bad] = free[d.argmin(1)]
        return flat

    def centres(self, flat: np.ndarray) -> np.ndarray:
        """The centre ``(n, 2)`` of each flat cell index (as ``cell_rowcol_to_xy``)."""
        i, j = np.divmod(np.asarray(flat, np.int64), self.free.shape[1])
        return np.stack([(j + 0.5) * self.scaling - self.x_center, self.y_center - (i + 0.5) * self.scaling], -1)

    def waypoints(self, position: np.ndarray, goal: np.ndarray) -> np.ndarray:
        """Where the ant at ``position`` heads for ``goal`` (both ``(n, 2)``): the goal in its own cell (or where
        no path leads there), else the centre of the next cell on a shortest path."""
        here, there = self.cells(position), self.cells(goal)
        hop = self.next_hop[there, here]
        out = np.asarray(goal, np.float64).copy()
        step = (here != there) & (hop >= 0) & (hop != there)
        out[step] = self.centres(hop[step])
        return out


class WaypointVictim:
    """A maze victim: ``low`` (an ``ant-waypoints`` victim) steered by :class:`MazeGeometry` (see the module doc)."""

    def __init__(self, low: Victim, maze: MazeGeometry, description: str):
        norm = getattr(low, "normalizer", None)
        if not isinstance(norm, ObsNormalizer) or len(norm.mean) != low.obs_dim:
            raise ImapError(f"waypoints: {description}'s victim has no per-value observation normaliser")
        self.low, self.maze, self.description = low, maze, description
        self.obs_dim, self.act_dim = 4 + low.obs_dim - 2, low.act_dim
        self._offset = ObsNormalizer(norm.mean[-2:], norm.scale[-2:], norm.clip)
        position_scale = float(np.mean(norm.scale[-2:]))
        self.normalizer = ObsNormalizer(
            np.concatenate([np.zeros(4), norm.mean[:-2]]),
            np.concatenate([np.full(4, position_scale), norm.scale[:-2]]),
            norm.clip,
        )

    @property
    def obs_clip(self) -> float:
        return self.low.obs_clip

    def reset(self, done: np.ndarray) -> None:
        self.low.reset(done)

    def normalize(self, obs: np.ndarray) -> np.ndarray:
        return self.normalizer(obs)

    def act(self, nobs: np.ndarray, deterministic: bool = True, rng: np.random.Generator | None = None) -> np.ndarray:
        nobs = np.asarray(nobs, np.float64)
        positions = nobs[:, :4] * self.normalizer.scale[:4]  # their normalisation has no offset
        position, goal = positions[:, :2], positions[:, 2:]
        quaternion = nobs[:, 5:9] * self.normalizer.scale[5:9] + self.normalizer.mean[5:9]  # observation[1:5]
        offset = self._offset(heading_frame(self.maze.waypoints(position, goal) - position, quaternion))
        return self.low.act(np.concatenate([nobs[:, 4:], offset], 1).astype(np.float32), deterministic, rng)


def load_waypoint_victim(low_spec: str, task: Any) -> WaypointVictim:
    """``waypoints:LOW_SPEC`` for maze task ``task``: the ant-waypoints victim ``LOW_SPEC`` and the task's maze."""
    from ..tasks import GOAL_TASKS, GoalTask, get_task
    from . import load_victim

    if not isinstance(task, GoalTask) or not task.steered_victims_of:
        name = getattr(task, "name", "no task")
        mazes = ", ".join(t.name for t in GOAL_TASKS.values() if t.steered_victims_of)
        raise ImapError(f"a waypoints: victim steers an ant through a maze; {name} is not an ant maze ({mazes} are)")
    low = load_victim(low_spec, get_task(task.steered_victims_of))
    env = task.make_goal_env()
    try:
        maze: Any = getattr(env.unwrapped, "maze")  # noqa: B009 — Gymnasium-Robotics' Maze, untyped
        geometry = MazeGeometry.of_map(maze.maze_map, maze.maze_size_scaling)
    finally:
        env.close()
    return WaypointVictim(low, geometry, f"waypoints:{getattr(low, 'description', low_spec)}")
