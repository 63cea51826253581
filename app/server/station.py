"""Everything one running station holds: built in the app's lifespan, read by the routes."""

from __future__ import annotations

import asyncio
import itertools
import logging
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass, field, replace

import viser

from app.recording import ESTOP, STATE, EstopEvent, Recorder
from app.robot import Robot
from app.scene import ArmScene
from app.server.access import AttemptLimiter, OriginPolicy
from app.server.hub import OBSERVER_RATE, Hub
from app.server.metrics import Metrics
from app.server.people import People
from app.server.pool import SolverPool
from app.server.scene_feed import SceneFeed
from app.server.states import state_message
from app.teleop.control import ControlLoop
from app.teleop.faults import StepFault
from app.teleop.persistence import Persister
from app.teleop.records import TeleopState
from app.teleop.safety import Change, ControlChanged, LatchEvent, SafetyEvent, estop_status
from app.teleop.service import ControlService
from app.teleop.session import TeleopSession
from app.wire.statuses import status_table
from app.wire.teleop import ErrorCode, StateMessage, Welcome, error

log = logging.getLogger(__name__)


@dataclass(frozen=True)
class Access:
    """Who may connect: tokens, origins, caps (see `access`)."""

    operator_token: str
    observer_token: str | None = None
    origins: OriginPolicy = field(default_factory=OriginPolicy)
    max_clients: int = 256
    limiter: AttemptLimiter = field(default_factory=AttemptLimiter)


