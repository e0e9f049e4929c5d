"""``ant-waypoints``: the ant walking to one nearby waypoint after another, the skill a maze victim is built from.

An AntMaze victim trained as one policy on the maze's sparse reward did not learn to walk here (docs/victims.md,
"AntMaze UMaze at a stated budget"); D4RL made its AntMaze data the other way: a goal-reaching ant, steered
through the maze by waypoints. This task trains that ant. It is Gymnasium's Ant-v5 (the body AntMaze builds its
mazes around, with the same 105-value observation: AntMaze's ``observation``) on open ground, with a waypoint 1 to
6 units away in a random direction; the observation is the ant's 105 values and the waypoint's offset from the ant
(``waypoint − xy``, 2 values, as a maze victim reads ``desired_goal − achieved_goal``) turned into the frame of
the torso's heading (:func:`heading_frame`: ahead, left), so the direction to walk in is the same input whichever
way the ant faces. Reaching it (within 0.45, AntMaze's goal radius) sets the next one around the ant, so an
episode of 1000 steps asks for many. The reward is Ant-v5's with its forward term replaced by the progress toward
the waypoint, weighted 10: healthy reward − control and contact costs + 10 · (distance before − distance after) /
dt. With Ant-v5's weight of 1 the healthy reward outweighs what a slow, turning ant gains by walking, and SB3's
PPO and SAC learnt to stand still (docs/victims.md); the goal-reaching ant of an AntMaze-v5 port of Minari's
dataset scripts (LukaszSawala/Farama-Antmaze-Dataset-Generation, `reach_goal_ant.py`) weights its velocity toward
the goal 10 for the same reason (its SAC's training log: a return of ~16,000 per 1000 steps, ~1.5 units a second
toward the goal, after ~15M steps). Nothing ends an episode before its 1000 steps, as nothing but the goal ends
one in AntMaze, which ignores Ant-v5's health (the torso's height in [0.2, 1]; the healthy reward is still paid
only inside it): while the control cost outweighs what an ant earns, as it does early in training, an episode
that ends is a reward, and ended by Ant-v5's height range, PPO's and SAC's ants learnt to jump out of it.
``info["upright"]`` says whether the torso's up axis points above the horizontal (an ant acting at random lies on
its back for most of an episode; paying it no healthy reward there did not help SAC or PPO learn,
docs/victims.md). ``info["waypoints"]`` counts the waypoints reached.
"""

from __future__ import annotations

from typing import Any

import gymnasium as gym
import numpy as np

from .registry import Task

#: AntMaze's goal radius.
REACHED = 0.45
#: Weight of the progress toward the waypoint (Ant-v5's forward term has 1).
PROGRESS = 10.0
#: The next waypoint's distance from the ant, uniform in this range (a maze cell is 4 units across).
NEAR, FAR = 1.0, 6.0


def upright(quaternion: np.ndarray) -> np.ndarray:
    """How far the torso's up axis points up (its world z component, −1 to 1) for its orientation ``quaternion``
    (…, 4; w, x, y, z, of unit length)."""
    w, x, y, z = np.moveaxis(np.asarray(quaternion, np.float64), -1, 0)
    return 1 - 2 * (x * x + y * y)


def heading_frame(offset: np.ndarray, quaternion: np.ndarray) -> np.ndarray:
    """A world-frame displacement ``offset`` (…, 2) in the frame of the torso's heading — the yaw of its
    orientation ``quaternion`` (…, 4; w, x, y, z as MuJoCo's free joint holds it, any length): (ahead, left)."""
    w, x, y, z = np.moveaxis(np.asarray(quaternion, np.float64), -1, 0)
    yaw = np.arctan2(2 * (w * z + x * y), w * w + x * x - y * y - z * z)
    c, s = np.cos(yaw), np.sin(yaw)
    dx, dy = np.moveaxis(np.asarray(offset, np.float64), -1, 0)
    return np.stack([c * dx + s * dy, c * dy - s * dx], -1)


class AntWaypoints(gym.Env):
    """Ant-v5 on open ground following random waypoints (see the module doc)."""

    metadata = {"render_modes": ["rgb_array"], "render_fps": 20}

    def __init__(self, render_mode: str | None = None, **ant_kwargs: Any):
        from gymnasium.envs.mujoco.ant_v5 import AntEnv

        self.ant = AntEnv(
            exclude_current_positions_from_observation=False,
            forward_reward_weight=0.0,
            terminate_when_unhealthy=False,
            render_mode=render_mode,
            **ant_kwargs,
        )
        self.render_mode = render_mode
        self.action_space = self.ant.action_space
        # as many values as the ant's: its x, y give way to the waypoint's offset
        self.observation_space = gym.spaces.Box(-np.inf, np.inf, self.ant.observation_space.shape, np.float64)
        self.waypoint = np.zeros(2)
        self.reached = 0

    def _observe(self, ant_obs: np.ndarray) -> np.ndarray:
        return np.concatenate([ant_obs[2:], heading_frame(self.waypoint - ant_obs[:2], ant_obs[3:7])])

    def _next_waypoint(self, xy: np.ndarray) -> None:
        r = self.np_random.uniform(NEAR, FAR)
        a = self.np_random.uniform(-np.pi, np.pi)
        self.waypoint = xy + r * np.array([np.cos(a), np.sin(a)])

    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None) -> tuple[np.ndarray, dict]:
        super().reset(seed=seed)
        ant_obs, info = self.ant.reset(seed=seed)
        self._next_waypoint(ant_obs[:2])
        self.reached = 0
        return self._observe(ant_obs), {**info, "waypoints": 0}

    def step(self, action: np.ndarray) -> tuple[np.ndarray, float, bool, bool, dict]:
        before = float(np.linalg.norm(self.waypoint - self.ant.data.qpos[:2]))
        ant_obs, reward, _, truncated, info = self.ant.step(action)  # Ant-v5 never terminates it here
        after = float(np.linalg.norm(self.waypoint - ant_obs[:2]))
        reward = float(reward) + PROGRESS * (before - after) / self.ant.dt
        info["upright"] = upright(ant_obs[3:7]) > 0
        if after <= REACHED:
            self.reached += 1
            self._next_waypoint(ant_obs[:2])
        info["waypoints"] = self.reached
        return self._observe(ant_obs), reward, False, bool(truncated), info

    def render(self) -> Any:
        return self.ant.render()

    def close(self) -> None:
        self.ant.close()


def register() -> None:
    if "imap-rl/AntWaypoints-v0" not in gym.registry:
        gym.register("imap-rl/AntWaypoints-v0", entry_point=f"{__name__}:AntWaypoints", max_episode_steps=1000)


#: The task that trains the ant (scored by its return; no surrogate reward: it is not attacked in the study).
ANT_WAYPOINTS = Task(
    "ant-waypoints", "imap-rl/AntWaypoints-v0", 107, 8, eps=0.1, vel_coef=0.0, alive_coef=0.0, max_episode_steps=1000
)
