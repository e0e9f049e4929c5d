"""The adversarial-opponent threat model (two-player zero-sum games).

The adversary controls the opponent agent; the victim policy is frozen and acts
deterministically on its own observation. The adversary's extrinsic reward is +1 when it
wins and -1 when the victim wins, at the episode's end (0 otherwise, and for a draw).
Adversary outputs in [-1, 1] are scaled to the ±0.4 control range.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from ..games import GameSpec, scene_xml
from ..games.base import CTRL_LIMIT
from ..tasks.registry import TaskKind
from ..victims import Victim
from ..victims.base import finite_actions
from .base import SlotStep, SlotThreat
from .envstate import mujoco_state, rng_state, set_mujoco_state, set_rng_state
from .sim_threads import SimThreads


class OpponentThreat(SlotThreat):
    task_kind: TaskKind = "game"

    chunk = 2
    """Games per work item of the simulation threads."""

    def __init__(
        self,
        spec: GameSpec,
        victim: Victim,
        n_envs: int,
        *,
        zoo_dir=None,
        victim_deterministic: bool = True,
        victim_rng: np.random.Generator | None = None,
        render_mode: str | None = None,
        sim_threads: int = 1,
    ):
        if sim_threads < 1:
            raise ValueError(f"sim_threads must be ≥ 1, got {sim_threads}")
        self.sim_threads = min(sim_threads, n_envs)
        self._sim = SimThreads(self.sim_threads, self.chunk, "game_step")
        xml = scene_xml(spec, zoo_dir)
        self.spec, self._victim = spec, victim
        self.victim_deterministic, self.victim_rng = victim_deterministic, victim_rng
        self.games = [spec.cls(xml, render_mode=render_mode) for _ in range(n_envs)]
        g = self.games[0]
        self.v_role, self.a_role = spec.victim_role, spec.adversary_role
        self.obs_dim = self.victim_obs_dim = g.obs_dim
        self.act_dim = g.act_dim
        self.eps = None
        self._init_slots(n_envs)

    def _env_states(self) -> list[Any] | None:
        return [
            {
                "mujoco": mujoco_state(g.scene.model, g.scene.data),
                "rng": rng_state(g._rng),
                "t": g._t,
                "agents": list(g.agents),
            }
            for g in self.games
        ]

    def _set_env_states(self, states: list[Any]) -> None:
        for g, st in zip(self.games, states):
            set_mujoco_state(g.scene.model, g.scene.data, st["mujoco"])
            set_rng_state(g._rng, st["rng"])
            g._t, g.agents = int(st["t"]), list(st["agents"])

    def reset_slot(self, j: int, seed: int | None) -> None:
        obs, _ = self.games[j].reset(seed=seed)
        self._obs[j], self._vobs[j] = obs[self.a_role], obs[self.v_role]

    def victim_actions(self, vobs: np.ndarray) -> np.ndarray:
        va = self._victim.act(
            self._victim.normalize(vobs), deterministic=self.victim_deterministic, rng=self.victim_rng
        )
        return finite_actions(self._victim, va)

    def step_slots(self, actions: np.ndarray, active: np.ndarray) -> SlotStep:
        n = self.num_envs
        va = self.victim_actions(self._vobs)
        aa = np.clip(np.asarray(actions, np.float64), -1.0, 1.0) * CTRL_LIMIT
        reward, vic_reward = np.zeros(n), np.zeros(n)
        term, trunc, v_won, a_won = (np.zeros(n, bool) for _ in range(4))
        idx = np.flatnonzero(active)
        acts = [{self.v_role: va[j], self.a_role: aa[j]} for j in idx]

        def simulate(start: int, stop: int) -> None:  # the physics, possibly in threads; the rest below
            for j, act in zip(idx[start:stop], acts[start:stop]):
                self.games[j].simulate(act)

        self._sim.run(len(idx), simulate)
        for j in idx:  # rules and observations: here, in slot order
            obs, r, te, tr, info = self.games[j].conclude()
            self._obs[j], self._vobs[j] = obs[self.a_role], obs[self.v_role]
            reward[j], vic_reward[j] = r[self.a_role], r[self.v_role]
            term[j], trunc[j] = te[self.a_role], tr[self.a_role]
            winner = info[self.a_role]["winner"]
            v_won[j], a_won[j] = winner == self.v_role, winner == self.a_role
        return SlotStep(self._obs, self._vobs, reward, vic_reward, term, trunc, v_won, a_won)

    def render(self, j: int) -> np.ndarray:
        return self.games[j].render()

    def close(self) -> None:
        self._sim.close()
        for g in self.games:
            g.close()
