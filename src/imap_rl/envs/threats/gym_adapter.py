"""One slot of a threat model as a plain Gymnasium environment for the adversary.

This is how a Stable-Baselines3 user would run SA-RL on our threat models
(``DummyVecEnv([lambda: AdversaryEnv(...)] * n)``); ``benchmarks/throughput.py`` uses
it as the reference the attack trainer is compared with.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

import gymnasium as gym
import numpy as np

from .base import SlotThreat


class AdversaryEnv(gym.Env):
    """The adversary's MDP: observation = the state it sees, action in [-1, 1]^act_dim, reward = r_ex."""

    def __init__(self, make_threat: Callable[[], SlotThreat]):
        self.threat = make_threat()
        assert self.threat.num_envs == 1, "AdversaryEnv wraps a one-slot threat"
        self.observation_space = gym.spaces.Box(-np.inf, np.inf, (self.threat.obs_dim,), np.float32)
        self.action_space = gym.spaces.Box(-1.0, 1.0, (self.threat.act_dim,), np.float32)
        self._all = np.ones(1, bool)

    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None) -> tuple[np.ndarray, dict]:
        super().reset(seed=seed)
        self.threat.reset_slot(0, seed)
        self.threat.begin_episodes(self._all)
        return self.threat.obs[0].copy(), {}

    def step(self, action: np.ndarray) -> tuple[np.ndarray, float, bool, bool, dict]:
        out = self.threat.step_slots(np.asarray(action, np.float32)[None], self._all)
        return (
            out.obs[0].copy(),
            float(out.reward[0]),
            bool(out.terminated[0]),
            bool(out.truncated[0]),
            {"victim_reward": float(out.victim_reward[0])},
        )

    def close(self) -> None:
        self.threat.close()
