"""Exact environment state for checkpoints, so that a resumed attack continues bit for bit.

A checkpoint is taken between two updates, with every environment somewhere inside an episode.
What the next step depends on is saved and restored here:

* MuJoCo: the integration state (``mj_getState`` with ``mjSTATE_INTEGRATION``: time, qpos, qvel,
  act, warm start, controls, applied forces, mocap, equality flags, plugin and user data), plus the
  derived arrays that are read *before* the next ``mj_step`` recomputes them (body positions for
  the forward-progress reward, contact forces);
* the random generators that draw the next reset (Gymnasium's ``np_random``, the games' own);
* Gymnasium's ``TimeLimit`` counter;
* a recurrent victim's (h, c) state (:func:`recurrent_state`).

A state that cannot be read (an environment that is not MuJoCo, a victim of unknown kind) makes
:func:`env_state` / :func:`recurrent_state` return ``None``; the trainer then restarts the
environments on resume, as it always may.
"""

from __future__ import annotations

from typing import Any

import gymnasium as gym
import mujoco
import numpy as np

_SPEC = mujoco.mjtState.mjSTATE_INTEGRATION
_DERIVED = ("xpos", "cfrc_ext")


def mujoco_state(model: mujoco.MjModel, data: mujoco.MjData) -> dict[str, np.ndarray]:
    state = np.empty(mujoco.mj_stateSize(model, _SPEC))
    mujoco.mj_getState(model, data, state, _SPEC)
    return {"integration": state, **{k: getattr(data, k).copy() for k in _DERIVED}}


def set_mujoco_state(model: mujoco.MjModel, data: mujoco.MjData, d: dict[str, np.ndarray]) -> None:
    mujoco.mj_setState(model, data, np.asarray(d["integration"], np.float64), _SPEC)
    for k in _DERIVED:
        getattr(data, k)[:] = d[k]


def rng_state(rng: np.random.Generator | None) -> dict[str, Any] | None:
    return None if rng is None else dict(rng.bit_generator.state)


def set_rng_state(rng: np.random.Generator | None, state: dict[str, Any] | None) -> None:
    if rng is not None and state is not None:
        rng.bit_generator.state = state


def _time_limit(env: gym.Env) -> gym.wrappers.TimeLimit | None:
    e: Any = env
    while e is not None:
        if isinstance(e, gym.wrappers.TimeLimit):
            return e
        e = getattr(e, "env", None)
    return None


def env_state(env: gym.Env) -> dict[str, Any] | None:
    """The state of a Gymnasium MuJoCo environment (after its first reset), or ``None`` for other kinds."""
    u = env.unwrapped
    if not (hasattr(u, "model") and hasattr(u, "data") and isinstance(u.data, mujoco.MjData)):
        return None
    if hasattr(u, "goal"):  # goal-conditioned (Gymnasium-Robotics): the goal lives outside MuJoCo's state
        return None
    limit = _time_limit(env)
    return {
        "mujoco": mujoco_state(u.model, u.data),
        "np_random": rng_state(u.np_random),
        "elapsed": None if limit is None else limit._elapsed_steps,
    }


def set_env_state(env: gym.Env, d: dict[str, Any]) -> None:
    """Restore :func:`env_state` into ``env`` (a fresh environment of the same task is reset first, so that
    Gymnasium's wrappers accept the next ``step``)."""
    env.reset(seed=0)
    u: Any = env.unwrapped  # a MujocoEnv
    set_mujoco_state(u.model, u.data, d["mujoco"])
    set_rng_state(u.np_random, d["np_random"])
    limit = _time_limit(env)
    if limit is not None and d["elapsed"] is not None:
        limit._elapsed_steps = d["elapsed"]


def recurrent_state(victim: Any) -> dict[str, np.ndarray] | None:
    """A victim's per-environment memory: (h, c) of an LSTM victim, nothing for a feed-forward one,
    ``None`` for a victim whose memory this project cannot see (a user's own :class:`Victim` class)."""
    from ..victims.base import LstmState, MlpVictim
    from ..victims.scripted import CallableVictim

    state = getattr(victim, "state", None)
    if isinstance(state, LstmState):
        return {"h": state.h.copy(), "c": state.c.copy()}
    if isinstance(victim, (MlpVictim, CallableVictim)):
        return {}
    return None


def set_recurrent_state(victim: Any, d: dict[str, np.ndarray]) -> None:
    if d:
        victim.state.h, victim.state.c = np.array(d["h"], np.float32), np.array(d["c"], np.float32)
