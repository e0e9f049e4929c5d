"""State sets for the kNN benchmarks: synthetic trajectories or a real PC run's history."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import torch


def trajectories(n: int, dim: int, rng: np.random.Generator, episode: int = 500) -> np.ndarray:
    """Random walks with per-episode offsets, standardised: the clustered shape of visited states."""
    n_ep = -(-n // episode)
    steps = rng.normal(size=(n_ep * episode, dim)).astype(np.float32) * 0.1
    x = np.cumsum(steps.reshape(n_ep, episode, dim), axis=1).reshape(-1, dim)
    x += np.repeat(rng.normal(size=(n_ep, dim)).astype(np.float32), episode, axis=0)
    x = x[:n]
    return ((x - x.mean(0)) / x.std(0)).astype(np.float32)


def run_history(run_dir: Path) -> np.ndarray:
    """The PC history (normalised adversary observations, oldest first) of an IMAP-PC run's checkpoint."""
    state = torch.load(Path(run_dir) / "checkpoint.pt", map_location="cpu", weights_only=True)["state"]
    try:
        return state["bonus"]["coverage.0"]["data"].numpy()
    except KeyError as e:
        raise SystemExit(f"error: {run_dir} is not an IMAP-PC/SC run (no coverage history in its checkpoint)") from e
