"""The solver worker pool: CPU-heavy solves off the event loop, with a bounded queue.

numba's kernels release the GIL, so the worker threads really solve in parallel. When `capacity`
solves are already running or waiting, `run` raises `PoolFull` at once (the route answers 503
with Retry-After) instead of letting a backlog grow without bound.
"""

from __future__ import annotations

import asyncio
import threading
from collections.abc import Callable
from concurrent.futures import ThreadPoolExecutor
from typing import TypeVar

T = TypeVar("T")


class PoolFull(Exception):
    """Every worker is busy and the queue is full."""


class SolverPool:
    def __init__(self, workers: int, queue_per_worker: int = 4) -> None:
        if workers < 1:
            raise ValueError("workers must be at least 1")
        self.workers = workers
        self.capacity = workers * (1 + queue_per_worker)
        self._executor = ThreadPoolExecutor(max_workers=workers, thread_name_prefix="solver")
        self._pending = 0
        self._lock = threading.Lock()

    @property
    def pending(self) -> int:
        return self._pending

    async def run(self, fn: Callable[..., T], *args: object) -> T:
        with self._lock:
            if self._pending >= self.capacity:
                raise PoolFull
            self._pending += 1
        try:
            return await asyncio.get_running_loop().run_in_executor(self._executor, fn, *args)
        finally:
            with self._lock:
                self._pending -= 1

    def shutdown(self) -> None:
        self._executor.shutdown(wait=False, cancel_futures=True)
