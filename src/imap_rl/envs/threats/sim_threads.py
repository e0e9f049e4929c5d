"""MuJoCo steps of independent environments on several threads (the bindings release the GIL
inside ``mj_step``): the calling thread and ``threads - 1`` helpers take small chunks from one
queue until none is left, so a thread that the OS holds up does fewer and none waits for a
fixed share. Used by the direct single-agent stepping and by the games of the opponent threat."""

from __future__ import annotations

from collections.abc import Callable
from concurrent.futures import ThreadPoolExecutor


class SimThreads:
    def __init__(self, threads: int, chunk: int, name: str):
        self.threads, self.chunk = threads, chunk
        self.pool = ThreadPoolExecutor(threads - 1, thread_name_prefix=name) if threads > 1 else None

    def run(self, n: int, work: Callable[[int, int], None]) -> None:
        """``work(start, stop)`` over the items [0, n), chunk by chunk (all here if n is small)."""
        if self.pool is None or n < 2 * self.threads:
            work(0, n)
            return
        starts = iter(range(0, n, self.chunk))  # next() on it is atomic under the GIL

        def drain() -> None:
            for s in starts:
                work(s, min(s + self.chunk, n))

        helpers = [self.pool.submit(drain) for _ in range(self.threads - 1)]
        drain()
        for h in helpers:
            h.result()

    def close(self) -> None:
        if self.pool is not None:
            self.pool.shutdown()
