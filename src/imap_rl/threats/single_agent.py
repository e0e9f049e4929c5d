"""Single-agent threat models (SPEC "Threat models" 1 and 2) as vectorised adversary environments.

* ``observation``: the adversary sees the true state s and outputs a ∈ [-1, 1]^obs_dim;
  the victim acts on ``clip(norm_v(s) + ε·Π(a), ±c)`` (ℓ∞ or ℓ2 ball in the victim's
  normalised space, see :mod:`.observation`).
* ``action``: the victim acts on the clean observation and its action is shifted by
  ``ε·a`` scaled to half the action range, then clipped to the bounds.

The victim always acts deterministically and its recurrent state is reset at episode
starts. The adversary's extrinsic reward is the task's black-box surrogate of victim
failure (``white_box=True`` uses the negated victim reward instead, labelled as such).
"""
from __future__ import annotations

from typing import Literal

import numpy as np

from ..tasks import Task
from ..victims import Victim
from .base import EpisodeRecord, StepBatch
from .observation import Norm, perturb_observation, project

ThreatKind = Literal["observation", "action"]
THREATS: tuple[str, ...] = ("observation", "action")


class SingleAgentThreat:
    """``n`` copies of a task with a frozen victim inside, stepped by the adversary."""

    def __init__(self, task: Task, victim: Victim, n_envs: int, *, kind: ThreatKind = "observation",
                 eps: float | None = None, norm: Norm = "linf", white_box: bool = False):
        self.task, self.victim, self.kind, self.norm, self.white_box = task, victim, kind, norm, white_box
        self.eps = task.eps if eps is None else eps
        self.num_envs = n_envs
        self.envs = [task.make_env() for _ in range(n_envs)]
        self.obs_dim = self.victim_obs_dim = task.obs_dim
        self.act_dim = task.obs_dim if kind == "observation" else task.act_dim
        space = self.envs[0].action_space
        self._half_range = ((space.high - space.low) / 2).astype(np.float32)
        self._low, self._high = space.low, space.high
        self._obs = np.zeros((n_envs, task.obs_dim))
        self._start = np.zeros_like(self._obs)
        self._ep_victim = np.zeros(n_envs)
        self._ep_adv = np.zeros(n_envs)
        self._ep_len = np.zeros(n_envs, np.int64)

    def reset(self, seed: int) -> np.ndarray:
        for j, env in enumerate(self.envs):
            self._obs[j], _ = env.reset(seed=seed + j)
        self._start[:] = self._obs
        self._ep_victim[:] = self._ep_adv[:] = 0
        self._ep_len[:] = 0
        self.victim.reset(np.ones(self.num_envs, bool))
        return self._obs.astype(np.float32)

    def victim_actions(self, obs: np.ndarray, a: np.ndarray, deterministic: bool = True,
                       rng: np.random.Generator | None = None) -> np.ndarray:
        """The victim's actions in states ``obs`` under adversary outputs ``a`` (advances its state)."""
        nobs = self.victim.normalize(obs)
        if self.kind == "observation":
            x = perturb_observation(nobs, a, self.eps, self.norm, self.victim.obs_clip)
            return self.victim.act(x, deterministic=deterministic, rng=rng)
        va = self.victim.act(nobs, deterministic=deterministic, rng=rng)
        return np.clip(va + self.eps * project(a, self.norm) * self._half_range, self._low, self._high)

    def step(self, actions: np.ndarray) -> StepBatch:
        n = self.num_envs
        va = self.victim_actions(self._obs, np.asarray(actions, np.float32))
        next_obs = np.empty_like(self._obs)
        vic_reward = np.empty(n)
        vx = np.empty(n)
        term = np.zeros(n, bool)
        trunc = np.zeros(n, bool)
        for j, env in enumerate(self.envs):
            next_obs[j], vic_reward[j], term[j], trunc[j], info = env.step(va[j])
            vx[j] = self.task.forward_velocity(info)
        reward = -vic_reward if self.white_box else self.task.surrogate_reward(vx)
        self._ep_victim += vic_reward
        self._ep_adv += reward
        self._ep_len += 1
        done = term | trunc
        batch = StepBatch(obs=next_obs.astype(np.float32), next_obs=next_obs.astype(np.float32),
                          victim_next_obs=next_obs.astype(np.float32), victim_start_obs=self._start.astype(np.float32),
                          reward=reward.astype(np.float32), terminated=term, truncated=trunc)
        self._obs = next_obs
        if done.any():
            self._obs = next_obs.copy()
            for j in np.flatnonzero(done):
                batch.episodes.append(EpisodeRecord(float(self._ep_victim[j]), int(self._ep_len[j]), float(self._ep_adv[j])))
                self._obs[j], _ = self.envs[j].reset()
                self._start[j] = self._obs[j]
                self._ep_victim[j] = self._ep_adv[j] = 0
                self._ep_len[j] = 0
            self.victim.reset(done)
            batch.obs = self._obs.astype(np.float32)
        return batch

    def close(self) -> None:
        for env in self.envs:
            env.close()
