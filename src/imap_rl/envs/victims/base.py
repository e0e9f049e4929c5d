"""The victim protocol: a frozen, batched policy that the adversary attacks as a black box.

Every loader (ATLA checkpoints, gym_compete parameter files, SB3 models, TorchScript,
ONNX, Python callables) returns an object with this small interface, so the threat
models and the evaluation never care where a victim came from.

Observations flow ``raw obs -> normalize() -> (threat perturbs here) -> act()``: the
ε-ball of the observation threat lives in the victim's *normalised* space, which is how
the public zoo and the paper define it.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Protocol, runtime_checkable

import numpy as np


@runtime_checkable
class Victim(Protocol):
    """A frozen policy acting on a batch of ``n`` environments at once."""

    obs_dim: int
    act_dim: int

    @property
    def obs_clip(self) -> float:
        """Bound applied to normalised (and perturbed) observations: ``clip(x, -obs_clip, obs_clip)``."""

    #: Human-readable description (loader, file, sha256) for run metadata.
    description: str

    def reset(self, done: np.ndarray) -> None:
        """Start new episodes where ``done`` (bool, shape ``(n,)``) is set: zero recurrent state."""

    def normalize(self, obs: np.ndarray) -> np.ndarray:
        """Map raw observations ``(n, obs_dim)`` into the victim's input space (float32)."""

    def act(self, nobs: np.ndarray, deterministic: bool = True, rng: np.random.Generator | None = None) -> np.ndarray:
        """Actions ``(n, act_dim)`` for *normalised* observations ``nobs``; advances recurrent state."""


@dataclass
class ObsNormalizer:
    """``clip((obs - mean) / scale, -clip, clip)`` — ZFilter (ATLA), VecNormalize (SB3) and friends."""

    mean: np.ndarray
    scale: np.ndarray
    clip: float = 10.0

    def __post_init__(self) -> None:
        self.mean = np.asarray(self.mean, dtype=np.float64)
        self.scale = np.asarray(self.scale, dtype=np.float64)
        if self.mean.shape != self.scale.shape or self.mean.ndim != 1:
            raise ValueError(f"normaliser mean {self.mean.shape} and scale {self.scale.shape} must be equal 1-d shapes")

    def __call__(self, obs: np.ndarray) -> np.ndarray:
        x = (np.asarray(obs, dtype=np.float64) - self.mean) / self.scale
        return np.clip(x, -self.clip, self.clip).astype(np.float32)

    @classmethod
    def identity(cls, dim: int, clip: float = np.inf) -> ObsNormalizer:
        return cls(np.zeros(dim), np.ones(dim), clip)


class Normalized:
    """Mixin: a victim whose inputs go through its ``normalizer`` (and whose recurrent ``state``, if any, resets)."""

    normalizer: ObsNormalizer

    @property
    def obs_clip(self) -> float:
        return self.normalizer.clip

    def normalize(self, obs: np.ndarray) -> np.ndarray:
        return self.normalizer(obs)

    def reset(self, done: np.ndarray) -> None:
        state = getattr(self, "state", None)
        if state is not None:
            state.reset(done)


_ACTIVATIONS: dict[str, Callable[[np.ndarray], np.ndarray]] = {"tanh": np.tanh, "relu": lambda x: np.maximum(x, 0.0)}


@dataclass
class MlpVictim(Normalized):
    """A Gaussian MLP policy evaluated in numpy float32 (fastest for 64x64 nets on CPU).

    ``weights[i]`` has shape ``(out, in)``; the hidden layers use ``activation`` and the
    last layer is linear (the mean). ``action_low/high`` clip actions where the source
    framework did (SB3 ``predict``); ATLA victims pass actions unclipped (MuJoCo clamps).
    """

    weights: list[np.ndarray]
    biases: list[np.ndarray]
    normalizer: ObsNormalizer
    log_std: np.ndarray
    activation: str = "tanh"
    action_low: np.ndarray | None = None
    action_high: np.ndarray | None = None
    description: str = "mlp victim"
    obs_dim: int = field(init=False)
    act_dim: int = field(init=False)

    def __post_init__(self) -> None:
        if self.activation not in _ACTIVATIONS:
            raise ValueError(f"unknown activation {self.activation!r}; choose from {sorted(_ACTIVATIONS)}")
        self._wt = [np.ascontiguousarray(np.asarray(w, dtype=np.float32).T) for w in self.weights]
        self._b = [np.asarray(b, dtype=np.float32) for b in self.biases]
        for i in range(1, len(self._wt)):
            if self._wt[i].shape[0] != self._wt[i - 1].shape[1]:
                raise ValueError(
                    f"layer {i} expects {self._wt[i].shape[0]} inputs, layer {i - 1} gives {self._wt[i - 1].shape[1]}"
                )
        self.obs_dim = self._wt[0].shape[0]
        self.act_dim = self._wt[-1].shape[1]
        if self.normalizer.mean.shape != (self.obs_dim,):
            raise ValueError(f"normaliser has {self.normalizer.mean.shape[0]} dims, network expects {self.obs_dim}")
        self._log_std = np.asarray(self.log_std, dtype=np.float32).reshape(self.act_dim)
        self._act_fn = _ACTIVATIONS[self.activation]

    def mean_action(self, nobs: np.ndarray) -> np.ndarray:
        x = np.asarray(nobs, dtype=np.float32)
        for w, b in zip(self._wt[:-1], self._b[:-1]):
            x = self._act_fn(rowwise(x, w) + b)
        return rowwise(x, self._wt[-1]) + self._b[-1]

    def act(self, nobs: np.ndarray, deterministic: bool = True, rng: np.random.Generator | None = None) -> np.ndarray:
        a = sample_actions(self.mean_action(nobs), self._log_std, deterministic, rng)
        if self.action_low is not None:
            a = np.clip(a, self.action_low, self.action_high)
        return a


