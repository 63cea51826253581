"""The control loop's watchdogs (safety R4, R11) on a manual clock: mostly the loop is not
started and the test calls its `step` and `watch` itself. The few tests about the loop's own
threads (a watchdog that fails, a control thread that ends, a stop) start it and wait for what
they check; none asserts a window of wall time."""

import threading
import time

import numpy as np
import pytest

from app import ik
from app.teleop.control import STEP_TIMEOUT, TICK_PERIOD, ControlLoop
from app.teleop.mapping import Sample
from app.teleop.records import TeleopConfig
from app.teleop.warm_up import BUTTONS, armed_session

CLIENT = "warm-up"  # the operator `armed_session` claims for
START = 1000.0  # s: the session's clock when it was claimed
PERIOD = 1 / 60  # s between a pad's samples


class Clock:
    def __init__(self) -> None:
        self.now = START

    def __call__(self) -> float:
        return self.now


class HangingSolver:
    """`app.ik.solve` (the seam every solve goes through), hanging until the test lets it go."""

    def __init__(self, monkeypatch) -> None:
        self.real = ik.solve
        self.entered, self.go = threading.Event(), threading.Event()
        monkeypatch.setattr(ik, "solve", self)

    def __call__(self, *args, **kwargs):
        self.entered.set()
        assert self.go.wait(30), "the test never let the solve go"
        return self.real(*args, **kwargs)


class HangingArm:
    """The session's arm backend, hanging in `follow` until the test lets it go (a real
    controller's link that stops answering)."""

    def __init__(self, session) -> None:
        self.real, session.arm = session.arm, self
        self.entered, self.go = threading.Event(), threading.Event()

    def __getattr__(self, name: str):
        return getattr(self.real, name)

    def follow(self, command, dt: float) -> None:
        self.entered.set()
        assert self.go.wait(30), "the test never let the arm backend go"
        self.real.follow(command, dt)


def returns(fn) -> bool:
    """fn() returned within 5 s, run on a thread of its own (so a call that blocks fails the
    test instead of hanging it)."""
    thread = threading.Thread(target=fn, daemon=True)
    thread.start()
    thread.join(5)
    return not thread.is_alive()


def step_on_a_thread(loop: ControlLoop, clock: Clock, seq: int) -> tuple[threading.Thread, float]:
    """A driving sample, then the control step that takes it on a thread of its own (the test
    watches it from this one): the thread, and the clock when the sample was sent."""
    clock.now += PERIOD
    loop.submit(CLIENT, driving(seq), 0.0)
    control = threading.Thread(target=loop.step)
    control.start()
    return control, clock.now


def wait_latched(estop, timeout: float = 5.0) -> None:
    """Until `estop` latches or `timeout` s of real time pass (a watchdog thread of the loop's
    own looks every TICK_PERIOD); the test then asserts the reason."""
    deadline = time.monotonic() + timeout
    while not estop.latched and time.monotonic() < deadline:
        time.sleep(0.01)


def driving(seq: int) -> Sample:
    buttons = [False] * BUTTONS
    buttons[TeleopConfig().mapping.deadman] = True
    return Sample(seq, (0.5, 0.0, 0.0, 0.0), tuple(buttons))


@pytest.fixture
def rig(robot):
    """(loop, clock, published states, stale calls) around an armed rate-mode session."""
    clock, published, stale = Clock(), [], []
    session = armed_session(robot, TeleopConfig(), "rate")
    loop = ControlLoop(session, lambda state, _received: published.append(state),
                       on_stale=lambda: stale.append(clock.now), clock=clock)
    return loop, clock, published, stale


