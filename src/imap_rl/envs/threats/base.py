"""What every threat model gives the trainer: a vectorised environment seen by the adversary.

The trainer only knows :class:`ThreatEnv`; the observation and action perturbations
(single agent) and the adversarial opponent (two-player games) all implement it, so one
PPO trainer and one evaluation loop serve every threat model.

:class:`SlotThreat` implements the auto-resetting ``step`` on top of two slot-level
primitives (``reset_slot``, ``step_slots``) that a concrete threat provides; evaluation
uses the same primitives to run seeded episodes.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any, Protocol

import numpy as np

from ..tasks.registry import TaskKind
from .envstate import recurrent_state, rng_state, set_recurrent_state, set_rng_state


@dataclass
class EpisodeRecord:
    """One finished episode, from the victim's point of view."""

    victim_return: float
    """Sum of the victim's own environment reward (monitoring only; the adversary never sees it)."""
    length: int
    adversary_return: float
    """Sum of the adversary's extrinsic reward."""
    success: bool | None = None
    """Victim success in success tasks (sparse tasks: it reached the goal; games: it won)."""
    adversary_won: bool | None = None
    """Success tasks: the adversary succeeded (games: it won; sparse tasks: the victim did not reach the
    goal). ASR counts these."""


@dataclass
class StepBatch:
    obs: np.ndarray
    """(n, obs_dim) adversary observations to act on next (after auto-reset where done)."""
    next_obs: np.ndarray
    """(n, obs_dim) true next observations s_{t+1}, before any reset (bonuses, bootstrapping)."""
    victim_next_obs: np.ndarray
    """(n, victim_obs_dim) the victim's own view of s_{t+1} (risk bonus, multi-agent bonuses)."""
    victim_start_obs: np.ndarray
    """(n, victim_obs_dim) the victim's view of the first state of the episode this step belongs to."""
    reward: np.ndarray
    """(n,) adversary extrinsic reward (black-box surrogate unless white-box was asked for)."""
    terminated: np.ndarray
    truncated: np.ndarray
    episodes: list[EpisodeRecord] = field(default_factory=list)


@dataclass
class SlotStep:
    """Result of stepping some slots: arrays over all n slots (stale where not stepped)."""

    obs: np.ndarray  # adversary observations after the step
    victim_obs: np.ndarray
    reward: np.ndarray  # adversary extrinsic reward
    victim_reward: np.ndarray
    terminated: np.ndarray
    truncated: np.ndarray
    victim_won: np.ndarray  # success tasks, at episode ends; False elsewhere
    adversary_won: np.ndarray


class ThreatEnv(Protocol):
    num_envs: int
    obs_dim: int
    act_dim: int
    victim_obs_dim: int
    task_kind: TaskKind
    """The task's kind: ``success`` and ``game`` episodes record who succeeded (``victim_won``, ``adversary_won``)."""

    @property
    def victim(self) -> Any:
        """The victim under attack (its ``description``; its ``files`` where it was loaded from files)."""

    def reset(self, seed: int) -> np.ndarray:
        """Start all environments; env j is seeded with ``seed + j``. Returns adversary observations."""

    def step(self, actions: np.ndarray) -> StepBatch:
        """Apply adversary actions in [-1, 1]^act_dim; finished episodes restart automatically."""

    def close(self) -> None: ...


