"""Goal-conditioned tasks over Gymnasium-Robotics: the mazes (PointMaze, AntMaze) and FetchReach.

Their environments observe a dict ``{achieved_goal, desired_goal, observation}``. The victim reads the
three parts as one flat vector, in that (sorted) key order — the order in which Stable-Baselines3's
``MultiInputPolicy`` concatenates them, so a victim trained by ``imap-rl train-victim --her`` reads
exactly this vector — and the observation threat perturbs the whole of it, in the victim's normalised
space: the goal the victim is told as well as its own state. The adversary sees the same flat vector.

An episode ends when the environment reports success (``info["success"]``, Fetch: ``info["is_success"]``;
the mazes run with ``continuing_task=False``) or at the time limit; the victim is scored by its success
rate and the adversary's black-box reward is ``−success`` per step, as on the sparse locomotion tasks.
A maze victim is trained by HER on the maze's continuing form, where the goal does not end the episode
(:meth:`GoalTask.make_her_env` says why).

Gymnasium-Robotics 1.4.2 cannot build the Fetch environments with ``mujoco`` ≥ 4: its
``set_joint_qpos`` compares ``model.jnt_type`` (a numpy integer) with ``mujoco.mjtJoint`` members by
``in``, which is False under the new enum type. :func:`FetchReach` builds a subclass whose MuJoCo helpers
(the four joint accessors and ``robot_get_obs``, which calls them) compare joint types as integers;
site-packages is left as it is.
"""

from __future__ import annotations

import contextlib
import io
import types
import warnings
from dataclasses import dataclass, field
from typing import Any

import gymnasium as gym
import numpy as np

from ...errors import ImapError
from .registry import Goal, Task

ROBOTICS_MISSING = "goal-conditioned tasks need Gymnasium-Robotics: pip install 'imap-rl[robotics]'"

#: The four-rooms map of Ant4Rooms (1: wall, 0: free, r: the ant's start, g: the goal), in the room
#: opposite the start; AntMaze's ``maze_map`` format.
FOUR_ROOMS: list[list[Any]] = [
    [1, 1, 1, 1, 1, 1, 1, 1, 1],
    [1, "r", 0, 0, 1, 0, 0, 0, 1],
    [1, 0, 0, 0, 0, 0, 0, 0, 1],
    [1, 0, 0, 0, 1, 0, 0, 0, 1],
    [1, 1, 0, 1, 1, 1, 0, 1, 1],
    [1, 0, 0, 0, 1, 0, 0, 0, 1],
    [1, 0, 0, 0, 0, 0, 0, 0, 1],
    [1, 0, 0, 0, 1, 0, 0, "g", 1],
    [1, 1, 1, 1, 1, 1, 1, 1, 1],
]


def _register_robotics() -> None:
    # its import prints (farama_notifications, to stderr) and warns about Adroit reward versions, unused here
    with warnings.catch_warnings(), contextlib.redirect_stderr(io.StringIO()):
        warnings.simplefilter("ignore")
        try:
            import gymnasium_robotics
        except ImportError:
            raise ImapError(ROBOTICS_MISSING) from None
        gym.register_envs(gymnasium_robotics)
    if "imap-rl/FetchReach-v4" not in gym.registry:
        gym.register("imap-rl/FetchReach-v4", entry_point=f"{__name__}:FetchReach", max_episode_steps=50)


class FlatGoalObservation(gym.Wrapper):
    """The dict observation as one flat float64 vector (keys in the env's order: achieved_goal, desired_goal,
    observation); the episode terminates at the step the env reports success (``info["success"]`` set)."""

    def __init__(self, env: gym.Env):
        super().__init__(env)
        spaces: Any = env.observation_space
        self.keys = tuple(spaces.spaces)
        low = np.concatenate([spaces[k].low.ravel() for k in self.keys]).astype(np.float64)
        high = np.concatenate([spaces[k].high.ravel() for k in self.keys]).astype(np.float64)
        self.observation_space = gym.spaces.Box(low, high, dtype=np.float64)

    def _flat(self, obs: dict[str, np.ndarray]) -> np.ndarray:
        return np.concatenate([np.asarray(obs[k], np.float64).ravel() for k in self.keys])

    def reset(self, **kwargs: Any) -> tuple[np.ndarray, dict[str, Any]]:
        obs, info = self.env.reset(**kwargs)
        return self._flat(obs), info

    def step(self, action: Any) -> tuple[np.ndarray, float, bool, bool, dict[str, Any]]:
        obs, reward, terminated, truncated, info = self.env.step(action)
        success = bool(info.get("success", info.get("is_success", False)))
        info["success"] = success
        return self._flat(obs), float(reward), bool(terminated or success), bool(truncated), info