def test_a_silent_link_goes_stale_exactly_after_stale_after(rig):
    loop, clock, published, _ = rig
    stale_after = loop.session.config.stale_after
    clock.now += PERIOD
    loop.submit(CLIENT, driving(1), 0.0)
    loop.step()
    assert published[-1].status in ("moving", "joint_speed_limit")
    moved = published[-1].joints.copy()
    clock.now += stale_after - TICK_PERIOD / 2  # silent, but not for long enough
    loop.step()
    assert published[-1].status != "stale"
    clock.now += TICK_PERIOD  # past stale_after, and the tick is due
    loop.step()
    assert published[-1].status == "stale" and loop.session.safety.estop.holds == 0
    # R4 and R8: held by a controlled stop, braked on the ticks to the rest pose it named then
    rest = np.array(published[-1].stop_joints)
    assert np.abs(rest - moved).max() > 0  # it was moving: the stop has a way to go
    for _ in range(round(3.0 / TICK_PERIOD)):
        clock.now += TICK_PERIOD
        loop.step()
    np.testing.assert_allclose(loop.session.joints, rest, atol=1e-6)
    assert not np.any(published[-1].velocities)


def test_a_hung_step_is_held_stale_then_latched_by_the_watchdog(rig, monkeypatch):
    loop, clock, _, stale = rig
    session = loop.session
    solver = HangingSolver(monkeypatch)
    estop = session.safety.estop
    control, sent = step_on_a_thread(loop, clock, 1)
    try:
        assert solver.entered.wait(30), "the step never reached the solver"
        clock.now += TICK_PERIOD / 2  # busy for less than a tick: the control thread watches
        loop.watch()
        assert estop.holds == 0 and not stale
        clock.now = sent + session.config.stale_after + TICK_PERIOD
        loop.watch()
        assert estop.holds == 1 and stale == [clock.now] and not estop.latched  # R11: held
        loop.watch()
        assert estop.holds == 1 and len(stale) == 1  # once per silent sample
        clock.now = sent + STEP_TIMEOUT + TICK_PERIOD
        loop.watch()
        assert estop.latched
        assert estop.reason == (f"internal fault: a control step has run for more than "
                                f"{STEP_TIMEOUT:g} s (stalled in the solver)")
    finally:
        solver.go.set()
        control.join(30)
    assert not control.is_alive()


@pytest.mark.parametrize("latcher", ["an e-stop press", "the watchdog"])
def test_an_arm_backend_that_hangs_holds_back_neither_the_estop_nor_the_watchdog(rig, latcher):
    """R9, R11: the arm backend is called after the step's R10 check, not under the latch's
    lock (under it, a press waited for the backend, and the watchdog's hold and latch too)."""
    loop, clock, published, stale = rig
    session = loop.session
    for seq in range(1, 31):  # half a second of driving: the arm moves
        clock.now += PERIOD
        loop.submit(CLIENT, driving(seq), 0.0)
        loop.step()
    assert np.abs(published[-1].velocities).max() > 0.01  # moving
    arm, estop = HangingArm(session), session.safety.estop
    control, sent = step_on_a_thread(loop, clock, 31)
    try:
        assert arm.entered.wait(30), "the step never reached the arm backend"
        if latcher == "an e-stop press":
            assert returns(lambda: estop.latch("e-stop pressed by op")), \
                "the e-stop waited for the arm backend"
            assert estop.reason == "e-stop pressed by op"
        else:
            clock.now = sent + session.config.stale_after + TICK_PERIOD
            assert returns(loop.watch), "the watchdog's hold waited for the arm backend"
            assert estop.holds == 1 and stale == [clock.now]
            clock.now = sent + STEP_TIMEOUT + TICK_PERIOD
            assert returns(loop.watch), "the watchdog's latch waited for the arm backend"
            assert estop.reason == (f"internal fault: a control step has run for more than "
                                    f"{STEP_TIMEOUT:g} s (stalled in the arm backend)")
        assert not arm.go.is_set()  # all while the backend still hangs
    finally:
        arm.go.set()
        control.join(30)
    assert not control.is_alive()
    # The step under way when it latched was the last one: from the next, the arm brakes.
    for seq in (32, 33):
        clock.now += PERIOD
        loop.submit(CLIENT, driving(seq), 0.0)
        loop.step()
    assert published[-1].estop and session.output.emergency and session.output.stopping


