"""The teleop safety rules as one small state machine: no IK, no I/O, no clock of its own.

Callers pass events (samples, commands, claims, ticks) with a monotonic `now`; the machine answers
whether the arm may move this step and, when it may not, which status and message every channel
shows. It is the one authority on who drives: the hub's roles, the recorder and the session follow
the events it emits (R16). Rules (tests/test_safety.py checks them under random interleavings of
events; R1, R6, R7 and R8 amended and R14-R16 added when the authority moved in here):

R1 E-stop latches when an e-stop button is seen pressed in any sample, on an `estop` command from
   any client, and at start-up when the saved state was latched, corrupt or missing (its reason
   then ends "started latched at home": `latched_start`). Only a `reset` from the operator clears
   it, and only while the newest sample has the e-stop button up.
   Nothing else clears it: not a restart, a new operator, a release or a timeout.
R2 The arm may move only when ALL hold: not latched; an operator holds control; its link is fresh;
   the newest sample holds the deadman; the deadman is armed; and nothing since the last step
   asked to hold.
R3 The deadman is armed by being seen released. Taking control, a stale link, an e-stop reset, a
   mode, speed or home change and start-up disarm it: motion then needs a fresh press.
R4 Watchdog: while an operator holds control, no position-pad sample for `stale_after` s makes the
   link stale (hold). The next sample clears stale; the deadman stays disarmed (R3).
R5 Only the operator's samples count; one whose seq is not above the last is dropped; seq restarts
   when control changes hands. Of a batch every sample's buttons are read (a release, an e-stop or
   an edge in any of them takes effect), but only the newest drives the arm.
R6 One operator. Taking control succeeds when nobody holds it or when the holder's link has been
   stale for more than `takeover_after` s (the holder is displaced). Releasing or disconnecting
   leaves nobody in control. Reset, home, mode and speed are the operator's alone. Every change of
   hands, and every claim refused because control is held, is a `ControlChanged` event.
R7 What `status` reports: of the safety statuses that hold (estop, stale, no_operator,
   deadman_released), the first in the status table's order (`app.wire.statuses.STATUSES`, the
   table every welcome sends), over the motion layer's.
R8 Every hold event (R1 latch, R3 disarm, R4 stale, R6 change of hands, a deadman let go) stops the
   arm: it is a `Hold` event, the motion layer drops its goal, and the output stage brakes the arm
   to rest from where it is (a controlled stop; while latched, an e-stop at the maximum
   deceleration), on every step and tick after it, with no step towards a goal in between.
R9 The e-stop waits for nothing. The latch (`EstopLatch`) is the one piece of this state that any
   thread may set: the code that reads a frame latches it at once (an e-stop button in any frame
   from any client, an `estop` command), as do the watchdog and every fault (R12), without waiting
   for a control step. A latch is in force from the moment it is asked: while it is being
   written (R13) no step reaches the arm, which brakes as for an e-stop, and the check a step
   makes (R10) never waits for the disk. A client that connects while a step hangs is welcomed
   from the newest state shown after at most `step_timeout`, so that its frames are read too.
   What hears a latch (the broadcast, the recorder) cannot undo it or stop the thread that
   latched: a listener that raises is logged. A reset clears only the latches its sender could
   have seen: a latch that came after the reset was read stays (refused, `estop_relatched`).
R10 The arm refuses every step after a latch or an outside hold: each control step takes a ticket
   when it starts, and a step whose ticket is older than the newest latch or hold never reaches
   the arm: the ticket is checked just before the step's command is made and handed to the arm.
   The arm backend is called after the check, not under the latch's lock, so a latch never waits
   for it (R9): one that lands while the arm takes a command comes after that step, and the next
   step brakes.
R11 The watchdog does not share the control thread: when a control step has been running for
   more than one tick (so the control thread cannot watch the link itself) while the operator's
   newest sample is older than `stale_after`, it holds (R10) and every channel shows `stale` at
   once; a step that runs for longer than `step_timeout` latches ("internal fault: ...
   stalled"), and so does a control thread that has ended. Either counts as a hold event for
   R3 and R8 (told at the control thread's next event; `status` counts it at once).
R12 Fail-safe steps: an exception anywhere in a control step (solver, arm backend, safety state
   store, scene, publisher) latches with a reason that names the part that failed; every pending
   command is still answered. The watchdog fails safe too: an exception in its look (its
   `stale` display included) latches ("the watchdog failed") and it goes on watching.
   Recording is not safety: a failing recorder stops recording only.
R13 Durable before acknowledged: a latch and a reset are on disk (fsync) before any state that
   shows them exists. A reset that cannot be written is refused (the station stays latched); a
   latch that cannot be written still latches, and says the state can no longer be kept. A disk
   that has not answered within `persistence.LATCH_WRITE_WITHIN` counts as one that cannot be
   written. A station that stopped without its clean-shutdown mark starts latched
   (`persistence`); a stop with a control step still running writes no such mark, and a clean
   stop writes the e-stop as the latch ends first, or no mark.
R14 Pad 1 (the orientation pad of the two-pad layout) drives only while fresh: the motion layer
   gets the operator's newest pad-1 sample while it is at most `stale_after` s old, else none
   (its sticks read as centred); a change of hands forgets it (`pad1`).
R15 Homing ends only at home: `homed(joints)` ends it when every joint is within
   `home_tolerance` of the robot's home, and changes nothing anywhere else.
R16 Events, each typed: `LatchEvent` (latched, reset) on the thread that latched or reset, to the
   latch's listeners; `ControlChanged` (granted, displaced, released, disconnected, refused, with
   the client ids) and `Hold` (its cause) on the control thread, to `Safety.listeners`, after the
   state they report has changed. A refusal is its sender's alone: `Refused` carries its code, and
   its `refusal` is the sender's typed answer.
"""

