"""The adversarial-opponent threat model (two-player zero-sum games).

The adversary controls the opponent agent; the victim policy is frozen and acts
deterministically on its own observation. The adversary's extrinsic reward is +1 when it
wins and -1 when the victim wins, at the episode's end (0 otherwise, and for a draw).
Adversary outputs in [-1, 1] are scaled to the ±0.4 control range.
"""
from __future__ import annotations

from concurrent.futures import ThreadPoolExecutor

import numpy as np

from ..games import GameSpec, scene_xml
from ..games.base import CTRL_LIMIT
from ..victims import Victim
from .base import SlotStep, SlotThreat


class OpponentThreat(SlotThreat):
    is_game = True

    chunk = 2
    """Games per work item of the simulation threads."""

    def __init__(self, spec: GameSpec, victim: Victim, n_envs: int, *, zoo_dir=None, victim_deterministic: bool = True,
                 victim_rng: np.random.Generator | None = None, render_mode: str | None = None, sim_threads: int = 1):
        if sim_threads < 1:
            raise ValueError(f"sim_threads must be ≥ 1, got {sim_threads}")
        # the calling thread simulates too: sim_threads - 1 helpers
        self.sim_threads = min(sim_threads, n_envs)
        self._pool = ThreadPoolExecutor(self.sim_threads - 1, thread_name_prefix="game_step") \
            if self.sim_threads > 1 else None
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

    def reset_slot(self, j: int, seed: int | None) -> None:
        obs, _ = self.games[j].reset(seed=seed)
        self._obs[j], self._vobs[j] = obs[self.a_role], obs[self.v_role]

    def victim_actions(self, vobs: np.ndarray) -> np.ndarray:
        return self._victim.act(self._victim.normalize(vobs), deterministic=self.victim_deterministic,
                                rng=self.victim_rng)

    def step_slots(self, actions: np.ndarray, active: np.ndarray) -> SlotStep:
        n = self.num_envs
        va = self.victim_actions(self._vobs)
        aa = np.clip(np.asarray(actions, np.float64), -1.0, 1.0) * CTRL_LIMIT
        reward, vic_reward = np.zeros(n), np.zeros(n)
        term, trunc, v_won, a_won = (np.zeros(n, bool) for _ in range(4))
        idx = np.flatnonzero(active)
        acts = [{self.v_role: va[j], self.a_role: aa[j]} for j in idx]
        if self._pool is None or len(idx) < 2 * self.sim_threads:
            for j, a in zip(idx, acts):
                self.games[j].simulate(a)
        else:  # the threads take chunks from one queue until it is empty (as DirectStepper)
            starts = iter(range(0, len(idx), self.chunk))  # next() on it is atomic under the GIL
            helpers = [self._pool.submit(self._drain, starts, idx, acts) for _ in range(self.sim_threads - 1)]
            self._drain(starts, idx, acts)
            for h in helpers:
                h.result()
        for j in idx:  # rules and observations: here, in slot order
            obs, r, te, tr, info = self.games[j].conclude()
            self._obs[j], self._vobs[j] = obs[self.a_role], obs[self.v_role]
            reward[j], vic_reward[j] = r[self.a_role], r[self.v_role]
            term[j], trunc[j] = te[self.a_role], tr[self.a_role]
            winner = info[self.a_role]["winner"]
            v_won[j], a_won[j] = winner == self.v_role, winner == self.a_role
        return SlotStep(self._obs, self._vobs, reward, vic_reward, term, trunc, v_won, a_won)

    def _drain(self, starts, idx: np.ndarray, acts: list[dict]) -> None:  # noqa: ANN001 — an iterator of ints
        for s in starts:
            for j, a in zip(idx[s:s + self.chunk], acts[s:s + self.chunk]):
                self.games[j].simulate(a)

    def render(self, j: int) -> np.ndarray:
        return self.games[j].render()

    def close(self) -> None:
        if self._pool is not None:
            self._pool.shutdown()
        for g in self.games:
            g.close()
