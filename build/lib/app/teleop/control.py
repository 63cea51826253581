"""The control loop: the one thread that owns the teleop session.

Every call into the session runs here, in arrival order: samples, commands, claims, releases and
the watchdog's tick. Samples are not queued one by one: the websocket reader drops each into the
inbox without waiting, and each wake-up hands the session every sample that arrived since the last
one as one batch (their buttons all count, the newest drives the arm; `safety` R5). So a flood of
samples never builds a backlog, and a deadman release or an e-stop in the middle of one takes
effect at the next step, not after the samples queued before it.

`publish` is called on this thread after every step that changed the state; `persist` gets the
session's snapshot after every step (it decides what reaches the disk when).
"""

from __future__ import annotations

import logging
import threading
import time
from collections.abc import Callable
from concurrent.futures import Future
from dataclasses import dataclass

from app.teleop.mapping import Sample
from app.teleop.persistence import SavedState
from app.teleop.session import TeleopSession, TeleopState

TICK_PERIOD = 0.02  # s: the watchdog reports "stale" within 20 ms of its deadline
log = logging.getLogger(__name__)


@dataclass(frozen=True)
class _Sample:
    client: str
    sample: Sample
    received: float  # perf_counter at the websocket reader


@dataclass(frozen=True)
class _Call:
    fn: Callable[[TeleopSession], object]
    future: Future
    publish: bool  # publish the state after fn returns (not when it raises)


class ControlLoop:
    def __init__(self, session: TeleopSession,
                 publish: Callable[[TeleopState, float | None], None],
                 persist: Callable[[SavedState], None] | None = None,
                 tick_period: float = TICK_PERIOD) -> None:
        self.session = session
        self._publish = publish
        self._persist = persist
        self._tick_period = tick_period
        self._inbox: list[_Sample | _Call] = []
        self._cond = threading.Condition()
        self._stopped = False
        self._thread = threading.Thread(target=self._run, name="teleop-control", daemon=True)

    def start(self) -> None:
        self._thread.start()

    def stop(self) -> None:
        with self._cond:
            self._stopped = True
            self._cond.notify()
        if self._thread.is_alive():
            self._thread.join(timeout=5)

    # ----- from any thread ---------------------------------------------------------------------
    def submit(self, client: str, sample: Sample, received: float) -> None:
        """Hand over a sample without waiting for it to be applied."""
        self._put(_Sample(client, sample, received))

    def call(self, fn: Callable[[TeleopSession], object], publish: bool = False) -> Future:
        """Run fn(session) on the control thread, after everything submitted before it."""
        future: Future = Future()
        self._put(_Call(fn, future, publish))
        return future

    def _put(self, item: _Sample | _Call) -> None:
        with self._cond:
            if self._stopped:
                if isinstance(item, _Call):
                    item.future.set_exception(RuntimeError("the control loop has stopped"))
                return
            self._inbox.append(item)
            self._cond.notify()

    # ----- the thread --------------------------------------------------------------------------
    def _run(self) -> None:
        next_tick = time.monotonic()
        while True:
            with self._cond:
                while not self._inbox and not self._stopped:
                    wait = next_tick - time.monotonic()
                    if wait <= 0:
                        break
                    self._cond.wait(wait)
                if self._stopped:
                    break
                inbox, self._inbox = self._inbox, []
            try:
                self._drain(inbox)
                if time.monotonic() >= next_tick:
                    next_tick = time.monotonic() + self._tick_period
                    if self.session.tick(time.monotonic()):
                        self._publish(self.session.state(), None)
                if self._persist is not None:
                    self._persist(self.session.snapshot())
            except Exception:  # the loop must outlive any one failure; the session holds
                log.exception("teleop control step failed")
        for item in self._inbox:
            if isinstance(item, _Call):
                item.future.set_exception(RuntimeError("the control loop has stopped"))

    def _drain(self, inbox: list[_Sample | _Call]) -> None:
        """Apply the inbox in order; each run of one client's samples is one batch."""
        batch: list[_Sample] = []
        for item in inbox:
            if isinstance(item, _Sample):
                if batch and batch[-1].client != item.client:
                    self._apply(batch)
                    batch = []
                batch.append(item)
                continue
            if batch:
                self._apply(batch)
                batch = []
            try:
                result = item.fn(self.session)
            except Exception as exc:  # handed back to the caller, who answers the client
                item.future.set_exception(exc)
                continue
            if item.publish:
                self._publish(self.session.state(), None)
            item.future.set_result(result)
        if batch:
            self._apply(batch)

    def _apply(self, batch: list[_Sample]) -> None:
        session = self.session
        if session.samples(batch[0].client, [b.sample for b in batch], time.monotonic()):
            self._publish(session.state(), batch[-1].received)