from __future__ import annotations

import contextlib
import logging
import math
import threading
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from enum import Enum
from typing import Literal

from app.teleop.faults import describe
from app.teleop.mapping import MODES, SPEEDS, PadMapping, Sample, button_edges
from app.wire.statuses import STATUSES

log = logging.getLogger(__name__)


@dataclass(frozen=True)
class Refusal:
    """A request the rules refuse, as its sender is answered: `code` is the protocol's error code."""

    code: str
    message: str


class Refused(Exception):
    """A command that the rules refuse; `code` is the protocol's error code."""

    def __init__(self, code: str, message: str) -> None:
        super().__init__(message)
        self.code = code

    @property
    def refusal(self) -> Refusal:
        return Refusal(self.code, str(self))


def latched_start(problem: str) -> str:
    """R1: the e-stop reason of a station that starts latched because of `problem` (its arm is
    taken to be at home: where it is cannot be known)."""
    return f"{problem}; started latched at home"


@dataclass(frozen=True)
class LatchEvent:
    """A latch or a reset, as the latch's listeners hear of it (the recorder, the broadcast)."""

    kind: str  # "latch" | "reset"
    reason: str  # why it latched (for a reset: the reason it had)
    received: float | None = None  # perf_counter when the frame that latched it was read
    by: str | None = None  # the client that latched or reset it (None: the station itself)