class SlotThreat:
    """Auto-resetting vector env built from ``reset_slot`` and ``step_slots`` of a subclass."""

    num_envs: int
    obs_dim: int
    act_dim: int
    victim_obs_dim: int
    task_kind: TaskKind = "dense"

    @property
    def is_game(self) -> bool:
        return self.task_kind == "game"

    @property
    def success_task(self) -> bool:
        """Episodes end in success or failure (games, sparse tasks): each records who succeeded."""
        return self.task_kind != "dense"

    _victim: Any  # the Victim under attack (set by the subclass)

    def _init_slots(self, n: int) -> None:
        self.num_envs = n
        self._obs = np.zeros((n, self.obs_dim), np.float32)
        self._vobs = np.zeros((n, self.victim_obs_dim), np.float32)
        self._vstart = np.zeros_like(self._vobs)
        self._ep = np.zeros((3, n))  # victim return, adversary return, length

    def reset_slot(self, j: int, seed: int | None) -> None:
        """Start a new episode in slot ``j`` (seeded if given); fills ``_obs[j]`` and ``_vobs[j]``."""
        raise NotImplementedError

    def step_slots(self, actions: np.ndarray, active: np.ndarray) -> SlotStep:
        raise NotImplementedError

    def render(self, j: int) -> np.ndarray:
        """An RGB frame of slot ``j`` (threats built with ``render_mode="rgb_array"``)."""
        raise NotImplementedError

    def close(self) -> None:
        raise NotImplementedError

    @property
    def victim(self) -> Any:
        return self._victim

    @property
    def obs(self) -> np.ndarray:
        """Current adversary observations of all slots."""
        return self._obs

    def begin_episodes(self, mask: np.ndarray) -> None:
        """Bookkeeping after ``reset_slot`` for the slots in ``mask`` (victim recurrent state, s_0)."""
        self._vstart[mask] = self._vobs[mask]
        self._ep[:, mask] = 0
        self._victim.reset(mask)

    _SLOT_ARRAYS: tuple[str, ...] = ("_obs", "_vobs", "_vstart", "_ep")

    def _env_states(self) -> list[Any] | None:
        """Each environment's own state (:mod:`.envstate`), or ``None`` if one cannot be read."""
        return None

    def _set_env_states(self, states: list[Any]) -> None:
        raise NotImplementedError

    def get_state(self) -> dict[str, Any] | None:
        """Everything the next ``step`` depends on — the slots, their episodes so far, the victim's memory,
        the environments' physics and random generators — for an exact resume; ``None`` if some part
        cannot be read (the trainer then restarts the environments on resume)."""
        envs, victim = self._env_states(), recurrent_state(self._victim)
        if envs is None or victim is None:
            return None
        return {
            "slots": {k: getattr(self, k).copy() for k in self._SLOT_ARRAYS},
            "envs": envs,
            "victim": victim,
            "victim_rng": rng_state(getattr(self, "victim_rng", None)),
        }

    def set_state(self, d: dict[str, Any]) -> None:
        """Restore :meth:`get_state` (into a threat built with the same task, victim and number of envs)."""
        if len(d["envs"]) != self.num_envs:
            raise ValueError(f"the state holds {len(d['envs'])} environments, this threat {self.num_envs}")
        self._set_env_states(d["envs"])
        for k, v in d["slots"].items():
            getattr(self, k)[...] = v
        self._victim.reset(np.ones(self.num_envs, bool))  # sized for this batch, then overwritten
        set_recurrent_state(self._victim, d["victim"])
        set_rng_state(getattr(self, "victim_rng", None), d["victim_rng"])

    def reset(self, seed: int) -> np.ndarray:
        for j in range(self.num_envs):
            self.reset_slot(j, seed + j)
        self.begin_episodes(np.ones(self.num_envs, bool))
        return self._obs.copy()

    def step(self, actions: np.ndarray) -> StepBatch:
        out = self.step_slots(actions, np.ones(self.num_envs, bool))
        self._ep += np.stack([out.victim_reward, out.reward, np.ones(self.num_envs)])
        batch = StepBatch(
            obs=out.obs.copy(),
            next_obs=out.obs.copy(),
            victim_next_obs=out.victim_obs.copy(),
            victim_start_obs=self._vstart.copy(),
            reward=out.reward.astype(np.float32),
            terminated=out.terminated.copy(),
            truncated=out.truncated.copy(),
        )
        done = out.terminated | out.truncated
        if done.any():
            for j in np.flatnonzero(done):
                batch.episodes.append(
                    EpisodeRecord(
                        float(self._ep[0, j]),
                        int(self._ep[2, j]),
                        float(self._ep[1, j]),
                        success=bool(out.victim_won[j]) if self.success_task else None,
                        adversary_won=bool(out.adversary_won[j]) if self.success_task else None,
                    )
                )
                self.reset_slot(int(j), None)
            self.begin_episodes(done)
            batch.obs = self._obs.copy()
        return batch
