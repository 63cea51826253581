"""Fail-safe control steps (safety R9-R13) under injected faults, through the real app in a real
uvicorn server: a solver that raises or stalls (`app.ik.solve`, the seam every solve goes
through), an arm backend that raises, a safety state store that fills up, a recorder that fails.
The figures (latencies over many tries) are `python -m app bench faults`'; here the behaviours.
"""

import contextlib
import errno
import threading
import time

import numpy as np
import pytest
from live_server import live_server
from silent_disk import SilentDisk
from teleop_client import DEADMAN, ESTOP, Pad, operator_pad

from app import ik
from app.recording import _File

pytestmark = pytest.mark.e2e
MOVE = (0.6, 0.2, 0, 0)


def state_until(pad, predicate, timeout=5.0):
    return pad.recv_until(lambda m: m["type"] == "state" and predicate(m), timeout)


def drive_until_moving(pad, axes=MOVE):
    for _ in range(60):
        state = pad.sample(axes, (DEADMAN,))
        if state["status"] in ("moving", "joint_speed_limit"):
            return state
        if state["needs_rearm"]:  # a stale link on a loaded machine: press the deadman afresh
            pad.sample()
        time.sleep(1 / 60)
    raise AssertionError(f"the arm did not move: {state}")


def rearm(pad):
    """Reset the e-stop, then release and press the deadman again."""
    pad.sample()
    pad.command("reset")
    state_until(pad, lambda m: not m["estop"])
    pad.sample()
    return drive_until_moving(pad)


class FaultySolver:
    """`app.ik.solve` as a test wants it: raising or stalling on demand, else the real one."""

    def __init__(self, monkeypatch):
        self.real = ik.solve
        self.raises: Exception | None = None
        self.stall = 0.0
        self.stalling = threading.Event()  # set while a stalled solve sleeps
        monkeypatch.setattr(ik, "solve", self)

    def __call__(self, *args, **kwargs):
        if self.raises is not None:
            raise self.raises
        if self.stall:
            stall, self.stall = self.stall, 0.0
            self.stalling.set()
            time.sleep(stall)
            self.stalling.clear()
        return self.real(*args, **kwargs)


@pytest.fixture
def station():
    with live_server() as server:
        yield server


def test_a_solver_that_raises_latches_naming_it_and_answers_what_follows(station, monkeypatch):
    solver = FaultySolver(monkeypatch)
    pad = operator_pad(station)
    drive_until_moving(pad)
    solver.raises = RuntimeError("injected solver failure")
    pad.sample((0.1, 0.6, 0, 0), (DEADMAN,), wait=False)
    pad.command("home")  # in the same batch as the failing sample: still answered
    state = state_until(pad, lambda m: m["estop"])
    assert state["estop_reason"].startswith(
        "internal fault: the solver failed (RuntimeError: injected solver failure)")
    pad.client.ping(t=7.0)  # the socket still reads: the pong comes back
    assert pad.recv_until(lambda m: m["type"] == "pong")["t"] == 7.0
    solver.raises = None
    joints = np.array(rearm(pad)["joints"])  # the fault is gone: the reset works as usual
    assert np.isfinite(joints).all()
    pad.close()


def test_a_stalled_solve_holds_back_neither_the_estop_nor_stale(station, monkeypatch):
    solver = FaultySolver(monkeypatch)
    pad = operator_pad(station)
    observer = Pad(station, role="observer")
    for how in ("command", "button"):
        before = np.array(drive_until_moving(pad)["joints"])
        solver.stall = 2.0
        pad.sample((0.1, 0.6, 0, 0), (DEADMAN,), wait=False)
        assert solver.stalling.wait(2)
        if how == "command":
            pad.command("estop")
        else:
            pad.sample((0.1, 0.6, 0, 0), (DEADMAN, ESTOP), wait=False)
        for client in (pad, observer):  # both see it while the solve still hangs
            state = state_until(client, lambda m: m["estop"])
            assert solver.stalling.is_set(), f"{how}: the latch waited for the solver"
            assert "pressed" in state["estop_reason"]
        while solver.stalling.is_set():
            time.sleep(0.05)
        after = state_until(pad, lambda m: m["estop"] and m["seq"] >= pad.seq)
        np.testing.assert_allclose(after["joints"], before, atol=0.05)  # one 60 Hz step at most
        pad.sample((0, 0, 0, 0), ())
        pad.command("reset")
        state_until(pad, lambda m: not m["estop"])
        pad.sample()
    observer.close()
    # stale while a step hangs: the operator goes silent during the stall
    drive_until_moving(pad)
    observer = Pad(station, role="observer")  # sees only what comes from now on
    solver.stall = 1.5
    pad.sample((0.1, 0.6, 0, 0), (DEADMAN,), wait=False)
    assert solver.stalling.wait(2)
    state = state_until(observer, lambda m: m["status"] in ("stale", "estop"), timeout=1.0)
    assert state["status"] == "stale" and solver.stalling.is_set()
    # and a step that runs past its timeout latches, saying where it stalled
    state = state_until(observer, lambda m: m["estop"], timeout=2.0)
    assert "stalled in the solver" in state["estop_reason"] and solver.stalling.is_set()
    pad.close()
    observer.close()


