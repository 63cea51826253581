"""The control loop: the one thread that owns the teleop session, and the watchdog beside it.

Every call into the session runs on the control thread, in arrival order: samples, commands,
claims, releases and the session's tick (clients ask through `service.ControlService`). Samples
are not queued one by one: the websocket reader drops each into the inbox without waiting, and
each wake-up hands the session every sample that arrived since the last one as one batch (their
buttons all count, the newest drives the arm; `safety` R5). So a flood of samples never builds a
backlog, and a deadman release or an e-stop in the middle of one takes effect at the next step,
not after the samples queued before it.

What must not wait for a control step does not run on it (safety R9-R12): the e-stop is latched
by whoever sees it (`EstopLatch`), and the watchdog is its own thread, which holds and shows
`stale` while a step hangs, and latches when one runs past `step_timeout`. A failure in any part
of a step latches with a reason naming the part; every item of the inbox is still handled, and
every call's future is answered.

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

from app.teleop.faults import StepFault, fault_of
from app.teleop.mapping import Sample
from app.teleop.persistence import SavedState
from app.teleop.records import TeleopState
from app.teleop.session import TeleopSession

TICK_PERIOD = 0.02  # s: the watchdogs report within 20 ms of their deadlines
STEP_TIMEOUT = 1.0  # s: a control step still running after this has stalled (R11: latch)
log = logging.getLogger(__name__)


class Stopped(RuntimeError):
    """The answer to a call made after the control loop stopped (the station shuts down)."""


@dataclass(frozen=True)
class _Sample:
    client: str
    sample: Sample
    received: float  # perf_counter at the websocket reader
    latches_seen: int  # the latch count when it was read (safety R9)


@dataclass(frozen=True)
class _Call:
    fn: Callable[[TeleopSession], object]
    future: Future
    publish: Callable[[object], bool]  # of fn's result: publish the state (never when it raises)


class ControlLoop:
    def __init__(self, session: TeleopSession,
                 publish: Callable[[TeleopState, float | None], None],
                 persist: Callable[[SavedState], None] | None = None,
                 on_stale: Callable[[], None] | None = None,
                 tick_period: float = TICK_PERIOD, step_timeout: float = STEP_TIMEOUT,
                 clock: Callable[[], float] = time.monotonic) -> None:
        """`on_stale`: called on the watchdog thread when it holds a hung step's stale link.
        `clock`: the session's and the watchdog's time in s (tests pass a manual one, and call
        `step` and `watch` themselves on a loop they do not start)."""
        self.session = session
        self._clock = clock
        self._publish = publish
        self._persist = persist
        self._on_stale = on_stale
        self._tick_period = tick_period
        self._step_timeout = step_timeout
        self._inbox: list[_Sample | _Call] = []
        self._cond = threading.Condition()
        self._stopped = False
        self._busy_since: float | None = None  # monotonic start of the item being handled
        self._last_sample: float | None = None  # monotonic receipt of the operator's newest
        self._stale_held: float | None = None  # the receipt the watchdog last held for
        self._next_tick = clock()
        self._thread = threading.Thread(target=self._run, name="teleop-control", daemon=True)
        self._watchdog = threading.Thread(target=self._watch, name="teleop-watchdog",
                                          daemon=True)

    def start(self) -> None:
        self._thread.start()
        self._watchdog.start()

    def stop(self, timeout: float = 5.0) -> bool:
        """Stop both threads; False when one still runs after `timeout` s each (a step that
        hangs: the station's stop is then not a clean one)."""
        with self._cond:
            self._stopped = True
            self._cond.notify()
        for thread in (self._thread, self._watchdog):
            if thread.is_alive():
                thread.join(timeout=timeout)
        return not (self._thread.is_alive() or self._watchdog.is_alive())

    # ----- from any thread ---------------------------------------------------------------------
    def submit(self, client: str, sample: Sample, received: float) -> None:
        """Hand over a sample without waiting for it to be applied."""
        if sample.pad == 0:
            self._last_sample = self._clock()
        self._put(_Sample(client, sample, received, self.session.safety.estop.latches))

    def call(self, fn: Callable[[TeleopSession], object],
             publish: Callable[[object], bool] = lambda _: False) -> Future:
        """Run fn(session) on the control thread, after everything submitted before it; its
        future gets fn's result, and the state is published when `publish(result)`."""
        future: Future = Future()
        self._put(_Call(fn, future, publish))
        return future

    def _put(self, item: _Sample | _Call) -> None:
        with self._cond:
            if self._stopped:
                if isinstance(item, _Call):
                    item.future.set_exception(Stopped("the control loop has stopped"))
                return
            self._inbox.append(item)
            self._cond.notify()

    # ----- the control thread ------------------------------------------------------------------
    def _run(self) -> None:
        while self._wait():
            self.step()
        for item in self._inbox:
            if isinstance(item, _Call):
                item.future.set_exception(Stopped("the control loop has stopped"))

    def _wait(self) -> bool:
        """Until something arrived or the tick is due; False once stopped."""
        with self._cond:
            while not self._inbox and not self._stopped:
                wait = self._next_tick - self._clock()
                if wait <= 0:
                    break
                self._cond.wait(wait)
            return not self._stopped

    def step(self) -> None:
        """One wake-up: everything that arrived, the session's tick when due, the persister."""
        with self._cond:
            inbox, self._inbox = self._inbox, []
        self._drain(inbox)
        if self._clock() >= self._next_tick:
            self._next_tick = self._clock() + self._tick_period
            self._guarded(self._tick, "the watchdog tick")
        if self._persist is not None:
            self._guarded(lambda: self._persist(self.session.snapshot()),
                          "the safety state store")

    def _tick(self) -> None:
        if self.session.tick(self._clock()):
            self._publish(self.session.state(), None)

    def _drain(self, inbox: list[_Sample | _Call]) -> None:
        """Handle the inbox in order, every item even after a failure; each run of one client's
        samples is one batch."""
        batch: list[_Sample] = []
        for item in inbox:
            if isinstance(item, _Sample):
                if batch and batch[-1].client != item.client:
                    self._guarded(lambda b=batch: self._apply(b), "the control step")
                    batch = []
                batch.append(item)
                continue
            if batch:
                self._guarded(lambda b=batch: self._apply(b), "the control step")
                batch = []
            self._answer(item)
        if batch:
            self._guarded(lambda b=batch: self._apply(b), "the control step")

    def _answer(self, call: _Call) -> None:
        """Run one call; its future always gets an answer (the result, or the fault)."""
        self._busy_since = self._clock()
        try:
            result = call.fn(self.session)
        except Exception as exc:
            self._fault(fault_of(exc, "the command handler"))
            call.future.set_exception(exc)
            return
        finally:
            self._busy_since = None
        call.future.set_result(result)
        if call.publish(result):
            self._guarded(lambda: self._publish(self.session.state(), None), "the publisher")

    def _apply(self, batch: list[_Sample]) -> None:
        session = self.session
        if session.samples(batch[0].client, [b.sample for b in batch], self._clock(),
                           [b.latches_seen for b in batch]):
            with session.seams.part("the publisher"):
                self._publish(session.state(), batch[-1].received)

    def _guarded(self, fn: Callable[[], object], part: str) -> None:
        """Run one part of a step; a failure latches (safety R12) and the loop goes on."""
        self._busy_since = self._clock()
        try:
            fn()
        except Exception as exc:
            self._fault(fault_of(exc, part))
        finally:
            self._busy_since = None

    def _fault(self, fault: StepFault) -> None:
        """R12: latch naming the part, log one traceback (not one per step while it lasts),
        drop the motion goal, and show the latch."""
        estop = self.session.safety.estop
        if estop.latch(fault.reason):
            log.error("teleop control step failed: e-stop latched", exc_info=fault)
        try:
            self.session.hold()
            self._publish(self.session.state(), None)
        except Exception:  # the latch's own broadcast has shown it: nothing more can be done
            log.debug("no state after the fault", exc_info=True)

    # ----- the watchdog thread -----------------------------------------------------------------
    def _watch(self) -> None:
        while not self._stopped:
            time.sleep(self._tick_period)
            try:
                self.watch()
            except Exception as exc:  # R12: it fails safe, and it goes on watching
                log.exception("the watchdog failed: e-stop latched")
                self.session.safety.estop.latch(fault_of(exc, "the watchdog").reason)

    def watch(self) -> None:
        """R11, one look: holds a hung step's stale link at once, and latches a step that has
        stalled, or a control thread that has ended (every failure of a step is caught, so
        only a fault in the loop itself ends it)."""
        session, estop = self.session, self.session.safety.estop
        if self._thread.ident is not None and not self._thread.is_alive() and not self._stopped:
            estop.latch("internal fault: the control thread has stopped")
            return  # nothing steps, ticks or answers any more: latched, and shown by the latch
        busy, now = self._busy_since, self._clock()
        if busy is None or now - busy <= self._tick_period:
            return  # the control thread is free (or just busy): its own tick watches (R4)
        if now - busy > self._step_timeout:
            where = session.seams.running or "the control loop"
            estop.latch(f"internal fault: a control step has run for more than "
                        f"{self._step_timeout:g} s (stalled in {where})")
            return
        last = self._last_sample
        if (session.safety.operator is not None and last is not None
                and now - last > session.config.stale_after and self._stale_held != last):
            self._stale_held = last
            estop.hold()
            if self._on_stale is not None:
                self._on_stale()