class EstopLatch:
    """R9, R10, R13: the e-stop latch, safe to set from any thread.

    `durable(reason)` writes the new latch state (the reason, or None for a reset) to disk before
    it becomes visible; it raises when it cannot (OSError from the disk, TimeoutError from one
    that does not answer in time; anything else is a bug in the store, treated alike). A latch
    is in force from the moment it is asked: while its write runs, no step reaches the arm
    (`permits`), and `permits` never waits for the disk. `listeners` hear every latch and reset
    on the thread that made it, once it is on disk, to show it at once (they must not block).
    `generation` counts latches, resets and outside holds: a step's ticket (R10)."""

    def __init__(self, reason: str | None = None,
                 durable: Callable[[str | None], None] | None = None) -> None:
        self._reason = reason
        self._durable = durable
        self._lock = threading.RLock()  # the state below: held for no I/O
        self._writes = threading.RLock()  # orders latches and resets, and their writes
        self._writing_latch = False  # a latch on its way to disk: in force, not yet visible
        self.latches = 0  # latches so far: a reset names the count it saw (R9)
        self.holds = 0  # outside holds so far (R11)
        self.generation = 0  # latches, resets and outside holds so far (R10)
        self.listeners: list[Callable[[LatchEvent], None]] = []

    @property
    def reason(self) -> str | None:
        return self._reason

    @property
    def latched(self) -> bool:
        return self._reason is not None

    @property
    def in_force(self) -> bool:
        """Latched, or a latch on its way to disk (R9: the arm brakes as for an e-stop at once)."""
        return self._reason is not None or self._writing_latch

    def latch(self, reason: str, received: float | None = None, by: str | None = None) -> bool:
        """Latch now (written first); False when it was latched already (the first reason
        stays). `received`: when the frame that asked for it was read, if one did; `by`: the
        client that asked, if one did."""
        with self._writes:
            with self._lock:
                if self._reason is not None or self._writing_latch:
                    return False
                self._writing_latch = True  # R10: from here on no step reaches the arm
                self.generation += 1
            try:
                if self._durable is not None:
                    self._durable(reason)
            except Exception as exc:  # R13: latched all the same (whatever failed: a full or
                # silent disk, a bug in the store), and it says why it may not last
                reason = f"{reason}; the safety state can no longer be kept ({describe(exc)})"
            with self._lock:
                self._reason, self._writing_latch = reason, False
                self.latches += 1
                self.generation += 1
        self._tell(LatchEvent("latch", reason, received, by))
        return True

    def clear(self, seen: int | None = None, by: str | None = None) -> None:
        """R9, R13: a reset, written before it is visible; `seen` is the latch count its sender
        had seen (None: no check, in-process callers); `by`: the client that reset it."""
        with self._writes:
            with self._lock:
                if self._reason is None:
                    return
                if seen is not None and seen != self.latches:
                    raise Refused("estop_relatched", "the e-stop latched again after this reset "
                                                     "was sent: check why, then reset again")
            try:
                if self._durable is not None:
                    self._durable(None)
            except Exception as exc:  # the disk's or the store's: refused, still latched
                raise Refused("internal", "the e-stop stays latched: the reset cannot be saved "
                                          f"({describe(exc)})") from None
            with self._lock:
                old, self._reason = self._reason, None
                self.generation += 1
        self._tell(LatchEvent("reset", old, by=by))

    def _tell(self, event: LatchEvent) -> None:
        """Every listener hears it; one that raises is logged and the rest still hear it. The
        latch stands, and the thread that latched (a socket's reader, the watchdog, a failing
        step's handler) goes on: the next state the control thread publishes shows it."""
        for listener in self.listeners:
            try:
                listener(event)
            except Exception:
                log.exception("a listener of the e-stop latch failed on its %s", event.kind)

    def hold(self) -> None:
        """R10, R11: an outside hold (the watchdog): steps already under way are refused."""
        with self._lock:
            self.holds += 1
            self.generation += 1

    def ticket(self) -> int:
        return self.generation

    def permits(self, ticket: int) -> bool:
        """R10: whether a step with `ticket` may reach the arm (no latch or hold since it began).
        Nothing is held after it answers: the arm backend it permits may stall, and a latch must
        not wait for it (R9)."""
        with self._lock:
            return not self.in_force and ticket == self.generation


def estop_status(reason: str, button_held: bool) -> tuple[str, str]:
    """R7's first line: the status and message of a latched e-stop (any thread may show it)."""
    action = ("release the e-stop button, then reset (Start)" if button_held
              else "reset (Start) to resume")
    return "estop", f"e-stop latched: {reason}. Check the arm, then {action}"