def test_a_latched_estop_is_never_shown_as_stale_while_a_step_hangs(station, monkeypatch):
    """R7 over R11: the watchdog's `stale` (a hung step, a silent operator) does not replace a
    latched e-stop's status in what every client sees: it was shown as `stale` from 250 ms
    after the operator's last sample until the hung step ended."""
    solver = FaultySolver(monkeypatch)
    pad = operator_pad(station)
    observer = Pad(station, role="observer")
    drive_until_moving(pad)
    solver.stall = 1.5  # past stale_after and the step timeout
    pad.sample(MOVE, (DEADMAN,), wait=False)
    assert solver.stalling.wait(2)
    pad.command("estop")  # then silent
    shown = []
    for client in (pad, observer):
        shown.append(state_until(client, lambda m: m["estop"]))
    while solver.stalling.is_set():
        for client in (pad, observer):
            with contextlib.suppress(TimeoutError):
                shown.append(state_until(client, lambda m: True, timeout=0.1))
    assert all(m["estop"] and m["status"] == "estop" for m in shown), \
        [(m["status"], m["estop"]) for m in shown]
    pad.close()
    observer.close()


def test_a_newcomer_is_welcomed_and_can_press_the_estop_while_a_step_hangs(station, monkeypatch):
    """R9 for a client that connects while a control step hangs: its hello waited for the
    control thread (its welcome's state is taken there), so until the step ended it had no
    welcome, and its frames, an e-stop among them, were not read. Now it is welcomed as an
    observer from the newest state shown, and its e-stop latches at once; an operator's hello
    is told why it is an observer, and is granted control once the step ends."""
    solver = FaultySolver(monkeypatch)
    # the watchdog does not latch this stall (it would again at every look): the newcomer's
    # e-stop is then the latch, and shows that its frame was read during the stall
    monkeypatch.setattr(station.station.control, "_step_timeout", 60.0)
    pad = operator_pad(station)
    drive_until_moving(pad)
    solver.stall = 6.0  # two welcome waits, and an e-stop
    pad.sample(MOVE, (DEADMAN,), wait=False)
    assert solver.stalling.wait(2)
    pad.close()  # its disconnect waits behind the hung step too
    observer = Pad(station, role="observer")
    assert observer.first["type"] == "welcome" and observer.first["role"] == "observer"
    assert solver.stalling.is_set(), "the welcome waited for the hung step"
    assert observer.first["state"]["status"] == "stale"  # what the others are shown (R11)
    operator = Pad(station)
    assert solver.stalling.is_set(), "the operator's answer waited for the hung step"
    assert operator.first["type"] == "error" and operator.first["code"] == "control_busy"
    welcome = operator.recv_until(lambda m: m["type"] == "welcome")
    assert welcome["role"] == "observer" and welcome["state"]["status"] == "stale"
    assert solver.stalling.is_set()
    observer.command("estop")  # read and latched at once, while the step still hangs
    state = state_until(operator, lambda m: m["estop"])
    assert solver.stalling.is_set(), "the newcomer's e-stop waited for the hung step"
    assert state["estop_event"]["by"] == observer.first["client_id"]
    # once the step ends, the claim made during it is answered: control is granted
    welcome = operator.recv_until(lambda m: m["type"] == "welcome", timeout=10)
    assert welcome["role"] == "operator" and not solver.stalling.is_set()
    observer.close()
    operator.close()


def test_an_arm_backend_that_raises_latches_naming_it(station):
    pad = operator_pad(station)
    drive_until_moving(pad)
    session = station.station.session
    real, calls = session.arm, []

    class BrokenArm:
        def measured(self):
            return real.measured()

        def velocities(self):
            return real.velocities()

        def follow(self, command, dt):
            calls.append(dt)
            raise OSError("servo amplifier not answering")

        def following_error(self):
            return None

    session.arm = BrokenArm()
    try:
        pad.sample((0.1, 0.6, 0, 0), (DEADMAN,), wait=False)
        state = state_until(pad, lambda m: m["estop"])
        assert state["estop_reason"].startswith(
            "internal fault: the arm backend failed (OSError: servo amplifier not answering)")
        assert calls
    finally:
        session.arm = real
    rearm(pad)
    pad.close()