@dataclass
class SquashedMlpVictim(MlpVictim):
    """A tanh-squashed Gaussian MLP policy (SB3 SAC's actor): the hidden layers give a latent, ``weights[-1]`` the
    mean and ``log_std_weight``/``log_std_bias`` the state-dependent log std (clipped to [-20, 2]); the action
    is ``tanh`` of the mean (or of a sample around it) rescaled to ``[action_low, action_high]``."""

    log_std_weight: np.ndarray | None = None
    log_std_bias: np.ndarray | None = None

    def act(self, nobs: np.ndarray, deterministic: bool = True, rng: np.random.Generator | None = None) -> np.ndarray:
        x = np.asarray(nobs, dtype=np.float32)
        for w, b in zip(self._wt[:-1], self._b[:-1]):
            x = self._act_fn(rowwise(x, w) + b)
        u = rowwise(x, self._wt[-1]) + self._b[-1]
        if not deterministic:
            assert self.log_std_weight is not None and self.log_std_bias is not None
            log_std = np.clip(rowwise(x, np.asarray(self.log_std_weight, np.float32).T) + self.log_std_bias, -20, 2)
            rng = rng if rng is not None else np.random.default_rng()
            u = u + np.exp(log_std, dtype=np.float32) * rng.standard_normal(size=np.shape(u), dtype=np.float32)
        a = np.tanh(u)
        if self.action_low is None or self.action_high is None:
            return a
        return np.asarray(self.action_low + 0.5 * (a + 1.0) * (self.action_high - self.action_low), np.float32)


def rowwise(x: np.ndarray, w: np.ndarray) -> np.ndarray:
    """``x @ w`` a row at a time: a stacked product, one BLAS call of the same shape per row, so a row's result is
    bit for bit the same however many rows are computed beside it (a batched product's rounding depends on the
    batch size, and a chaotic episode amplifies the difference). As fast as the batched product at a policy's
    sizes; what makes an evaluation's episode i independent of ``--envs``."""
    return np.matmul(np.asarray(x)[:, None, :], w)[:, 0, :]


def sigmoid(x: np.ndarray) -> np.ndarray:
    return 0.5 * (np.tanh(0.5 * x) + 1.0)


def sample_actions(
    mean: np.ndarray, log_std: np.ndarray, deterministic: bool, rng: np.random.Generator | None
) -> np.ndarray:
    """The mean action, or a Gaussian sample around it with state-independent std."""
    if deterministic:
        return mean
    rng = rng if rng is not None else np.random.default_rng()
    return mean + np.exp(log_std).astype(np.float32) * rng.standard_normal(mean.shape).astype(np.float32)


class LstmState:
    """The (h, c) state of a batch of LSTM cells; rows restart from zero at episode starts."""

    def __init__(self, units: int):
        self.units = units
        self.h = np.zeros((0, units), np.float32)
        self.c = np.zeros_like(self.h)

    def reset(self, done: np.ndarray) -> None:
        done = np.asarray(done, bool)
        if self.h.shape[0] != done.shape[0]:
            self.h = np.zeros((done.shape[0], self.units), np.float32)
            self.c = np.zeros_like(self.h)
        self.h[done] = 0.0
        self.c[done] = 0.0

    def ensure(self, n: int) -> None:
        """Start fresh if the batch size changed (a victim used without reset)."""
        if self.h.shape[0] != n:
            self.reset(np.ones(n, bool))


def finite_actions(victim: Victim, actions: np.ndarray) -> np.ndarray:
    """``actions`` if every entry is finite; else an ImapError naming the victim (NaN weights, a broken
    policy function): a NaN action would silently turn every number of a run into NaN."""
    from ...errors import ImapError

    if not np.isfinite(actions).all():
        raise ImapError(
            f"victim {getattr(victim, 'description', victim)} returned non-finite actions "
            "(NaN or inf); check its weights or its policy code"
        )
    return actions