@dataclass
class Station:
    robot: Robot
    access: Access
    session: TeleopSession  # read-only outside the control loop
    pool: SolverPool
    metrics: Metrics
    hub: Hub
    viser_server: viser.ViserServer
    scene: ArmScene
    loop: asyncio.AbstractEventLoop
    persister: Persister | None = None
    startup_problem: str | None = None
    recorder: Recorder | None = None  # None: operator sessions are not recorded
    control: ControlLoop = field(init=False)
    service: ControlService = field(init=False)  # what clients ask of the control thread
    scene_feed: SceneFeed = field(init=False)
    started: float = field(default_factory=time.monotonic)
    people: People = field(default_factory=People)

    def __post_init__(self) -> None:
        self._loop_thread = threading.get_ident()  # built in the lifespan, on the event loop
        self.estop = self.session.safety.estop  # safety R9: any thread may latch it
        self._last = self.session.state()  # the newest state published (R9's broadcast base)
        # what _show_now changed (stale) in the state it was shown on: void once a newer one is
        # published (a watchdog that looked just before the step ended must not outlast it)
        self._showing: tuple[TeleopState, dict[str, object]] = (self._last, {})
        self._estop_events = itertools.count(1)
        self._estop_event: dict | None = None  # the newest latch or reset, in its wire form
        self.estop.listeners.append(self._latch_changed)
        self.session.safety.listeners.append(self._control_changed)
        self.scene_feed = SceneFeed(self.scene, failed=self._scene_failed)
        self.control = ControlLoop(self.session, self.publish,
                                   self.persister.offer if self.persister else None,
                                   on_stale=self._show_stale)
        self.service = ControlService(self.control)
        self.control.start()

    @property
    def viser_port(self) -> int:
        return self.viser_server.get_port()

    def publish(self, state: TeleopState, received: float | None) -> None:
        """On the control thread: serialise once, fan out on the event loop, draw the scene."""
        server_ms = None if received is None else 1000 * (time.perf_counter() - received)
        self._last = state
        message = self._send(state, server_ms, self.hub.publish_state)
        self.scene_feed.offer(message, state.moving)
        if state.moving:
            self.metrics.solve_seconds.labels(method="dpso", source="teleop").observe(
                state.solve_time_ms / 1000)

    def _send(self, state: TeleopState, server_ms: float | None,
              fan_out: Callable[[str, int], None]) -> StateMessage:
        """Serialise once, record, and hand to the hub on the event loop; returns the message."""
        message = self._message(state, server_ms)
        text = message.model_dump_json()
        self._on_loop(fan_out, text, state.generation)
        self.record(STATE, text)
        return message

    def _message(self, state: TeleopState, server_ms: float | None = None) -> StateMessage:
        """The state's wire form, with what the station adds: the recorder's notice, the
        operator's display name and the newest e-stop event."""
        notice = None if self.recorder is None else self.recorder.failure
        return state_message(state, server_ms, notice, self.people.name(state.operator),
                             self._estop_event)

    def _on_loop(self, fn: Callable[..., None], *args: object) -> None:
        if threading.get_ident() == self._loop_thread:
            fn(*args)
        else:
            self.loop.call_soon_threadsafe(fn, *args)

    # ----- what does not wait for the control thread (safety R9, R11, R12) ---------------------
    def _latch_changed(self, event: LatchEvent) -> None:
        """On the thread that latched or reset: record it with who made it, carry it in every
        state from now on (each page logs it once), and show a latch to every client at once
        (from the newest state; the control thread's next one follows)."""
        name = self.people.name(event.by)
        self._estop_event = {"kind": event.kind, "count": next(self._estop_events),
                             "by": event.by, "by_name": name, "reason": event.reason}
        self.record(ESTOP, EstopEvent(event=event.kind, reason=event.reason,
                                      operator=self.session.safety.operator, by=event.by,
                                      by_name=name))
        if event.kind == "latch":
            self._show_now(event.received)

    def _show_stale(self) -> None:
        """On the watchdog thread, while a control step hangs: the link is stale (R11), unless
        the e-stop is latched (R7: `_show_now`)."""
        c = self.session.config
        self._show_now(None, status="stale", message=f"no gamepad sample for "
                       f"{1000 * c.stale_after:.0f} ms while a control step hangs: holding")

    def _show_now(self, received: float | None, **changes: object) -> None:
        """Show the newest published state with `changes` at once, off the control thread. A
        latched e-stop outranks them (R7: its status and reason, whatever `changes` or a state
        published before the latch say), and a latch that lands while this is sent is shown
        after it, so the last state shown is never one that hides a latch. `received`: when
        the frame that caused it was read (its state's server_ms)."""
        server_ms = None if received is None else 1000 * (time.perf_counter() - received)
        if changes:
            self._showing = (self._last, changes)
        shown_latches = None
        while shown_latches != self.estop.latches:
            shown_latches = self.estop.latches
            self._send(self.shown_state(), server_ms, self.hub.publish_now)

    def shown_state(self) -> TeleopState:
        """The newest state shown, as any thread may show it: the newest published one with
        what `_show_now` changed in it since (a hung step's `stale`), and a latched e-stop
        outranking both (R7: its status and reason, whatever a state published before the latch
        says)."""
        last = self._last
        shown_on, changes = self._showing
        state = replace(last, generation=self.estop.generation,
                        **(changes if shown_on is last else {}))
        reason = self.estop.reason
        if reason is None:
            return state
        status, message = estop_status(reason, self.session.safety.estop_button)
        return replace(state, status=status, message=message, estop=True, estop_reason=reason,
                       needs_rearm=True)

    def _scene_failed(self, exc: Exception) -> None:
        """The 3D view is how the operator sees the arm: a failing scene latches (R12)."""
        if self.estop.latch(StepFault("the 3D scene", exc).reason):
            log.error("the 3D scene failed: e-stop latched", exc_info=exc)

    # ----- the audit trail (app.recording); safe from any thread, never waits for the disk --------
    def record(self, topic: str, payload: object) -> None:
        if self.recorder is not None:
            self.recorder.record(topic, payload)

    # ----- who holds control: the safety rules' events (safety R6, R16) -------------------------
    def _control_changed(self, event: SafetyEvent) -> None:
        """On the control thread, after the session has followed it: the recorder, then the
        hub's roles, each client told (its welcome, and why) before any state that shows it."""
        if not isinstance(event, ControlChanged):
            return
        if self.recorder is not None:
            self.recorder.control_changed(event, self.service.address,
                                          self.session.safety.estop_reason, self.people.name)
        change, client, other = event.change, event.client, event.other
        takeover = self.session.config.takeover_after
        if change is Change.REFUSED:
            held = error(ErrorCode.control_held,
                         f"control is held by {other}; you are an observer until they release "
                         f"it, disconnect, or their link has been stale for {takeover:.0f} s "
                         "(then take it)")
            self._assign(client, "observer", held)
        elif change is Change.RELEASED:
            self._assign(client, "observer")
        elif change is not Change.DISCONNECTED:
            if change is Change.DISPLACED and other is not None:
                self._assign(other, "observer", error(
                    ErrorCode.control_taken,
                    f"your link was stale: {client} took control; you are now an observer"))
            self._assign(client, "operator")

    def _assign(self, client: str, role: str, *before: str) -> None:
        """The client's new role in the hub, with `before` and its welcome as that role."""
        welcome = self.welcome(client, role, self.session.state())
        self._on_loop(self.hub.assign, client, role, [*before, welcome])

    def welcome(self, client_id: str, role: str, state: TeleopState) -> str:
        """The welcome message, with `state` (taken on the control thread, so it is in order
        with the published ones)."""
        c = self.session.config
        return Welcome(
            role=role, client_id=client_id, robot=self.robot.as_dict(),
            mapping=c.mapping.as_dict(), stale_after_ms=1000 * c.stale_after,
            takeover_after_ms=1000 * c.takeover_after, solve_budget_ms=1000 * c.solve_budget,
            observer_rate_hz=OBSERVER_RATE,
            statuses=status_table(), state=self._message(state)).model_dump_json()

    def close(self) -> None:
        """A shutdown: the safety state's clean mark is written last (persistence), unless a
        control step still ran after the loop's stop timeout (the arm may not be where the state
        says: the next start is latched, "stopped uncleanly")."""
        self.hub.stop()
        stopped = self.control.stop()
        if not stopped:
            log.error("a control step was still running at shutdown: the next start is latched")
        if self.recorder is not None:
            self.recorder.close()
        if self.persister is not None:
            self.persister.close(tuple(self.session.joints.tolist()), clean=stopped,
                                 estop_reason=self.estop.reason)
        self.scene_feed.close()
        self.pool.shutdown()
        self.viser_server.stop()
