"""The control loop's watchdogs (safety R4, R11) on a manual clock: the loop is not started, the
test calls its `step` and `watch` itself, so no test sleeps and no window of wall time is asserted."""

import threading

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
    clock.now += PERIOD
    loop.submit(CLIENT, driving(1), 0.0)
    sent = clock.now
    control = threading.Thread(target=loop.step)
    control.start()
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


def test_a_free_control_thread_is_left_to_its_own_tick(rig):
    loop, clock, _, stale = rig
    clock.now += PERIOD
    loop.submit(CLIENT, driving(1), 0.0)
    loop.step()
    clock.now += STEP_TIMEOUT * 10  # long silent, but no step runs: R4's tick, not R11
    loop.watch()
    estop = loop.session.safety.estop
    assert estop.holds == 0 and not stale and not estop.latched
