"""Loader for gym_compete agent-zoo parameter files (multiagent-competition).

Each file is a pickle of ONE flat float32 array; the only globals it names are numpy's
array reconstructors, so it is read with a restricted unpickler that allows nothing else.
The flat vector is decomposed in this order (``docs/design.md``, "Victim file formats"):

    return filter (sum, sumsq, count) | obs filter sum (D), sumsq (D), count (1)
    | value branch | policy branch | logstd (A)

MLP branch: 64-tanh, 64-tanh, linear (weights stored ``[in, out]``, then bias).
LSTM branch: dense D->128 ReLU, TF BasicLSTMCell kernel ``[(128+128), 512]`` + bias
(gates i, j, f, o; forget bias +1; input ``concat[x, h]``), linear 128->out.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Literal

import numpy as np

from ...errors import ImapError
from .base import LstmState, Normalized, ObsNormalizer, rowwise, sample_actions, sigmoid
from .safe_pickle import restricted_loads

Layout = Literal["mlp", "lstm"]
MLP_HIDDEN = (64, 64)
LSTM_EMBED = 128
LSTM_UNITS = 128
OBS_CLIP = 5.0


def _branch_sizes(layout: Layout, d: int, out: int) -> list[tuple[int, ...]]:
    if layout == "mlp":
        h0, h1 = MLP_HIDDEN
        return [(d, h0), (h0,), (h0, h1), (h1,), (h1, out), (out,)]
    return [
        (d, LSTM_EMBED),
        (LSTM_EMBED,),
        (LSTM_EMBED + LSTM_UNITS, 4 * LSTM_UNITS),
        (4 * LSTM_UNITS,),
        (LSTM_UNITS, out),
        (out,),
    ]


def layout_size(layout: Layout, obs_dim: int, act_dim: int) -> int:
    shapes = (
        [(3,), (obs_dim,), (obs_dim,), (1,)]
        + _branch_sizes(layout, obs_dim, 1)
        + _branch_sizes(layout, obs_dim, act_dim)
        + [(act_dim,)]
    )
    return sum(int(np.prod(s)) for s in shapes)


def infer_layout(size: int, act_dims: tuple[int, ...] = (17, 8)) -> tuple[Layout, int, int]:
    """(layout, obs_dim, act_dim) for a flat vector of ``size`` elements (humanoid 17 / ant 8 actions)."""
    for layout in ("mlp", "lstm"):
        for a in act_dims:
            base, per_d = layout_size(layout, 0, a), layout_size(layout, 1, a) - layout_size(layout, 0, a)
            if size > base and (size - base) % per_d == 0:
                return layout, (size - base) // per_d, a
    raise ImapError(f"a gym_compete parameter vector of {size} elements fits no known layout (MLP or LSTM)")


@dataclass
class GymCompeteVictim(Normalized):
    """A gym_compete policy (MLP or LSTM) acting on a batch of environments, in float32."""

    layout: Layout
    params: list[np.ndarray]  # policy-branch tensors in file order
    log_std: np.ndarray
    normalizer: ObsNormalizer
    value_params: list[np.ndarray] = field(repr=False, default_factory=list)
    description: str = "gym_compete victim"
    obs_dim: int = field(init=False)
    act_dim: int = field(init=False)

    def __post_init__(self) -> None:
        self.obs_dim = self.params[0].shape[0]
        self.act_dim = self.params[-1].shape[0]
        self.state = LstmState(LSTM_UNITS)

    def mean_action(self, nobs: np.ndarray) -> np.ndarray:
        x = np.asarray(nobs, np.float32)
        if self.layout == "mlp":
            w0, b0, w1, b1, w2, b2 = self.params
            return rowwise(np.tanh(rowwise(np.tanh(rowwise(x, w0) + b0), w1) + b1), w2) + b2
        s = self.state
        s.ensure(x.shape[0])
        we, be, kernel, bias, wo, bo = self.params
        e = np.maximum(rowwise(x, we) + be, 0.0)
        gates = rowwise(np.concatenate([e, s.h], axis=1), kernel) + bias
        i, j, f, o = np.split(gates, 4, axis=1)  # TF BasicLSTMCell order, forget bias +1
        s.c = s.c * sigmoid(f + 1.0) + sigmoid(i) * np.tanh(j)
        s.h = np.tanh(s.c) * sigmoid(o)
        return rowwise(s.h, wo) + bo

    def act(self, nobs: np.ndarray, deterministic: bool = True, rng: np.random.Generator | None = None) -> np.ndarray:
        return sample_actions(self.mean_action(nobs), self.log_std, deterministic, rng)


def unpickle_parameters(data: bytes) -> np.ndarray:
    arr = restricted_loads(data)
    if not isinstance(arr, np.ndarray) or arr.ndim != 1:
        raise ImapError(f"gym_compete parameter file must hold one flat array, got {type(arr).__name__}")
    return arr


def victim_from_parameters(
    flat: np.ndarray,
    *,
    obs_dim: int | None = None,
    act_dim: int | None = None,
    layout: Layout | None = None,
    description: str = "gym_compete victim",
) -> GymCompeteVictim:
    """Decompose a flat parameter vector; every element must be consumed."""
    flat = np.asarray(flat)
    if layout is None or obs_dim is None or act_dim is None:
        g_layout, g_obs, g_act = infer_layout(flat.size)
        layout, obs_dim, act_dim = layout or g_layout, obs_dim or g_obs, act_dim or g_act
    need = layout_size(layout, obs_dim, act_dim)
    if flat.size != need:
        raise ImapError(
            f"parameter file has {flat.size} elements, but the {layout.upper()} layout with "
            f"obs {obs_dim} / act {act_dim} needs {need}"
        )
    pos = 0

    def take(*shape: int) -> np.ndarray:
        nonlocal pos
        n = int(np.prod(shape))
        out = flat[pos : pos + n].reshape(shape)
        pos += n
        return out

    take(3)  # return filter: unused at test time
    s, sq, count = take(obs_dim).astype(np.float64), take(obs_dim).astype(np.float64), float(take(1)[0])
    if count <= 0:
        raise ImapError("gym_compete observation filter has a non-positive count; not a parameter file")
    mean = s / count
    std = np.sqrt(np.maximum(sq / count - mean**2, 1e-2))
    value = [take(*shape).astype(np.float32) for shape in _branch_sizes(layout, obs_dim, 1)]
    policy = [take(*shape).astype(np.float32) for shape in _branch_sizes(layout, obs_dim, act_dim)]
    log_std = take(act_dim).astype(np.float32)
    assert pos == flat.size
    return GymCompeteVictim(layout, policy, log_std, ObsNormalizer(mean, std, OBS_CLIP), value, description)
