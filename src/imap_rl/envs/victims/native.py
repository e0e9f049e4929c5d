"""imap-rl's own victim file format: a pickle-free ``.npz`` holding an MLP actor and its normaliser.

Used for the built-in victim (trained by ``scripts/train_builtin_victim.py``) and as a
safe interchange format. ``np.load(..., allow_pickle=False)`` cannot execute code.
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import numpy as np

from ...errors import ImapError
from ...io import atomic_write_bytes
from .base import MlpVictim, ObsNormalizer

FORMAT = "imap-rl/mlp-victim"
VERSION = 1


def save_native_mlp(
    path: Path,
    *,
    weights: list[np.ndarray],
    biases: list[np.ndarray],
    obs_mean: np.ndarray,
    obs_scale: np.ndarray,
    obs_clip: float,
    activation: str,
    log_std: np.ndarray | None = None,
    action_low: np.ndarray | None = None,
    action_high: np.ndarray | None = None,
    metadata: dict[str, Any] | None = None,
) -> None:
    """Write an MLP victim atomically; ``weights[i]`` is ``(out, in)`` as in torch."""
    import io

    act_dim = np.asarray(weights[-1]).shape[0]
    meta = {
        "format": FORMAT,
        "version": VERSION,
        "activation": activation,
        "obs_clip": obs_clip,
        "n_layers": len(weights),
        **(metadata or {}),
    }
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
    np.savez(buf, **arrays)  # type: ignore[arg-type]  # numpy's stub types **kwds as allow_pickle
    atomic_write_bytes(Path(path), buf.getvalue())


def load_native_mlp(path: Path) -> MlpVictim:
    path = Path(path)
    if path.is_dir():
        raise ImapError(f"victim file {path} is a directory, not an .npz file")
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
    except ImapError:
        raise
    except Exception as exc:  # noqa: BLE001 — a damaged file fails in numpy's, zipfile's or json's own way
        raise ImapError(f"cannot read native victim {path}: {type(exc).__name__}: {exc}") from exc
    check_mlp(path, weights, biases, normalizer, log_std)
    return MlpVictim(
        weights,
        biases,
        normalizer,
        log_std,
        activation=meta["activation"],
        action_low=low,
        action_high=high,
        description=f"native:{path}",
    )


def builtin_path(task: str) -> Path:
    return Path(__file__).with_name("data") / f"{task}_builtin.npz"


def check_mlp(
    path: Path, weights: list[np.ndarray], biases: list[np.ndarray], normalizer: ObsNormalizer, log_std: np.ndarray
) -> None:
    """Shapes that chain into one MLP, and finite numbers everywhere (else an ImapError naming the array)."""
    if not weights:
        raise ImapError(f"native victim {path} has no layers")
    width = len(normalizer.mean)
    if normalizer.scale.shape != (width,):
        raise ImapError(f"native victim {path}: obs_scale has shape {normalizer.scale.shape}, obs_mean {(width,)}")
    for i, (w, b) in enumerate(zip(weights, biases)):
        if w.ndim != 2 or w.shape[1] != width:
            raise ImapError(f"native victim {path}: weight_{i} has shape {w.shape}, expected (out, {width})")
        if b.shape != (w.shape[0],):
            raise ImapError(f"native victim {path}: bias_{i} has shape {b.shape}, expected ({w.shape[0]},)")
        width = w.shape[0]
    if log_std.shape != (width,):
        raise ImapError(f"native victim {path}: log_std has shape {log_std.shape}, expected ({width},)")
    named = (
        [(f"weight_{i}", w) for i, w in enumerate(weights)]
        + [(f"bias_{i}", b) for i, b in enumerate(biases)]
        + [("obs_mean", normalizer.mean), ("obs_scale", normalizer.scale), ("log_std", log_std)]
    )
    for name, arr in named:
        if not np.issubdtype(arr.dtype, np.number) or not np.isfinite(arr).all():
            raise ImapError(f"native victim {path}: {name} holds non-finite values (NaN or inf)")
    if (normalizer.scale <= 0).any():
        raise ImapError(f"native victim {path}: obs_scale must be > 0")
