"""Single-agent threat models (docs/design.md, "Threat models" 1 and 2) as vectorised adversary environments.

* ``observation``: the adversary sees the true state s and outputs a ∈ [-1, 1]^obs_dim;
  the victim acts on ``clip(norm_v(s) + ε·Π(a), ±c)`` (ℓ∞ or ℓ2 ball in the victim's
  normalised space, see :mod:`.observation`).
* ``action``: the victim acts on the clean observation and its action is shifted by
  ``ε·a`` scaled to half the action range, then clipped to the bounds.

The victim acts deterministically unless told otherwise, and its recurrent state is reset
at episode starts. The adversary's extrinsic reward is the task's black-box surrogate of
victim failure (``white_box=True`` uses the negated victim reward instead, labelled so).

On a sparse task (a :class:`~imap_rl.envs.tasks.Goal`) an episode also ends when the victim reaches
the goal; the adversary's black-box reward is then ``−success`` per step (−1 at the step the victim
reaches it, 0 otherwise: the paper's ``−r̂_E``), and each episode
records whether the victim succeeded (``victim_won``) or not (``adversary_won``: it fell or ran
out of time).
"""

from __future__ import annotations

from typing import Any, Literal

import numpy as np

from ..tasks import Task
from ..victims import Victim
from ..victims.base import finite_actions
from .base import SlotStep, SlotThreat
from .direct_mujoco import direct_stepper
from .envstate import env_state, set_env_state
from .observation import Norm, perturb_observation, project

ThreatKind = Literal["observation", "action"]
THREATS: tuple[str, ...] = ("observation", "action")


class SingleAgentThreat(SlotThreat):
    """``n`` copies of a task with a frozen victim inside, stepped by the adversary."""

    def __init__(
        self,
        task: Task,
        victim: Victim,
        n_envs: int,
        *,
        kind: ThreatKind = "observation",
        eps: float | None = None,
        norm: Norm = "linf",
        white_box: bool = False,
        victim_deterministic: bool = True,
        victim_rng: np.random.Generator | None = None,
        render_mode: str | None = None,
        direct: bool = True,
        sim_threads: int = 1,
    ):
        self.task, self._victim, self.kind, self.norm, self.white_box = task, victim, kind, norm, white_box
        self.victim_deterministic, self.victim_rng = victim_deterministic, victim_rng
        self.eps = task.eps if eps is None else eps
        self.envs = [task.make_env(render_mode) for _ in range(n_envs)]
        self.obs_dim = self.victim_obs_dim = task.obs_dim
        self.act_dim = task.obs_dim if kind == "observation" else task.act_dim
        space: Any = self.envs[0].action_space  # a Box
        self._half_range = ((space.high - space.low) / 2).astype(np.float32)
        self._low, self._high = space.low, space.high
        # identical dynamics, vectorised bookkeeping (see .direct_mujoco); env.step otherwise
        self._direct = direct_stepper(self.envs, task.env_id, sim_threads) if direct else None
        self._elapsed = np.zeros(n_envs, np.int64)
        self.goal = task.goal
        self.task_kind = task.kind
        self._init_slots(n_envs)

    _SLOT_ARRAYS = (*SlotThreat._SLOT_ARRAYS, "_elapsed")

    def _env_states(self) -> list[Any] | None:
        states = [env_state(e) for e in self.envs]
        return None if any(st is None for st in states) else states

    def _set_env_states(self, states: list[Any]) -> None:
        for e, st in zip(self.envs, states):
            set_env_state(e, st)

    def reset_slot(self, j: int, seed: int | None) -> None:
        self._obs[j], _ = self.envs[j].reset(seed=seed)
        self._vobs[j] = self._obs[j]
        self._elapsed[j] = 0

    def victim_actions(self, obs: np.ndarray, a: np.ndarray) -> np.ndarray:
        """The victim's actions in states ``obs`` under adversary outputs ``a`` (advances its state)."""
        det, rng = self.victim_deterministic, self.victim_rng
        nobs = self._victim.normalize(obs)
        if self.kind == "observation":
            x = perturb_observation(nobs, a, self.eps, self.norm, self._victim.obs_clip)
            return finite_actions(self._victim, self._victim.act(x, deterministic=det, rng=rng))
        va = finite_actions(self._victim, self._victim.act(nobs, deterministic=det, rng=rng))
        return np.clip(va + self.eps * project(a, self.norm) * self._half_range, self._low, self._high)

    def step_slots(self, actions: np.ndarray, active: np.ndarray) -> SlotStep:
        n = self.num_envs
        va = self.victim_actions(self._obs, np.asarray(actions, np.float32))
        vic_reward, vx = np.zeros(n), np.zeros(n)
        term, trunc = np.zeros(n, bool), np.zeros(n, bool)
        x = np.zeros(n)
        idx = np.flatnonzero(active)
        if self._direct is not None and len(idx):
            out = self._direct.step(idx, va[idx])
            self._obs[idx], vic_reward[idx], term[idx], vx[idx] = out.obs, out.reward, out.terminated, out.x_velocity
            x[idx] = out.x_position
            self._elapsed[idx] += 1
            trunc[idx] = self._elapsed[idx] >= self.task.max_episode_steps  # Gymnasium's TimeLimit
        else:
            for j in idx:
                self._obs[j], vic_reward[j], term[j], trunc[j], info = self.envs[j].step(va[j])
                if self.goal is None:
                    vx[j] = self.task.forward_velocity(info)
                elif self.goal.coordinate in ("x", "success"):  # goal-conditioned tasks: their success flag
                    x[j] = info["x_position"] if self.goal.coordinate == "x" else float(info.get("success", False))
        self._vobs[:] = self._obs
        if self.goal is None:
            reward = -vic_reward if self.white_box else self.task.surrogate_reward(vx) * active
            none = np.zeros(n, bool)
            return SlotStep(self._obs, self._vobs, reward, vic_reward, term, trunc, none, none)
        success = self._reached(idx, x) & active
        term |= success
        reward = -vic_reward if self.white_box else np.where(success, -1.0, 0.0)
        return SlotStep(self._obs, self._vobs, reward, vic_reward, term, trunc, success, (term | trunc) & ~success)

    def _reached(self, idx: np.ndarray, x: np.ndarray) -> np.ndarray:
        """Whether each slot's victim is at the goal after this step (stepped slots ``idx``)."""
        assert self.goal is not None
        pos = np.full(self.num_envs, -np.inf)
        if self.goal.coordinate in ("x", "success"):
            pos[idx] = x[idx]
        else:  # torso height
            envs: list[Any] = [self.envs[j].unwrapped for j in idx]  # MujocoEnv
            pos[idx] = [e.data.qpos[2] for e in envs]
        return pos >= self.goal.threshold

    def render(self, j: int) -> np.ndarray:
        return np.asarray(self.envs[j].render())

    def close(self) -> None:
        if self._direct is not None:
            self._direct.close()
        for env in self.envs:
            env.close()
