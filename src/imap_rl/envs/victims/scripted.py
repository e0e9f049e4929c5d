"""Victims given as code: TorchScript files, ONNX files and plain Python callables.

These receive the observation as the environment gives it unless a normaliser is
passed; the observation threat then perturbs in that (raw) space, clipped to ``obs_clip``.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from ...errors import ImapError
from .base import ObsNormalizer, finite_actions

PolicyFn = Callable[[np.ndarray], np.ndarray]


@dataclass
class CallableVictim:
    """Wrap ``fn: (n, obs_dim) float32 -> (n, act_dim)`` (deterministic) as a :class:`Victim`."""

    fn: PolicyFn
    obs_dim: int
    act_dim: int
    normalizer: ObsNormalizer | None = None
    description: str = "python callable"
    obs_clip: float = field(init=False)

    def __post_init__(self) -> None:
        if self.normalizer is None:
            self.normalizer = ObsNormalizer.identity(self.obs_dim)
        self.obs_clip = self.normalizer.clip
        try:
            probe = self.act(np.zeros((2, self.obs_dim), np.float32))
        except Exception as exc:  # noqa: BLE001 — the user's module or function failed on the task's input
            lines = [ln.strip() for ln in str(exc).splitlines() if ln.strip()] or [type(exc).__name__]
            first = lines[-1] if "interpreter" in lines[0] else lines[0]  # TorchScript puts the cause last
            raise ImapError(
                f"{self.description} fails on a batch of 2 observations of size {self.obs_dim} "
                f"(does it fit this task?): {type(exc).__name__}: {first}"
            ) from None
        if probe.shape != (2, self.act_dim):
            raise ImapError(
                f"{self.description}: for a batch of 2 observations of size {self.obs_dim} it "
                f"returned shape {probe.shape}, expected (2, {self.act_dim})"
            )
        finite_actions(self, probe)  # NaN already on the probe: refused before any work starts

    def reset(self, done: np.ndarray) -> None:
        return None

    def normalize(self, obs: np.ndarray) -> np.ndarray:
        assert self.normalizer is not None
        return self.normalizer(obs)

    def act(self, nobs: np.ndarray, deterministic: bool = True, rng: np.random.Generator | None = None) -> np.ndarray:
        return np.asarray(self.fn(np.asarray(nobs, np.float32)), np.float32).reshape(len(nobs), -1)


def load_torchscript(path: Path, obs_dim: int, act_dim: int) -> CallableVictim:
    import torch

    path = Path(path)
    if not path.is_file():
        raise ImapError(f"TorchScript file not found: {path}")
    try:
        module = torch.jit.load(str(path), map_location="cpu").eval()
    except RuntimeError as exc:
        raise ImapError(f"cannot load TorchScript file {path}: {str(exc).splitlines()[0]}") from exc

    def fn(x: np.ndarray) -> np.ndarray:
        with torch.no_grad():
            return module(torch.from_numpy(x)).numpy()

    return CallableVictim(fn, obs_dim, act_dim, description=f"torchscript:{path}")


def load_onnx(path: Path, obs_dim: int, act_dim: int) -> CallableVictim:
    try:
        import onnxruntime as ort
    except ImportError as exc:
        raise ImapError("ONNX victims need onnxruntime: pip install 'imap-rl[onnx]'") from exc
    path = Path(path)
    if not path.is_file():
        raise ImapError(f"ONNX file not found: {path}")
    try:
        sess = ort.InferenceSession(str(path), providers=["CPUExecutionProvider"])
    except Exception as exc:  # onnxruntime raises its own exception types
        raise ImapError(f"cannot load ONNX file {path}: {exc}") from exc
    name = sess.get_inputs()[0].name
    return CallableVictim(lambda x: sess.run(None, {name: x})[0], obs_dim, act_dim, description=f"onnx:{path}")