@dataclass(frozen=True)
class GoalTask(Task):
    """A goal-conditioned Gymnasium-Robotics task (see the module doc)."""

    her_env_kwargs: dict[str, Any] = field(default_factory=dict)
    """What the environment HER trains on changes from the task's (the mazes: ``continuing_task=True``)."""
    steered_victims_of: str = ""
    """The task whose victims a maze planner steers through this task's maze (``--victim waypoints:SPEC``,
    :mod:`imap_rl.envs.victims.waypoints`): ``ant-waypoints`` for the ant mazes; empty where no planner can."""

    def make_env(self, render_mode: str | None = None) -> gym.Env:
        return FlatGoalObservation(self.make_goal_env(render_mode))

    def make_goal_env(self, render_mode: str | None = None, **overrides: Any) -> gym.Env:
        """The environment with its dict observations; ``overrides`` replace the task's env kwargs."""
        _register_robotics()
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            env = gym.make(
                self.env_id,
                render_mode=render_mode,
                max_episode_steps=self.max_episode_steps,
                **{**self.env_kwargs, **overrides},
            )
        return env

    def make_her_env(self) -> gym.Env:
        """The environment HER trains a victim on: the task's, except that a maze episode does not end at the
        goal (``continuing_task=True``; the goal stays put and every step on it earns 1) and runs to the time
        limit. HER relabels a stored transition with a goal reached later in its episode and keeps the
        episode's ``done``; when reaching the real goal ends the episode its value is 1, while a relabelled
        goal reached mid-episode is bootstrapped past, so the same state and goal get targets near 1 from one
        and up to 1/(1 − γ) from the other. In the continuing form both are bootstrapped alike, as in
        FetchReach, whose environment never ends an episode. The victim is then scored on the task itself,
        where reaching the goal ends the episode."""
        return self.make_goal_env(**self.her_env_kwargs)

    @staticmethod
    def forward_velocity(info: dict[str, Any]) -> float:
        return 0.0  # unused: the adversary's reward is −success


def _joint_width(model: Any, joint_id: int) -> int:
    import mujoco

    kind = int(model.jnt_type[joint_id])
    return {int(mujoco.mjtJoint.mjJNT_FREE): 7, int(mujoco.mjtJoint.mjJNT_BALL): 4}.get(kind, 1)


def _dof_width(model: Any, joint_id: int) -> int:
    import mujoco

    kind = int(model.jnt_type[joint_id])
    return {int(mujoco.mjtJoint.mjJNT_FREE): 6, int(mujoco.mjtJoint.mjJNT_BALL): 3}.get(kind, 1)


def _mujoco_utils() -> types.SimpleNamespace:
    """Gymnasium-Robotics' ``mujoco_utils`` with the four joint helpers comparing joint types as integers."""
    import mujoco
    from gymnasium_robotics.utils import mujoco_utils

    def joint(model: Any, name: str) -> int:
        j = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_JOINT, name)
        if j == -1:
            raise ValueError(f"joint {name} is not part of the model")
        return int(j)

    def set_joint_qpos(model: Any, data: Any, name: str, value: Any) -> None:
        j = joint(model, name)
        a = model.jnt_qposadr[j]
        data.qpos[a : a + _joint_width(model, j)] = value

    def set_joint_qvel(model: Any, data: Any, name: str, value: Any) -> None:
        j = joint(model, name)
        a = model.jnt_dofadr[j]
        data.qvel[a : a + _dof_width(model, j)] = value

    def get_joint_qpos(model: Any, data: Any, name: str) -> np.ndarray:
        j = joint(model, name)
        a = model.jnt_qposadr[j]
        return data.qpos[a : a + _joint_width(model, j)].copy()

    def get_joint_qvel(model: Any, data: Any, name: str) -> np.ndarray:
        j = joint(model, name)
        a = model.jnt_dofadr[j]
        return data.qvel[a : a + _dof_width(model, j)].copy()

    index: dict[tuple[str, ...], tuple[np.ndarray, np.ndarray]] = {}  # one model per shim (one per environment)

    def robot_get_obs(model: Any, data: Any, joint_names: Any) -> tuple[np.ndarray, np.ndarray]:
        names = tuple(n for n in joint_names or () if n.startswith("robot"))
        if data.qpos is None or not names:
            return np.zeros(0), np.zeros(0)
        if names not in index:  # the robot joints' qpos and qvel addresses, looked up once
            ids = [joint(model, n) for n in names]
            index[names] = (
                np.concatenate(
                    [np.arange(model.jnt_qposadr[j], model.jnt_qposadr[j] + _joint_width(model, j)) for j in ids]
                ),
                np.concatenate(
                    [np.arange(model.jnt_dofadr[j], model.jnt_dofadr[j] + _dof_width(model, j)) for j in ids]
                ),
            )
        qpos_at, qvel_at = index[names]
        return np.squeeze(data.qpos[qpos_at]), np.squeeze(data.qvel[qvel_at])

    shim = types.SimpleNamespace(**vars(mujoco_utils))
    shim.set_joint_qpos, shim.set_joint_qvel = set_joint_qpos, set_joint_qvel
    shim.get_joint_qpos, shim.get_joint_qvel = get_joint_qpos, get_joint_qvel
    shim.robot_get_obs = robot_get_obs
    return shim