class Claim(Enum):
    """What a claim did, as its caller is answered."""

    GRANTED = "granted"  # the client now holds control
    ALREADY = "already"  # it held control already
    HELD = "held"  # someone else holds it, with a live link
    DISPLACED = "displaced"  # granted, and the stale holder lost control


class Change(Enum):
    """How control changed hands (R6), as `ControlChanged` tells it."""

    GRANTED = "granted"  # nobody held control: the client does now
    DISPLACED = "displaced"  # the client took it from `other`, whose link was stale
    RELEASED = "released"  # the client gave it up
    DISCONNECTED = "disconnected"  # the client's link closed while it held control
    REFUSED = "refused"  # the client asked for it, and `other` holds it with a live link


@dataclass(frozen=True)
class ControlChanged:
    """R6, R16: a change of hands, or a claim refused (the hub's roles and the recorder follow)."""

    change: Change
    client: str
    other: str | None = None  # displaced: the stale holder; refused: the holder
    take: bool = False  # asked by a take on an open link (else by an operator's hello)


HoldCause = Literal["latch", "stale", "control", "watchdog", "deadman", "reset", "mode", "speed",
                    "home"]


@dataclass(frozen=True)
class Hold:
    """R8, R16: a hold event; the motion layer stops where the arm is."""

    cause: HoldCause


SafetyEvent = ControlChanged | Hold


@dataclass(frozen=True)
class SafetyConfig:
    stale_after: float = 0.25  # s without a position-pad sample -> stale
    takeover_after: float = 2.0  # s of staleness after which another client may take control
    home: tuple[float, ...] = ()  # rad: the robot's home joints (R15)
    home_tolerance: float = 1e-6  # rad: a joint this close to home is there (R15)


@dataclass(frozen=True)
class Verdict:
    """What the motion layer may do this step: move, or hold with this status and message."""

    go: bool
    status: str = ""
    message: str = ""


