"""Observation perturbation (docs/design.md, "Threat models", 1).

The adversary outputs ``a ∈ [-1, 1]^d``; the victim receives
``clip(norm_v(s) + ε·Π(a), -c, c)`` where ``norm_v`` is the victim's own normaliser, so
the ε-ball lives in the victim's normalised space as in the public zoo and the paper.
``Π`` is the identity for ℓ∞ (``a`` already lies in the unit cube) and the projection
onto the unit ℓ2 ball for ℓ2.
"""

from __future__ import annotations

from typing import Literal

import numpy as np

Norm = Literal["linf", "l2"]


def project(a: np.ndarray, norm: Norm) -> np.ndarray:
    """Map adversary outputs into the unit ball of ``norm`` (rows are perturbations)."""
    if norm == "linf":
        return np.clip(a, -1.0, 1.0)
    if norm == "l2":
        n = np.linalg.norm(a, axis=-1, keepdims=True)
        return a / np.maximum(n, 1.0)
    raise ValueError(f"unknown norm {norm!r}; choose linf or l2")


def perturb_observation(nobs: np.ndarray, a: np.ndarray, eps: float, norm: Norm, clip: float) -> np.ndarray:
    """The victim's perturbed input for normalised observations ``nobs`` and adversary outputs ``a``."""
    return np.clip(nobs + eps * project(a, norm), -clip, clip).astype(np.float32)


def random_direction(rng: np.random.Generator, shape: tuple[int, ...], norm: Norm) -> np.ndarray:
    """Uniform samples from the unit ball of ``norm`` (the random ε-attack baseline)."""
    if norm == "linf":
        return rng.uniform(-1.0, 1.0, size=shape)
    if norm == "l2":
        d = shape[-1]
        g = rng.standard_normal(shape)
        g /= np.linalg.norm(g, axis=-1, keepdims=True)
        r = rng.uniform(size=shape[:-1] + (1,)) ** (1.0 / d)  # radius law of the uniform d-ball
        return g * r
    raise ValueError(f"unknown norm {norm!r}; choose linf or l2")
