"""The solver worker pool: CPU-heavy solves off the event loop, with bounded queues.

numba's kernels release the GIL, so the worker threads really solve in parallel. Single solves
and batches run in separate lanes (thread pools), so a long batch never holds the threads that
`/solve` needs. When a lane's `capacity` jobs are already running or waiting, `submit` raises
`PoolFull` at once (the route answers 503 with Retry-After) instead of letting a backlog grow
without bound. Every job carries an `ik.Cancel`; `shutdown` sets them all, so the threads stop
within a solver round and the process can exit.
"""

from __future__ import annotations

import asyncio
import threading
from collections.abc import Callable
from concurrent.futures import Future, ThreadPoolExecutor
from typing import TypeVar

from app.ik import Cancel

T = TypeVar("T")
SHUTDOWN = "the server is shutting down"


class PoolFull(Exception):
    """Every worker of the lane is busy and its queue is full."""


class _Lane:
    def __init__(self, name: str, workers: int, queue_per_worker: int) -> None:
        self.workers = workers
        self.capacity = workers * (1 + queue_per_worker)
        self.pending = 0
        self.executor = ThreadPoolExecutor(max_workers=workers, thread_name_prefix=name)


class SolverPool:
    def __init__(self, workers: int, queue_per_worker: int = 4, batch_queue_per_worker: int = 1
                 ) -> None:
        if workers < 1:
            raise ValueError("workers must be at least 1")
        self._single = _Lane("solver", workers, queue_per_worker)
        # Batches get threads of their own, workers - 1 of them (one when workers is 1): they
        # never occupy every core, and single solves never wait behind them for a thread.
        self._batch = _Lane("batch", max(1, workers - 1), batch_queue_per_worker)
        self._jobs: set[Cancel] = set()
        self._lock = threading.Lock()
        self._closed = False

    @property
    def workers(self) -> int:
        return self._single.workers

    @property
    def capacity(self) -> int:
        """How many single solves may run or wait at once."""
        return self._single.capacity

    @property
    def pending(self) -> int:
        return self._single.pending + self._batch.pending

    def submit(self, fn: Callable[..., T], *args: object, cancel: Cancel, batch: bool = False
               ) -> asyncio.Future[T]:
        """Start fn(*args) in its lane; the job counts as pending until its thread returns."""
        lane = self._batch if batch else self._single
        with self._lock:
            if self._closed or lane.pending >= lane.capacity:
                raise PoolFull
            lane.pending += 1
            self._jobs.add(cancel)
            future = lane.executor.submit(fn, *args)

        def finished(_: Future) -> None:
            with self._lock:
                lane.pending -= 1
                self._jobs.discard(cancel)

        future.add_done_callback(finished)
        return asyncio.wrap_future(future)

    def shutdown(self) -> None:
        """Cancel every job, drop the queued ones; running ones stop within a solver round."""
        with self._lock:
            self._closed = True
            for cancel in self._jobs:
                cancel.set(SHUTDOWN)
        for lane in (self._single, self._batch):
            lane.executor.shutdown(wait=False, cancel_futures=True)