@dataclass
class Safety:
    """R1-R16 on the control thread (the latch, R9, is the one part shared with other threads).
    Every event method first applies what other threads did since the last one (`sync`)."""

    mapping: PadMapping = field(default_factory=PadMapping)
    config: SafetyConfig = field(default_factory=SafetyConfig)
    estop: EstopLatch = field(default_factory=EstopLatch)  # R9: shared with every thread
    mode: str = "rate"
    speed: str = "normal"
    operator: str | None = None
    armed: bool = False
    deadman: bool = False
    estop_button: bool = False
    stale: bool = False
    going_home: bool = False  # home asked and not reached (`homing`: whether it still stands)
    seq: int = -1
    last_sample_at: float | None = None
    hold_pending: bool = True  # R8: a hold event since the last step
    previous: Sample | None = None  # the operator's newest position-pad sample
    orientation_pad: Sample | None = None  # and its newest pad-1 sample (R14)
    orientation_pad_at: float = -math.inf
    holds_seen: int = 0  # the latch's outside holds already applied (R11)
    latches_seen: int = 0  # and its latches
    listeners: list[Callable[[SafetyEvent], None]] = field(default_factory=list)  # R16

    @property
    def latched(self) -> bool:
        return self.estop.latched

    @property
    def estop_reason(self) -> str | None:
        return self.estop.reason

    @property
    def homing(self) -> bool:
        """Homing stands: asked, not reached, and no latch since (R1)."""
        return self.going_home and self.estop.latches == self.latches_seen

    @property
    def needs_rearm(self) -> bool:
        """R3: motion needs a fresh deadman press (an outside hold counts at once, R11)."""
        return not self.armed or self.estop.holds != self.holds_seen

    # ----- events ------------------------------------------------------------------------------
    def claim(self, client: str, now: float, take: bool = False) -> tuple[Claim, str | None]:
        """R6: take control; returns the outcome and the holder (held) or the displaced one.
        `take`: asked by a take on an open link (the event says so)."""
        self.sync()
        if self.operator == client:
            return Claim.ALREADY, None
        holder = self.operator
        if holder is not None and not self._displaceable(now):
            self._tell(ControlChanged(Change.REFUSED, client, holder, take))
            return Claim.HELD, holder
        self.operator, self.seq, self.previous = client, -1, None
        self.orientation_pad, self.orientation_pad_at = None, -math.inf
        self.last_sample_at, self.stale, self.deadman = now, False, False
        self.going_home = False
        self._disarm("control")
        change = Change.GRANTED if holder is None else Change.DISPLACED
        self._tell(ControlChanged(change, client, holder, take))
        return (Claim.GRANTED, None) if holder is None else (Claim.DISPLACED, holder)

    def release(self, client: str, disconnected: bool = False) -> bool:
        """R6: the operator gives up control or disconnects; False when it did not hold it."""
        self.sync()
        if self.operator != client:
            return False
        self.operator, self.previous, self.deadman, self.going_home = None, None, False, False
        self.orientation_pad, self.stale = None, False
        self._disarm("control")
        self._tell(ControlChanged(Change.DISCONNECTED if disconnected else Change.RELEASED,
                                  client))
        return True

    def sample(self, client: str, sample: Sample, now: float, latches_seen: int | None = None
               ) -> bool:
        """R1, R3, R4, R5, R14: read one sample's safety content; False when it is dropped.
        `latches_seen`: the latch count when the frame was read (R9: its reset edge clears no
        newer latch)."""
        self.sync()
        if client != self.operator or sample.seq <= self.seq:
            return False
        self.seq = sample.seq
        if sample.button(self.mapping.estop):
            self.latch("e-stop button pressed on the pad")
        if sample.pad != 0:
            self.orientation_pad, self.orientation_pad_at = sample, now
            return True
        self.estop_button = sample.button(self.mapping.estop)
        self.stale = False  # the tick that set it disarmed the deadman (R4)
        self.last_sample_at = now
        edges = button_edges(self.mapping, sample, self.previous)
        self.previous = sample
        if "reset" in edges and not self.estop_button:  # with it held, status() says why not
            with contextlib.suppress(Refused):  # a newer latch, or it cannot be saved: it stays
                self._reset(latches_seen)
        if "mode" in edges:
            self._mode("absolute" if self.mode == "rate" else "rate")
        if "slower" in edges or "faster" in edges:
            i = SPEEDS.index(self.speed) + ("faster" in edges) - ("slower" in edges)
            self._speed(SPEEDS[min(max(i, 0), len(SPEEDS) - 1)])
        if "home" in edges:
            self._home()
        held = sample.button(self.mapping.deadman)
        if not held:
            if self.deadman:
                self._hold_event("deadman")
            self.armed = True
        self.deadman = held
        return True

    def tick(self, now: float) -> bool:
        """R4: the watchdog; True when the link has just gone stale."""
        self.sync()
        if self.operator is None or self.stale or self.last_sample_at is None:
            return False
        if now - self.last_sample_at <= self.config.stale_after:
            return False
        self.stale, self.deadman, self.going_home = True, False, False
        self._disarm("stale")
        return True

    def latch(self, reason: str) -> None:
        """R1: latch the e-stop (the first reason is kept until a reset); it stops homing, and a
        new latch is a hold (R8)."""
        self.estop.latch(reason)
        self.sync()
        self.going_home = False

    def reset(self, client: str, latches_seen: int | None = None) -> None:
        """R1: clear a latched e-stop; refused unless the operator asks with the button up (and,
        R9 and R13, when a newer latch came or the reset cannot be saved)."""
        self.sync()
        self._only_operator(client, "reset the e-stop")
        if self.latched and self.estop_button:
            raise Refused("estop_held", "release the e-stop button before resetting")
        self._reset(latches_seen)

    def sync(self) -> None:
        """R11: apply what other threads did since the last event: an outside hold disarms (R3)
        and stops the motion (R8); a latch stops homing (R1) and stops the motion."""
        if self.estop.holds != self.holds_seen:
            self.holds_seen = self.estop.holds
            self._disarm("watchdog")
        if self.estop.latches != self.latches_seen:
            self.latches_seen = self.estop.latches
            self.going_home = False
            self._hold_event("latch")

    def set_mode(self, client: str, mode: str) -> None:
        self.sync()
        self._only_operator(client, "change the mode")
        if mode not in MODES:
            raise Refused("bad_command", f"mode must be one of {list(MODES)}")
        self._mode(mode)

    def set_speed(self, client: str, speed: str) -> None:
        self.sync()
        self._only_operator(client, "change the speed")
        if speed not in SPEEDS:
            raise Refused("bad_command", f"speed must be one of {list(SPEEDS)}")
        self._speed(speed)

    def home(self, client: str) -> None:
        self.sync()
        self._only_operator(client, "home the arm")
        self._home()

    def homed(self, joints: Sequence[float]) -> bool:
        """R15: the motion layer's arm is at `joints` after a homing step; True when that ends
        homing (every joint within `home_tolerance` of home). Called during a step: it tells no
        event (what other threads did waits for the next one)."""
        home = self.config.home
        if not self.homing or len(joints) != len(home):
            return False
        if any(abs(q - h) > self.config.home_tolerance for q, h in zip(joints, home, strict=True)):
            return False
        self.going_home = False
        return True

    # ----- answers -----------------------------------------------------------------------------
    def verdict(self) -> Verdict:
        """R2 for this step; a step that is not allowed to move is a hold (R8)."""
        self.sync()
        status = self.status()
        if status is not None:
            self.hold_pending = False
            return Verdict(False, *status)
        if self.hold_pending:
            self.hold_pending = False
            return Verdict(False, "holding", "held for one step: press the deadman to go on")
        return Verdict(True)

    def pad1(self, now: float) -> Sample | None:
        """R14: the operator's newest pad-1 sample while it is fresh, else None."""
        if now - self.orientation_pad_at > self.config.stale_after:
            return None
        return self.orientation_pad

    def status(self) -> tuple[str, str] | None:
        """R7: the status that overrides the motion layer's, with its message; None: none does.
        It changes nothing: what other threads did since the last event already counts."""
        holding: dict[str, str] = {}
        reason = self.estop_reason
        if reason is not None:
            holding["estop"] = estop_status(reason, self.estop_button)[1]
        if self.stale:
            holding["stale"] = (f"no gamepad sample for {1000 * self.config.stale_after:.0f} ms: "
                                "holding; release and press the deadman to resume")
        if self.operator is None:
            holding["no_operator"] = "nobody is operating: the arm holds"
        goal = "go home" if self.homing else "move"
        if not self.deadman:
            holding["deadman_released"] = f"hold the deadman (LB) to {goal}"
        elif self.needs_rearm:
            holding["deadman_released"] = f"release and press the deadman (LB) again to {goal}"
        return next(((name, holding[name]) for name in STATUSES if name in holding), None)

    # ----- rules' helpers ----------------------------------------------------------------------
    def _displaceable(self, now: float) -> bool:
        last = self.last_sample_at
        return last is not None and now - last > self.config.stale_after + self.config.takeover_after

    def _only_operator(self, client: str, what: str) -> None:
        if client != self.operator:
            raise Refused("read_only", f"only the operator may {what}")

    def _reset(self, latches_seen: int | None = None) -> None:
        if self.latched:
            self.estop.clear(latches_seen, by=self.operator)
            self._disarm("reset")

    def _mode(self, mode: str) -> None:
        if mode != self.mode:
            self.mode, self.going_home = mode, False
            self._disarm("mode")

    def _speed(self, speed: str) -> None:
        if speed != self.speed:
            self.speed = speed
            self._disarm("speed")

    def _home(self) -> None:
        if not self.going_home:
            self.going_home = True
            self._disarm("home")

    def _disarm(self, cause: HoldCause) -> None:
        self.armed = False
        self._hold_event(cause)

    def _hold_event(self, cause: HoldCause) -> None:
        self.hold_pending = True
        self._tell(Hold(cause))

    def _tell(self, event: SafetyEvent) -> None:
        for listener in self.listeners:
            listener(event)
