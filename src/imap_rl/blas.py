"""One BLAS thread for numpy's and faiss's OpenBLAS while imap-rl trains or evaluates.

The matrices numpy multiplies here are small (victim networks on a batch of environments), and
OpenBLAS threads competing with the simulation threads made one 64 × 380 game-victim forward pass
take 16 ms instead of 0.07 ms; faiss's own threads spinning beside the background kNN search slowed
a Hopper PC update from 1.31 to 1.75 s (docs/performance.md). The thread count also changes how
OpenBLAS splits its sums, hence the last bits of the numbers: with the limit applied at run time
(threadpoolctl), an attack gives the same numbers whether or not the caller imported numpy first
or set ``OPENBLAS_NUM_THREADS``.
"""

from __future__ import annotations

import functools
from collections.abc import Callable
from typing import Any, TypeVar

F = TypeVar("F", bound=Callable[..., Any])


def one_blas_thread(fn: F) -> F:
    """Run ``fn`` with every loaded BLAS library (numpy's, faiss's) limited to one thread."""

    @functools.wraps(fn)
    def wrapper(*args: Any, **kwargs: Any) -> Any:
        from threadpoolctl import threadpool_limits

        from .algo.bonuses import knn  # noqa: F401 — loads faiss (and its OpenBLAS) first, so the limit reaches it

        with threadpool_limits(limits=1, user_api="blas"):
            return fn(*args, **kwargs)

    return wrapper  # type: ignore[return-value]
