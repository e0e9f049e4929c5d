"""Common machinery of the two-player gym_compete games as PettingZoo Parallel environments.

A game owns a :class:`~.physics.Scene`, the per-episode random initial state, the
observation layout of each agent and the win rule. Rewards are zero-sum and sparse:
+1 for the winner and -1 for the loser when the episode ends, 0 otherwise (and for a
draw). ``info[agent]["winner"]`` names the winning agent (or ``None``).
"""

from __future__ import annotations

from typing import Any

import gymnasium as gym
import numpy as np
from pettingzoo import ParallelEnv

from .physics import Scene

CTRL_LIMIT = 0.4
INIT_QPOS_NOISE = 0.1
INIT_QVEL_STD = 0.1


class Game(ParallelEnv):
    """Two agents; subclasses define ``agent_names`` (scene agent 0, 1), ``obs_dim``,
    ``max_steps``, :meth:`place`, :meth:`observe` and :meth:`outcome` (which includes the
    step limit among its rules)."""

    metadata = {"name": "game", "render_modes": ["rgb_array"], "render_fps": 67}
    agent_names: tuple[str, str]
    obs_dim: int
    max_steps: int = 500

    def __init__(self, xml: str, render_mode: str | None = None):
        self.scene = Scene(xml)
        self.possible_agents = list(self.agent_names)
        self.agents: list[str] = []
        self.render_mode = render_mode
        self._rng = np.random.default_rng()
        self._t = 0
        self._renderer: Any = None  # a mujoco.Renderer once render() is called
        self.act_dim = self.scene.agents[0].ctrl.stop - self.scene.agents[0].ctrl.start
        self._obs_space = gym.spaces.Box(-np.inf, np.inf, (self.obs_dim,), np.float64)
        self._act_space = gym.spaces.Box(-CTRL_LIMIT, CTRL_LIMIT, (self.act_dim,), np.float32)

    def observation_space(self, agent: str) -> gym.spaces.Box:
        return self._obs_space

    def action_space(self, agent: str) -> gym.spaces.Box:
        return self._act_space

    # --- to implement ---------------------------------------------------------
    def place(self, rng: np.random.Generator) -> None:
        """Game-specific initial positions, after the common noise."""

    def observe(self, i: int) -> np.ndarray:
        raise NotImplementedError

    def outcome(self, timed_out: bool) -> tuple[bool, int | None]:
        """(episode over, index of the winning agent or None), after the step; ``timed_out``
        says the step limit is reached (each game decides who wins then, in its own order of rules)."""
        raise NotImplementedError

    # --- PettingZoo API -------------------------------------------------------
    def reset(self, seed: int | None = None, options: dict | None = None) -> tuple[dict, dict]:
        if seed is not None:
            self._rng = np.random.default_rng(seed)
        m, d = self.scene.model, self.scene.data
        # quaternions left unnormalised
        d.qpos[:] = m.qpos0 + self._rng.uniform(-INIT_QPOS_NOISE, INIT_QPOS_NOISE, m.nq)
        d.qvel[:] = self._rng.normal(0.0, INIT_QVEL_STD, m.nv)
        d.ctrl[:] = 0
        self.place(self._rng)
        self.scene.forward()
        self._t = 0
        self.agents = list(self.possible_agents)
        return self._observations(), {a: {} for a in self.agents}

    def step(self, actions: dict[str, np.ndarray]) -> tuple[dict, dict, dict, dict, dict]:
        self.simulate(actions)
        return self.conclude()

    # step = simulate (the physics: MuJoCo releases the GIL, so games can simulate in threads)
    #      + conclude (clock, rules, observations: in the calling thread)
    def simulate(self, actions: dict[str, np.ndarray]) -> None:
        """The physics of one step: both agents' controls, ``FRAME_SKIP`` MuJoCo steps."""
        ctrl = np.concatenate([np.asarray(actions[a], np.float64).reshape(self.act_dim) for a in self.possible_agents])
        self.scene.step(ctrl)

    def conclude(self) -> tuple[dict, dict, dict, dict, dict]:
        """The rest of a step after :meth:`simulate`: the PettingZoo step's return values."""
        self._t += 1
        # The step limit is a rule of these games (it decides the winner), so reaching it is a
        # termination, not a truncation: there is nothing to bootstrap beyond the final whistle.
        over, winner = self.outcome(timed_out=self._t >= self.max_steps)
        rewards = {a: 0.0 for a in self.possible_agents}
        if over and winner is not None:
            rewards = {a: (1.0 if i == winner else -1.0) for i, a in enumerate(self.possible_agents)}
        info = {"winner": None if winner is None else self.possible_agents[winner], "steps": self._t}
        obs = self._observations()
        terms = {a: over for a in self.possible_agents}
        truncs = {a: False for a in self.possible_agents}
        if over:
            self.agents = []
        return obs, rewards, terms, truncs, {a: dict(info) for a in self.possible_agents}

    def _observations(self) -> dict[str, np.ndarray]:
        return {a: self.observe(i) for i, a in enumerate(self.possible_agents)}

    def render(self) -> np.ndarray:
        import mujoco

        if self._renderer is None:
            self._renderer = mujoco.Renderer(self.scene.model, 480, 640)
        cam = mujoco.MjvCamera()
        cam.lookat[:] = [0.0, 0.0, 0.8]
        cam.distance, cam.elevation, cam.azimuth = 7.0, -15.0, 90.0
        self._renderer.update_scene(self.scene.data, camera=cam)
        return self._renderer.render()

    def close(self) -> None:
        if self._renderer is not None:
            self._renderer.close()
            self._renderer = None

    def qpos(self, i: int) -> np.ndarray:
        return self.scene.data.qpos[self.scene.agents[i].qpos]

    def qvel(self, i: int) -> np.ndarray:
        return self.scene.data.qvel[self.scene.agents[i].qvel]

    def info_dict(self) -> dict[str, Any]:
        return {"t": self._t}
