"""Direct stepping of the Gymnasium v4 MuJoCo tasks, vectorised over environments.

Gymnasium's ``env.step`` spends about as long in Python (wrappers, ``is_healthy`` twice,
``state_vector``, ``_get_obs``) as MuJoCo spends simulating (docs/performance.md). This
module steps the same ``MjModel``/``MjData`` of the Gymnasium environments with the same
calls (``data.ctrl[:] = a``; ``mj_step(nstep=frame_skip)``; ``mj_rnePostConstraint``) and
computes the observation, reward, termination and forward velocity of every environment
at once in numpy, with the formulas and constants of the v4 environments (read from the
environment objects). Dynamics and results are identical — tests compare every step with
``env.step`` bit for bit. Resets, seeding and rendering stay with the Gymnasium objects.

With ``threads > 1`` the MuJoCo calls run in the calling thread and ``threads - 1`` helper
threads (the bindings release the GIL inside ``mj_step``), which take small chunks of
environments from one queue until none is left; this uses several cores without worker
processes, and since the environments are independent the results do not change.

Only the four tasks of the paper (Hopper, Walker2d, HalfCheetah, Ant v4) are handled;
:func:`direct_stepper` returns ``None`` for anything else and the caller keeps ``env.step``.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import gymnasium as gym
import mujoco
import numpy as np

from .sim_threads import SimThreads


@dataclass
class DirectStep:
    obs: np.ndarray  # (m, obs_dim) float64
    reward: np.ndarray  # (m,) the task's reward
    terminated: np.ndarray  # (m,) bool
    x_velocity: np.ndarray  # (m,)
    x_position: np.ndarray  # (m,) Gymnasium's info["x_position"] after the step


class DirectStepper:
    """Steps a subset of ``envs`` (all of one v4 task) with vectorised bookkeeping."""

    KINDS = ("Hopper", "Walker2d", "HalfCheetah", "Ant")
    chunk = 2
    """Environments per work item of the MuJoCo threads."""

    def __init__(self, envs: list[gym.Env], kind: str, threads: int = 1):
        self.kind = kind
        self.threads = max(1, min(threads, len(envs)))
        self._sim = SimThreads(self.threads, self.chunk, "mj_step")
        self.u: list[Any] = [e.unwrapped for e in envs]  # MujocoEnv: model, data, frame_skip, dt
        u0 = self.u[0]
        self.model = u0.model
        self.frame_skip, self.dt = u0.frame_skip, u0.dt
        self.p = {
            k: getattr(u0, k)
            for k in vars(u0)
            if k.startswith("_") and not k.startswith("__") and isinstance(getattr(u0, k), (bool, int, float, tuple))
        }
        if not self.p.get("_exclude_current_positions_from_observation", True):
            raise ValueError("direct stepping needs the default observation (positions excluded)")
        if kind == "Ant":
            if not self.p["_use_contact_forces"]:
                raise ValueError("direct stepping of Ant is implemented for use_contact_forces=True")
            self._torso = self.model.body("torso").id

    def _xy(self, datas: list[mujoco.MjData]) -> np.ndarray:
        if self.kind == "Ant":
            return np.array([d.xpos[self._torso, :2] for d in datas])
        return np.array([d.qpos[0] for d in datas])

    def step(self, idx: np.ndarray, actions: np.ndarray) -> DirectStep:
        """Step environments ``idx`` with ``actions`` (one row per index)."""
        datas = [self.u[j].data for j in idx]
        before = self._xy(datas)
        self._sim.run(len(datas), lambda a, b: self._simulate(datas[a:b], actions[a:b]))
        after = self._xy(datas)
        vel = (after - before) / self.dt
        qpos = np.array([d.qpos for d in datas])
        qvel = np.array([d.qvel for d in datas])
        p = self.p
        ctrl_cost = p["_ctrl_cost_weight"] * np.sum(np.square(actions), axis=1)
        if self.kind == "Ant":
            vx = vel[:, 0]
            contact = np.clip(np.array([d.cfrc_ext for d in datas]), *p["_contact_force_range"])
            state = np.concatenate([qpos, qvel], axis=1)
            lo, hi = p["_healthy_z_range"]
            healthy = np.isfinite(state).all(1) & (lo <= qpos[:, 2]) & (qpos[:, 2] <= hi)
            healthy_reward = self._healthy_reward(healthy)
            contact_cost = p["_contact_cost_weight"] * np.sum(np.square(contact).reshape(len(idx), -1), axis=1)
            reward = (vx + healthy_reward) - (ctrl_cost + contact_cost)
            obs = np.concatenate([qpos[:, 2:], qvel, contact.reshape(len(idx), -1)], axis=1)
            return DirectStep(obs, reward, self._terminated(healthy), vx, after[:, 0])
        vx = vel
        forward = p["_forward_reward_weight"] * vx
        if self.kind == "HalfCheetah":
            obs = np.concatenate([qpos[:, 1:], qvel], axis=1)
            return DirectStep(obs, forward - ctrl_cost, np.zeros(len(idx), bool), vx, after)
        z, angle = qpos[:, 1], qpos[:, 2]
        (zlo, zhi), (alo, ahi) = p["_healthy_z_range"], p["_healthy_angle_range"]
        healthy = (zlo < z) & (z < zhi) & (alo < angle) & (angle < ahi)
        if self.kind == "Hopper":
            slo, shi = p["_healthy_state_range"]
            state = np.concatenate([qpos, qvel], axis=1)[:, 2:]
            healthy &= np.all((slo < state) & (state < shi), axis=1)
        obs = np.concatenate([qpos[:, 1:], np.clip(qvel, -10, 10)], axis=1)
        reward = (forward + self._healthy_reward(healthy)) - ctrl_cost
        return DirectStep(obs, reward, self._terminated(healthy), vx, after)

    def _simulate(self, datas: list[mujoco.MjData], actions: np.ndarray) -> None:
        model, fs = self.model, self.frame_skip
        for d, a in zip(datas, actions):
            d.ctrl[:] = a
            mujoco.mj_step(model, d, nstep=fs)
            mujoco.mj_rnePostConstraint(model, d)

    def close(self) -> None:
        self._sim.close()

    def _healthy_reward(self, healthy: np.ndarray) -> np.ndarray:
        return (healthy | self.p["_terminate_when_unhealthy"]).astype(np.float64) * self.p["_healthy_reward"]

    def _terminated(self, healthy: np.ndarray) -> np.ndarray:
        return ~healthy if self.p["_terminate_when_unhealthy"] else np.zeros(len(healthy), bool)


def direct_stepper(envs: list[gym.Env], env_id: str, threads: int = 1) -> DirectStepper | None:
    """A :class:`DirectStepper` for a v4 task of the paper, else ``None``."""
    kind, _, version = env_id.partition("-")
    if version != "v4" or kind not in DirectStepper.KINDS or envs[0].render_mode == "human":
        return None
    return DirectStepper(envs, kind, threads)
