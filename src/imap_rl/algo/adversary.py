"""A trained adversary: the PPO policy mean plus its observation normaliser, saved as a versioned file.

Loaded with ``torch.load(weights_only=True)``: tensors and plain containers only.
"""

from __future__ import annotations

import io
import json
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import torch

from ..errors import ImapError
from ..io import atomic_write_bytes
from .ppo import GaussianPolicy, RunningMeanStd

FORMAT = "imap-rl/adversary"
VERSION = 1


@dataclass
class Adversary:
    policy: GaussianPolicy
    obs_rms: RunningMeanStd
    obs_clip: float
    meta: dict[str, Any]

    def act(self, obs: np.ndarray, deterministic: bool = True, gen: torch.Generator | None = None) -> np.ndarray:
        """Adversary outputs in [-1, 1] for raw observations (the mean action when deterministic)."""
        single = np.ndim(obs) == 1  # one observation: one action
        x = torch.from_numpy(np.atleast_2d(self.obs_rms.normalize(obs, self.obs_clip)))
        with torch.no_grad():  # a row at a time: a row's action is the same however many are evaluated beside it
            rows = [self.policy(x[i : i + 1]) for i in range(x.shape[0])]
            mean, log_std = (torch.cat(parts) for parts in zip(*rows, strict=True))
            a = mean if deterministic else mean + log_std.exp() * torch.randn(mean.shape, generator=gen)
        out = a.clamp(-1.0, 1.0).numpy()
        return out[0] if single else out

    def save(self, path: Path) -> None:
        buf = io.BytesIO()
        torch.save(
            {
                "format": FORMAT,
                "version": VERSION,
                "policy": self.policy.state_dict(),
                "obs_rms": self.obs_rms.state_dict(),
                "obs_clip": self.obs_clip,
                "meta": json.dumps(self.meta),
            },
            buf,
        )
        atomic_write_bytes(path, buf.getvalue())


def load_adversary(path: Path) -> Adversary:
    path = Path(path)
    if not path.is_file():
        raise ImapError(f"adversary file not found: {path}")
    try:
        d = torch.load(path, map_location="cpu", weights_only=True)
    except Exception as exc:  # torch raises several types for corrupt files
        # torch's own text for a file it will not load safely suggests loading it unsafely: not repeated here
        raise ImapError(
            f"cannot read adversary file {path}: not a file torch loads with weights only ({type(exc).__name__})"
        ) from exc
    if not isinstance(d, dict) or d.get("format") != FORMAT:
        raise ImapError(f"{path} is not an imap-rl adversary file")
    if not isinstance(d.get("version"), int) or d["version"] > VERSION:
        raise ImapError(f"{path} has format version {d.get('version')!r}; this imap-rl reads up to {VERSION}")
    try:
        meta = json.loads(d["meta"])
        obs_dim = int(meta["obs_dim"])
        policy = GaussianPolicy(obs_dim, int(meta["act_dim"]), tuple(int(h) for h in meta["hidden"]))
        policy.load_state_dict(d["policy"])
        rms = RunningMeanStd((obs_dim,))
        rms.load_state_dict(d["obs_rms"])
        if rms.mean.shape != (obs_dim,) or rms.var.shape != (obs_dim,):
            raise ValueError(f"its observation statistics do not have {obs_dim} entries")
        obs_clip = float(d["obs_clip"])
    except (KeyError, TypeError, ValueError, AttributeError, RuntimeError) as exc:  # RuntimeError: wrong tensor shapes
        first = (str(exc).strip().splitlines() or [""])[0]
        raise ImapError(f"{path} is a damaged imap-rl adversary file ({type(exc).__name__}: {first})") from exc
    return Adversary(policy.eval(), rms, obs_clip, meta)
