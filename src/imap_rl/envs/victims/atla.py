"""Loader for ATLA-format checkpoints (PPO, ATLA-PPO, SA-PPO, RADIAL, WocaR; MLP and LSTM).

Format (see ``docs/design.md``, "Victim file formats"): a ``torch.save`` of a dict with ``policy_model`` (a
state dict) and ``envs`` (pickled ``policy_gradients.custom_env.Env`` objects whose
``state_filter`` is a ZFilter with running statistics ``_n, _M, _S``).
"""

from __future__ import annotations

import io
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from ...errors import ImapError
from .base import LstmState, MlpVictim, Normalized, ObsNormalizer, rowwise, sample_actions, sigmoid
from .safe_pickle import RNG_MODULES, ForbiddenGlobal, Inert, pickle_module

#: Dead modules whose classes the checkpoints pickle; they load as inert records.
INERT_PREFIXES = ("policy_gradients", "gym", "mujoco_py", RNG_MODULES)


def load_checkpoint(data: bytes) -> dict[str, Any]:
    """Deserialise checkpoint bytes with the restricted unpickler (never a plain pickle load)."""
    import torch

    try:
        ckpt = torch.load(
            io.BytesIO(data),
            map_location="cpu",
            weights_only=False,
            pickle_module=pickle_module(inert_prefixes=INERT_PREFIXES),
        )
    except ForbiddenGlobal as exc:
        raise ImapError(f"refused to load ATLA checkpoint: {exc}") from exc
    except ImapError:
        raise
    except Exception as exc:
        raise ImapError(f"cannot read ATLA checkpoint ({type(exc).__name__}: {exc})") from exc
    if not isinstance(ckpt, dict) or "policy_model" not in ckpt or "envs" not in ckpt:
        raise ImapError("not an ATLA checkpoint: expected a dict with 'policy_model' and 'envs'")
    return ckpt


def zfilter_normalizer(ckpt: dict[str, Any]) -> ObsNormalizer:
    """μ = _M, σ = sqrt(_S / (_n - 1)); x = clip((o - μ) / (σ + 1e-8), ±clip)."""
    try:
        env = ckpt["envs"][0]
        zf = env.get("state_filter") if isinstance(env, Inert) else env["state_filter"]
        rs = zf.get("rs")
        n, m, s = int(rs.get("_n")), np.asarray(rs.get("_M"), np.float64), np.asarray(rs.get("_S"), np.float64)
        clip = float(zf.get("clip"))
        center, scale = bool(zf.get("center")), bool(zf.get("scale"))
    except (KeyError, IndexError, TypeError, AttributeError) as exc:
        raise ImapError(f"ATLA checkpoint has no usable observation filter: {exc}") from exc
    std = np.sqrt(s / (n - 1)) if n > 1 else np.sqrt(m**2)
    mean = m if center else np.zeros_like(m)
    return ObsNormalizer(mean, (std if scale else np.ones_like(std)) + 1e-8, clip)


def _np(t: Any) -> np.ndarray:
    return t.detach().cpu().numpy().astype(np.float32)


@dataclass
class LstmVictim(Normalized):
    """ATLA LSTM policy: x -> linear embedding -> LSTM (torch gates i, f, g, o) -> linear mean."""

    w_embed: np.ndarray
    b_embed: np.ndarray
    w_ih: np.ndarray
    w_hh: np.ndarray
    b_lstm: np.ndarray
    w_out: np.ndarray
    b_out: np.ndarray
    log_std: np.ndarray
    normalizer: ObsNormalizer
    description: str = "atla lstm victim"
    obs_dim: int = field(init=False)
    act_dim: int = field(init=False)

    def __post_init__(self) -> None:
        self.obs_dim = self.w_embed.shape[1]
        self.act_dim = self.w_out.shape[0]
        self.state = LstmState(self.w_hh.shape[1])

    def act(self, nobs: np.ndarray, deterministic: bool = True, rng: np.random.Generator | None = None) -> np.ndarray:
        x, s = np.asarray(nobs, np.float32), self.state
        s.ensure(x.shape[0])
        e = rowwise(x, self.w_embed.T) + self.b_embed
        gates = rowwise(e, self.w_ih.T) + rowwise(s.h, self.w_hh.T) + self.b_lstm
        i, f, g, o = np.split(gates, 4, axis=1)  # torch gate order
        s.c = sigmoid(f) * s.c + sigmoid(i) * np.tanh(g)
        s.h = sigmoid(o) * np.tanh(s.c)
        return sample_actions(rowwise(s.h, self.w_out.T) + self.b_out, self.log_std, deterministic, rng)


def victim_from_checkpoint(ckpt: dict[str, Any], description: str) -> MlpVictim | LstmVictim:
    sd = ckpt["policy_model"]
    normalizer = zfilter_normalizer(ckpt)
    try:
        if "lstm.weight_ih_l0" in sd:
            return LstmVictim(
                _np(sd["embedding_layer.weight"]),
                _np(sd["embedding_layer.bias"]),
                _np(sd["lstm.weight_ih_l0"]),
                _np(sd["lstm.weight_hh_l0"]),
                _np(sd["lstm.bias_ih_l0"]) + _np(sd["lstm.bias_hh_l0"]),
                _np(sd["output_layer.weight"]),
                _np(sd["output_layer.bias"]),
                _np(sd["log_stdev"]),
                normalizer,
                description,
            )
        n_hidden = len({k.split(".")[1] for k in sd if k.startswith("affine_layers.")})
        weights = [_np(sd[f"affine_layers.{i}.weight"]) for i in range(n_hidden)] + [_np(sd["final_mean.weight"])]
        biases = [_np(sd[f"affine_layers.{i}.bias"]) for i in range(n_hidden)] + [_np(sd["final_mean.bias"])]
        return MlpVictim(weights, biases, normalizer, _np(sd["log_stdev"]), activation="tanh", description=description)
    except KeyError as exc:
        raise ImapError(f"ATLA policy_model lacks parameter {exc}; keys: {sorted(sd)[:8]}...") from exc