def test_a_watchdog_whose_stale_display_fails_latches_and_goes_on_watching(robot, monkeypatch):
    """R12 for the watchdog itself: a failure in what it calls (here showing `stale`) latches,
    naming it, and its thread goes on (it died, and no hung step was ever latched again). The
    loop's own threads run here; only the clock is the test's."""
    clock, session = Clock(), armed_session(robot, TeleopConfig(), "rate")

    def failing_display() -> None:
        raise RuntimeError("the hub is gone")

    loop = ControlLoop(session, lambda _state, _received: None, on_stale=failing_display,
                       clock=clock)
    solver, estop = HangingSolver(monkeypatch), session.safety.estop
    loop.start()
    try:
        clock.now += PERIOD
        loop.submit(CLIENT, driving(1), 0.0)
        assert solver.entered.wait(30), "the step never reached the solver"
        clock.now += session.config.stale_after + TICK_PERIOD  # the watchdog's next look
        wait_latched(estop)
        assert estop.reason == ("internal fault: the watchdog failed "
                                "(RuntimeError: the hub is gone)")
        assert estop.holds == 1 and loop._watchdog.is_alive()
    finally:
        solver.go.set()
        loop.stop()


def test_a_latch_listener_that_raises_loses_neither_the_latch_nor_the_control_loop(rig,
                                                                                monkeypatch):
    """R9, R12: what hears a latch (the broadcast, the recorder) cannot undo it or stop the
    latching thread: a failing solve latches, a listener that raises is logged and the next
    listener still hears it, and the control loop answers the next call (the exception used to
    escape the step and end the control thread)."""
    loop, clock, _, _ = rig
    estop = loop.session.safety.estop
    heard = []

    def failing(_event) -> None:
        raise RuntimeError("the event loop is closed")

    estop.listeners[:] = [failing, heard.append]

    def broken_solver(*_args, **_kwargs):
        raise ValueError("no answer")

    monkeypatch.setattr(ik, "solve", broken_solver)
    clock.now += PERIOD
    loop.submit(CLIENT, driving(1), 0.0)
    loop.step()
    assert estop.reason == "internal fault: the solver failed (ValueError: no answer)"
    assert [e.kind for e in heard] == ["latch"]
    answer = loop.call(lambda session: session.state().estop)
    loop.step()
    assert answer.result(timeout=5) is True


@pytest.mark.filterwarnings("ignore::pytest.PytestUnhandledThreadExceptionWarning")  # its end
def test_a_control_thread_that_ends_is_latched_by_the_watchdog(robot, monkeypatch):
    """Defence in depth: every failure inside a step is caught (R12), but a fault in the loop
    itself ended the control thread silently: nothing stepped, ticked or answered, and the
    watchdog, seeing no step under way, took the thread for free."""
    clock, session = Clock(), armed_session(robot, TeleopConfig(), "rate")
    loop = ControlLoop(session, lambda _state, _received: None, clock=clock)

    def broken_step() -> None:
        raise RuntimeError("a bug in the loop")

    monkeypatch.setattr(loop, "step", broken_step)
    estop = session.safety.estop
    loop.start()
    try:
        loop.submit(CLIENT, driving(1), 0.0)  # wakes the control thread into the broken step
        wait_latched(estop)
        assert estop.reason == "internal fault: the control thread has stopped"
    finally:
        loop.stop()


def test_a_stop_with_a_step_still_running_says_so(robot, monkeypatch):
    """The station writes its clean mark only when the loop stopped (`Station.close`)."""
    clock, session = Clock(), armed_session(robot, TeleopConfig(), "rate")
    loop = ControlLoop(session, lambda _state, _received: None, clock=clock)
    solver = HangingSolver(monkeypatch)
    loop.start()
    try:
        clock.now += PERIOD
        loop.submit(CLIENT, driving(1), 0.0)
        assert solver.entered.wait(30), "the step never reached the solver"
        assert loop.stop(timeout=0.2) is False
    finally:
        solver.go.set()
    assert loop.stop() is True


def test_a_free_control_thread_is_left_to_its_own_tick(rig):
    loop, clock, _, stale = rig
    clock.now += PERIOD
    loop.submit(CLIENT, driving(1), 0.0)
    loop.step()
    clock.now += STEP_TIMEOUT * 10  # long silent, but no step runs: R4's tick, not R11
    loop.watch()
    estop = loop.session.safety.estop
    assert estop.holds == 0 and not stale and not estop.latched