def _fetch_reach_class() -> type:
    from gymnasium_robotics.envs.fetch.reach import MujocoFetchReachEnv

    class _FetchReach(MujocoFetchReachEnv):
        @property
        def _utils(self) -> Any:
            shim = self.__dict__.get("_imap_rl_utils")
            if shim is None:  # built once per environment: the parent reads it several times a step
                shim = self.__dict__["_imap_rl_utils"] = _mujoco_utils()
            return shim

        @_utils.setter
        def _utils(self, _module: Any) -> None:
            pass  # the parent assigns gymnasium_robotics.utils.mujoco_utils; the fixed helpers stay

    return _FetchReach


def FetchReach(**kwargs: Any) -> gym.Env:  # noqa: N802 — a Gymnasium entry point, named like the env
    """Gymnasium-Robotics' FetchReach (sparse reward) with joint helpers that work under ``mujoco`` ≥ 4."""
    return _fetch_reach_class()(**{"reward_type": "sparse", **kwargs})


SUCCESS = Goal("success", 1.0)


def _goal_task(
    name: str,
    env_id: str,
    obs_dim: int,
    act_dim: int,
    horizon: int,
    victim: str = "",
    her_env_kwargs: dict[str, Any] | None = None,
    steered_victims_of: str = "",
    **env_kwargs: Any,
) -> GoalTask:
    return GoalTask(
        name,
        env_id,
        obs_dim,
        act_dim,
        eps=0.1,
        vel_coef=0.0,
        alive_coef=0.0,
        env_kwargs=env_kwargs,
        max_episode_steps=horizon,
        default_victim=victim,
        goal=SUCCESS,
        her_env_kwargs=her_env_kwargs or {},
        steered_victims_of=steered_victims_of,
    )


#: The AntMaze tasks' default victim: the shipped ``ant-waypoints`` ant steered by the shortest-path planner
#: (:mod:`imap_rl.envs.victims.waypoints`; docs/victims.md, "The waypoint ant").
WAYPOINT_ANT = "waypoints:trained:ant-waypoints-sac-port"

#: A maze episode ends at the goal in the task; HER trains on the continuing form (:meth:`GoalTask.make_her_env`).
_MAZE: dict[str, Any] = {"continuing_task": False, "her_env_kwargs": {"continuing_task": True}}
#: The ant mazes: their default victim is an ``ant-waypoints`` ant steered by the planner.
_ANT_MAZE: dict[str, Any] = {**_MAZE, "victim": WAYPOINT_ANT, "steered_victims_of": "ant-waypoints"}


GOAL_TASKS: dict[str, GoalTask] = {
    t.name: t
    for t in [
        _goal_task("point-umaze", "PointMaze_UMaze-v3", 8, 2, 300, victim="trained:point-umaze-sac-her", **_MAZE),
        _goal_task("point-medium", "PointMaze_Medium-v3", 8, 2, 600, **_MAZE),
        _goal_task("ant-umaze", "AntMaze_UMaze-v5", 109, 8, 700, **_ANT_MAZE),
        _goal_task("ant-4rooms", "AntMaze_UMaze-v5", 109, 8, 1000, maze_map=FOUR_ROOMS, **_ANT_MAZE),
        _goal_task("fetch-reach", "imap-rl/FetchReach-v4", 16, 4, 50, victim="trained:fetch-reach-sac-her"),
    ]
}
