"""A FIFO ring buffer of float32 points with stable insertion ids (the kNN reference sets)."""

from __future__ import annotations

import numpy as np
import torch


class StateBuffer:
    """A FIFO ring buffer of float32 points."""

    def __init__(self, capacity: int, dim: int):
        self.capacity, self.dim = int(capacity), dim
        self.data = np.zeros((self.capacity, dim), np.float32)
        self.size = 0
        self.pos = 0
        self.total = 0  # points ever added; the live ones have ids total - size … total - 1

    def add(self, x: np.ndarray) -> None:
        x = np.asarray(x, np.float32)[-self.capacity :]
        end = self.pos + len(x)
        if end <= self.capacity:
            self.data[self.pos : end] = x
        else:
            split = self.capacity - self.pos
            self.data[self.pos :] = x[:split]
            self.data[: end - self.capacity] = x[split:]
        self.pos = end % self.capacity
        self.size = min(self.size + len(x), self.capacity)
        self.total += len(x)

    def view(self) -> np.ndarray:
        """The live points in storage order (for order-free uses such as exact search)."""
        return self.data[: self.size]

    def ordered(self) -> np.ndarray:
        """The live points oldest first."""
        return self.view() if self.size < self.capacity else np.roll(self.data, -self.pos, axis=0)

    @property
    def first_id(self) -> int:
        return self.total - self.size

    def state_dict(self) -> dict[str, torch.Tensor]:
        """The live points in their storage order and the write position, so that a restored buffer
        is laid out exactly as this one (searches over it then compute the same numbers)."""
        return {
            "data": torch.from_numpy(self.view().copy()),
            "total": torch.tensor(self.total),
            "pos": torch.tensor(self.pos),
        }

    def load_state_dict(self, d: dict[str, torch.Tensor]) -> None:
        data = d["data"].numpy()
        self.size = len(data)
        self.data[: self.size] = data
        # checkpoints without "pos" stored the points oldest first
        self.pos = int(d["pos"]) if "pos" in d else self.size % self.capacity
        self.total = int(d["total"])
