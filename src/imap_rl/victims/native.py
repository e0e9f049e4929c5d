"""imap-rl's own victim file format: a pickle-free ``.npz`` holding an MLP actor and its normaliser.

Used for the built-in victim (trained by ``scripts/train_builtin_victim.py``) and as a
safe interchange format. ``np.load(..., allow_pickle=False)`` cannot execute code.
"""
from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import numpy as np

from ..errors import ImapError
from ..io import atomic_write_bytes
from .base import MlpVictim, ObsNormalizer

FORMAT = "imap-rl/mlp-victim"
VERSION = 1


def save_native_mlp(
    path: Path, *, weights: list[np.ndarray], biases: list[np.ndarray], obs_mean: np.ndarray, obs_scale: np.ndarray,
    obs_clip: float, activation: str, log_std: np.ndarray | None = None, action_low: np.ndarray | None = None,
    action_high: np.ndarray | None = None, metadata: dict[str, Any] | None = None,
) -> None:
    """Write an MLP victim atomically; ``weights[i]`` is ``(out, in)`` as in torch."""
    import io

    act_dim = np.asarray(weights[-1]).shape[0]
    meta = {"format": FORMAT, "version": VERSION, "activation": activation, "obs_clip": obs_clip,
            "n_layers": len(weights), **(metadata or {})}
    arrays: dict[str, np.ndarray] = {
        "meta": np.array(json.dumps(meta)),
        "obs_mean": np.asarray(obs_mean, np.float64),
        "obs_scale": np.asarray(obs_scale, np.float64),
        "log_std": np.zeros(act_dim, np.float32) if log_std is None else np.asarray(log_std, np.float32),
    }
    for i, (w, b) in enumerate(zip(weights, biases)):
        arrays[f"weight_{i}"] = np.asarray(w, np.float32)
        arrays[f"bias_{i}"] = np.asarray(b, np.float32)
    if action_low is not None:
        arrays["action_low"] = np.asarray(action_low, np.float32)
        arrays["action_high"] = np.asarray(action_high, np.float32)
    buf = io.BytesIO()
    np.savez(buf, **arrays)
    atomic_write_bytes(Path(path), buf.getvalue())


def load_native_mlp(path: Path) -> MlpVictim:
    path = Path(path)
    if not path.is_file():
        raise ImapError(f"victim file not found: {path}")
    try:
        with np.load(path, allow_pickle=False) as z:
            meta = json.loads(str(z["meta"]))
            if meta.get("format") != FORMAT:
                raise ImapError(f"{path} is not an imap-rl native victim (format {meta.get('format')!r})")
            if meta.get("version", 0) > VERSION:
                raise ImapError(f"{path} has format version {meta['version']}; this imap-rl reads up to {VERSION}")
            n = int(meta["n_layers"])
            weights = [z[f"weight_{i}"] for i in range(n)]
            biases = [z[f"bias_{i}"] for i in range(n)]
            low = z["action_low"] if "action_low" in z else None
            high = z["action_high"] if "action_high" in z else None
            normalizer = ObsNormalizer(z["obs_mean"], z["obs_scale"], float(meta["obs_clip"]))
            log_std = z["log_std"]
    except (KeyError, ValueError, OSError) as exc:
        raise ImapError(f"cannot read native victim {path}: {exc}") from exc
    return MlpVictim(weights, biases, normalizer, log_std, activation=meta["activation"], action_low=low,
                     action_high=high, description=f"native:{path}")


def builtin_path(task: str) -> Path:
    return Path(__file__).with_name("data") / f"{task}_builtin.npz"