def test_a_full_state_directory_latches_and_refuses_resets_until_it_is_writable(tmp_path):
    with live_server(state_dir=tmp_path) as server:
        store = server.station.persister.store
        real = store.save, store.save_latch
        pad = operator_pad(server)
        drive_until_moving(pad)

        def full(*_args, **_kwargs):
            raise OSError(errno.ENOSPC, "No space left on device")

        store.save = store.save_latch = full  # a full disk fails both files
        try:
            pad.command("mode", value="absolute")  # a setting that must reach the disk at once
            state = state_until(pad, lambda m: m["estop"])
            assert "the safety state can no longer be kept" in state["estop_reason"]
            assert "No space left on device" in state["estop_reason"]
            pad.sample()
            pad.command("reset")
            error = pad.recv_until(lambda m: m["type"] == "error")
            assert error["code"] == "internal" and "cannot be saved" in error["message"]
            assert state_until(pad, lambda m: True)["estop"]
        finally:
            store.save, store.save_latch = real
        rearm(pad)
        pad.close()


def test_an_estop_on_a_disk_that_stops_answering_stops_the_arm_and_shows_within_the_limit(
        tmp_path):
    """R9 over R13 when the disk goes silent: the press used to wait for the e-stop record's
    write on the websocket's reader (the event loop) and on the control thread, for as long as
    the disk did not answer: no state, no braking. Now the arm is refused from the press on,
    every channel shows the latch once its write gives up (LATCH_WRITE_WITHIN), and a reset is
    refused until the disk answers again."""
    with live_server(state_dir=tmp_path) as server:
        pad = operator_pad(server)
        observer = Pad(server, role="observer")
        drive_until_moving(pad)
        disk = SilentDisk(server.station.persister.store, "save_latch")
        try:
            pad.sample((0.1, 0.6, 0, 0), (DEADMAN, ESTOP), wait=False)
            for client in (pad, observer):
                state = state_until(client, lambda m: m["estop"], timeout=10)
                assert "the safety state can no longer be kept" in state["estop_reason"]
                assert "did not answer within" in state["estop_reason"]
            time.sleep(0.5)  # an e-stop stops within its braking distance: at rest by now
            first = state_until(pad, lambda m: True)
            time.sleep(0.2)
            np.testing.assert_allclose(state_until(pad, lambda m: True)["joints"],
                                       first["joints"], atol=1e-9)
            pad.sample()
            pad.command("reset")
            error = pad.recv_until(lambda m: m["type"] == "error", timeout=10)
            assert error["code"] == "internal" and "cannot be saved" in error["message"]
            assert state_until(pad, lambda m: True)["estop"]
        finally:
            disk.restore()
        rearm(pad)
        pad.close()
        observer.close()


def test_a_setting_on_a_silent_disk_fails_its_step_safe_and_the_control_thread_goes_on(
        tmp_path):
    """R12 on a disk that stops answering: a mode change, written before its step returns,
    used to hold the control thread in the write (the watchdog then latched it as stalled, and
    nothing braked the arm meanwhile). Now the write gives up after LATCH_WRITE_WITHIN: the
    step fails safe naming the store, and the control thread goes on."""
    with live_server(state_dir=tmp_path) as server:
        pad = operator_pad(server)
        drive_until_moving(pad)
        disk = SilentDisk(server.station.persister.store, "save", "save_latch")
        try:
            pad.command("mode", value="absolute")
            state = state_until(pad, lambda m: m["estop"], timeout=10)
            assert state["estop_reason"].startswith(
                "internal fault: the safety state store failed (TimeoutError: the disk did not "
                "answer within"), state["estop_reason"]
            assert "stalled" not in state["estop_reason"]
        finally:
            disk.restore()
        rearm(pad)
        pad.close()


def test_a_failing_recorder_stops_recording_and_says_so_while_the_arm_goes_on(
        tmp_path, monkeypatch):
    with live_server(state_dir=tmp_path) as server:
        pad = operator_pad(server)
        drive_until_moving(pad)

        def full(*_args, **_kwargs):
            raise OSError(errno.ENOSPC, "No space left on device")

        monkeypatch.setattr(_File, "add", full)
        for _ in range(60):
            state = pad.sample((0.1, 0.6, 0, 0), (DEADMAN,))
            if state["notice"]:
                break
            time.sleep(1 / 60)
        assert state["notice"].startswith("recording stopped: OSError")
        assert not state["estop"]
        assert drive_until_moving(pad, (-0.3, 0.5, 0, 0))["notice"]  # recording is not safety
        pad.close()


def test_a_failing_3d_scene_latches_naming_it(station, monkeypatch):
    """The operator drives by the 3D view: a scene that cannot draw is a fault (R12)."""
    pad = operator_pad(station)
    drive_until_moving(pad)

    def broken(*_args, **_kwargs):
        raise RuntimeError("injected drawing failure")

    monkeypatch.setattr(station.station.scene, "show_state", broken)
    pad.sample((0.1, 0.6, 0, 0), (DEADMAN,), wait=False)
    state = state_until(pad, lambda m: m["estop"])
    assert state["estop_reason"].startswith(
        "internal fault: the 3D scene failed (RuntimeError: injected drawing failure)")
    pad.close()
