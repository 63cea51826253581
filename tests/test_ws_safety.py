"""The teleop websocket's safety under floods, hostile clients, silent links and restarts.

The shared station process (and, for other settings, uvicorn servers of their own) with real
websocket clients; the figures (latencies, rates) are the fault
benchmark's (`python -m app bench faults`): here the behaviours are asserted.
"""

import contextlib
import json
import logging
import threading
import time

import numpy as np
import pytest
import viser
from live_server import TOKEN, live_server
from teleop_client import DEADMAN, ESTOP, Pad, operator_pad
from test_faults import drive_until_moving
from websockets.exceptions import ConnectionClosed, InvalidStatus
from websockets.sync.client import connect

from app.bench.netfaults import SilentLink
from app.server.access import AttemptLimiter, OriginPolicy
from app.server.station import Access
from app.teleop.persistence import FILE_NAME

pytestmark = [pytest.mark.e2e, pytest.mark.drives_arm]  # a real server (tests/live_server.py) or process

MOVING = {"moving", "joint_speed_limit", "workspace_limit", "singularity", "orientation_limited",
          "homing"}  # the arm follows


def raw_client(server, **kwargs):
    return connect(server.ws_url + "/ws/teleop", open_timeout=10, **kwargs)


def hello(ws, role="observer", token=None):
    ws.send(json.dumps({"type": "hello", "role": role, "token": token}))
    return json.loads(ws.recv(timeout=5))


def closed(ws, timeout=3.0):
    """True when the server closes the socket within `timeout` (messages before it are read)."""
    deadline = time.monotonic() + timeout
    try:
        while time.monotonic() < deadline:
            ws.recv(timeout=max(0.01, deadline - time.monotonic()))
    except ConnectionClosed:
        return True
    except TimeoutError:
        return False
    return False


class Streamer:
    """An operator streaming samples on its own thread at `rate` Hz (deadman held, stick on)."""

    def __init__(self, server, rate=120.0, axes=(0.3, 0, 0, 0)):
        self.pad = operator_pad(server)
        self.rate, self.axes = rate, axes
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, daemon=True)
        self._thread.start()

    def _run(self):
        while not self._stop.is_set():
            self.pad.sample(self.axes, (DEADMAN,), wait=False)
            time.sleep(1 / self.rate)

    def stop(self):
        self._stop.set()
        self._thread.join(timeout=5)
        self.pad.close()


@pytest.fixture
def log_errors():
    """Every ERROR record (with or without a traceback) logged while the test runs."""
    records = []

    class Collect(logging.Handler):
        def emit(self, record):
            records.append(record)

    handler = Collect(level=logging.ERROR)
    logging.getLogger().addHandler(handler)
    yield records
    logging.getLogger().removeHandler(handler)


# ----- the protocol's first answer (issue 11) ----------------------------------------------------
def test_first_message_is_welcome_or_error_while_an_operator_streams(server):
    streamer = Streamer(server, rate=120)
    try:
        for i in range(40):
            with raw_client(server) as ws:
                role = "observer" if i % 2 else "operator"
                first = hello(ws, role, TOKEN)
                assert first["type"] in ("welcome", "error"), first
                if role == "operator":  # control is held: an error, then an observer's welcome
                    assert first["type"] == "error" and first["code"] == "control_held", first
                    second = json.loads(ws.recv(timeout=5))
                    assert second["type"] == "welcome" and second["role"] == "observer", second
                else:
                    assert first["role"] == "observer"
    finally:
        streamer.stop()


def test_after_take_the_new_role_is_announced_before_any_state_that_shows_it(server):
    first = operator_pad(server)
    second = Pad(server)
    try:
        assert second.first["code"] == "control_held"
        me = second.recv_until(lambda m: m["type"] == "welcome")["client_id"]
        first.command("release")
        first.recv_until(lambda m: m["type"] == "welcome" and m["role"] == "observer")
        second.command("take", token=TOKEN)
        while True:
            msg = second.recv()
            if msg["type"] == "welcome":
                assert msg["role"] == "operator"
                break
            assert msg["type"] != "state" or msg["operator"] != me, msg
    finally:
        first.close()
        second.close()


def test_a_bad_hello_gets_its_error_and_nothing_else(server):
    streamer = Streamer(server, rate=120)
    try:
        for message in ('{"type": "gamepad"}', "nope", '{"type": "hello", "role": "pilot"}'):
            with raw_client(server) as ws:
                ws.send(message)
                assert json.loads(ws.recv(timeout=5))["code"] == "bad_hello"
                with pytest.raises(ConnectionClosed):
                    ws.recv(timeout=3)
    finally:
        streamer.stop()


# ----- floods ----------------------------------------------------------------------------------------
def test_a_flood_is_coalesced_and_a_release_in_it_holds_at_once(server):
    pad = operator_pad(server)
    try:
        for _ in range(2000):  # as fast as this client can send: far above what the server steps
            pad.sample((1, 0.3, 0, 0), (DEADMAN,), wait=False)
        release = pad.seq + 1
        pad.sample((1, 0.3, 0, 0), (), wait=False)
        for _ in range(200):  # the stick stays pushed; the deadman stays up
            pad.sample((1, 0.3, 0, 0), (), wait=False)
        states = []
        deadline = time.monotonic() + 15
        while time.monotonic() < deadline:
            msg = pad.recv()
            if msg["type"] == "state":
                states.append(msg)
                if msg["seq"] == pad.seq:
                    break
        assert states[-1]["seq"] == pad.seq
        assert len(states) < 2201, "every sample got its own step: nothing was coalesced"
        after = [s for s in states if s["seq"] >= release]
        # one controlled stop from the release on, never replaced by the samples after it. The
        # client sends nothing after its flood, so on a loaded machine the link can go stale
        # (R4, a hold too) before the last sample's state: stale may show, motion never.
        statuses = [(s["seq"], s["status"], s["message"]) for s in after]
        holding = ("stopping", "deadman_released", "stale")
        assert after and all(status in holding for _, status, _ in statuses), statuses
        assert all(np.array_equal(s["stop_joints"], after[0]["stop_joints"]) for s in after)
    finally:
        pad.close()


def test_an_estop_in_a_flood_latches(server):
    pad = operator_pad(server)
    try:
        for _ in range(1000):
            pad.sample((1, 0, 0, 0), (DEADMAN,), wait=False)
        pad.sample((1, 0, 0, 0), (DEADMAN, ESTOP), wait=False)
        for _ in range(500):
            pad.sample((1, 0, 0, 0), (DEADMAN,), wait=False)
        last = pad.recv_until(lambda m: m["type"] == "state" and m["seq"] == pad.seq, timeout=15)
        assert last["status"] == "estop" and last["estop"]
        assert "pad" in last["estop_reason"]
    finally:
        pad.command("reset")
        pad.close()


def test_observers_are_throttled_and_a_stuck_one_slows_nobody(server):
    # They read nothing after hello; closing one does not wait for its backed-up stream.
    stuck = [raw_client(server, max_queue=1, close_timeout=0.1) for _ in range(10)]
    for ws in stuck:
        hello(ws)
    watcher = Pad(server, role="observer")
    pad = operator_pad(server)
    try:
        t0 = time.monotonic()
        sent = replies = 0
        while time.monotonic() - t0 < 2.0:
            sent += 1
            state = pad.sample((0.3, 0, 0, 0), (DEADMAN,))  # waits for this sample's state
            replies += state is not None
            time.sleep(1 / 240)
        seen = 0
        try:
            while True:
                msg = watcher.recv(timeout=0.2)
                seen += msg["type"] == "state"
        except TimeoutError:
            pass
        elapsed = time.monotonic() - t0
        assert replies == sent  # the operator got an answer to every sample
        assert seen <= 30 * elapsed + 5, f"an observer got {seen} states in {elapsed:.1f} s"
        assert seen >= 10
    finally:
        pad.close()
        watcher.close()
        for ws in stuck:
            ws.close()


# ----- hostile frames ------------------------------------------------------------------------------
@pytest.mark.parametrize("frame, code", [
    ('{"type": "gamepad", "seq": ' + "9" * 4400 + ', "axes": [], "buttons": []}', "bad_json"),
    ("[" * 5000 + "]" * 5000, "bad_json"),
    ('{"type": "command", "action": ["home"]}', "bad_command"),
    ('{"type": "command", "action": "mode", "value": {"a": [1]}}', "bad_command"),
    ('{"type": "gamepad", "seq": 1, "axes": [1e999], "buttons": []}', "bad_sample"),
    ('{"type": "gamepad", "seq": 1, "axes": [true], "buttons": []}', "bad_sample"),
    ('{"type": "gamepad", "seq": "1", "axes": [], "buttons": []}', "bad_sample"),
    ('{"type": {"nested": 1}}', "bad_message"),
    ('{"type": "hello", "role": "observer"}', "bad_message"),
    ('"just a string"', "bad_message"),
    ('{"type": "gamepad", "seq": 1, "axes": [], "buttons": [], "x' + "y" * 5000 + '": 1}',
     "bad_sample"),
])
def test_hostile_frames_get_a_code_and_the_socket_stays(server, log_errors, frame, code):
    with raw_client(server) as ws:
        assert hello(ws)["type"] == "welcome"
        ws.send(frame)
        deadline = time.monotonic() + 5
        while True:
            msg = json.loads(ws.recv(timeout=max(0.01, deadline - time.monotonic())))
            if msg["type"] == "error":
                break
        assert msg["code"] == code, msg
        assert len(msg["message"]) <= 300
        ws.send(json.dumps({"type": "ping", "t": 1}))
        while msg["type"] != "pong":
            msg = json.loads(ws.recv(timeout=5))
    assert not log_errors, [r.getMessage() for r in log_errors]


def test_binary_and_oversized_frames(server):
    with raw_client(server) as ws:
        hello(ws)
        ws.send(b"\x00\x01")
        codes = {json.loads(ws.recv(timeout=5)).get("code")}
        ws.send(json.dumps({"type": "ping", "pad": "x" * 20000}))
        while "too_large" not in codes:
            codes.add(json.loads(ws.recv(timeout=5)).get("code"))
        assert "bad_message" in codes


def test_a_client_that_keeps_sending_bad_frames_is_closed(server):
    with raw_client(server) as ws:
        hello(ws)
        with contextlib.suppress(ConnectionClosed):  # the server may close before the 40th
            for _ in range(40):
                ws.send("not json")
        codes = []
        with pytest.raises(ConnectionClosed):
            while True:
                msg = json.loads(ws.recv(timeout=5))
                codes.append(msg.get("code"))
        assert codes[-1] == "rate_limited" and "bad_json" in codes


# ----- tokens and origins --------------------------------------------------------------------------
def test_wrong_take_tokens_close_the_socket_after_three(server):
    with raw_client(server) as ws:
        hello(ws)
        codes = []
        for i in range(3):
            ws.send(json.dumps({"type": "command", "action": "take", "token": f"guess-{i}"}))
        with pytest.raises(ConnectionClosed):
            while True:
                msg = json.loads(ws.recv(timeout=5))
                if msg["type"] == "error":
                    codes.append(msg["code"])
        assert codes == ["bad_token"] * 3


def test_repeated_failures_from_one_address_back_off():
    access = Access(TOKEN, limiter=AttemptLimiter(free_failures=2))
    with live_server(access=access) as server:
        for _ in range(2):
            with raw_client(server) as ws:
                assert hello(ws, "operator", "wrong")["code"] == "bad_token"
        with raw_client(server) as ws:
            assert hello(ws, "operator", "wrong")["code"] == "bad_token"  # starts a backoff
        with raw_client(server) as ws:  # now even the right token waits
            refused = hello(ws, "operator", TOKEN)
            assert refused["code"] == "too_many_attempts" and "retry in" in refused["message"]
        time.sleep(1.1)
        with raw_client(server) as ws:
            assert hello(ws, "operator", TOKEN)["type"] == "welcome"


def test_origins(server):
    own = f"http://127.0.0.1:{server.port}"
    with raw_client(server, origin=own) as ws:
        assert hello(ws)["type"] == "welcome"
    with raw_client(server, origin="http://evil.example") as ws:
        msg = json.loads(ws.recv(timeout=5))
        assert msg["code"] == "origin_not_allowed" and "evil.example" in msg["message"]
        assert closed(ws)
    with raw_client(server) as ws:  # no Origin: not a browser, the token governs
        assert hello(ws)["type"] == "welcome"
    viser_protocol = [f"viser-v{viser.__version__}"]
    with connect(f"{server.ws_url}/viser", origin=own, subprotocols=viser_protocol,
                 open_timeout=5) as ws:
        assert ws.recv(timeout=5)  # the scene's first messages
    with pytest.raises(InvalidStatus):
        connect(f"{server.ws_url}/viser", origin="http://evil.example",
                subprotocols=viser_protocol, open_timeout=5)


def test_allowed_origin_and_observer_token_and_cap():
    access = Access(TOKEN, observer_token="watch", max_clients=3,
                    origins=OriginPolicy.of(["https://control-room.example"]))
    with live_server(access=access) as server:
        with raw_client(server, origin="https://control-room.example") as ws:
            assert hello(ws, "observer", "watch")["type"] == "welcome"
        with raw_client(server) as ws:
            assert hello(ws, "observer")["code"] == "bad_token"
        with raw_client(server) as ws:
            assert hello(ws, "observer", TOKEN)["type"] == "welcome"  # the operator may watch
        held = [raw_client(server) for _ in range(3)]
        try:
            with raw_client(server) as ws:
                msg = json.loads(ws.recv(timeout=5))
                assert msg["code"] == "too_many_clients"
        finally:
            for ws in held:
                ws.close()


# ----- silent links, takeover, stale reporting -----------------------------------------------------
def test_a_silent_link_loses_control_to_a_take_after_two_seconds(server):
    link = SilentLink(server.port)
    watcher = Pad(server, role="observer")
    try:
        lost = Pad(server, url=f"ws://127.0.0.1:{link.port}/ws/teleop")
        lost.sample()
        if lost.first["state"]["estop"]:
            lost.command("reset")
        lost.drive(10, axes=(0.3, 0, 0, 0))
        link.go_silent()
        cut = time.monotonic()
        stale = watcher.recv_until(lambda m: m["type"] == "state" and m["status"] == "stale",
                                   timeout=3)
        held = np.array(stale["stop_joints"])  # where the stale link's controlled stop ends
        with raw_client(server) as ws:
            first = hello(ws, "operator", TOKEN)
            assert first["code"] == "control_held"
            while True:
                msg = json.loads(ws.recv(timeout=5))
                if msg["type"] == "welcome" and msg["role"] == "operator":
                    break
                if msg["type"] in ("welcome", "error"):
                    time.sleep(0.1)
                    ws.send(json.dumps({"type": "command", "action": "take", "token": TOKEN}))
            took = time.monotonic() - cut
            assert 2.0 < took < 6.0, took  # not before the takeover delay
            np.testing.assert_allclose(server.state()["joints"], held, atol=1e-5)
            assert msg["state"]["needs_rearm"]
    finally:
        watcher.close()
        link.close()


def test_a_latched_estop_is_reported_as_estop_when_the_link_goes_quiet_or_the_operator_leaves(
        server):
    watcher = Pad(server, role="observer")
    pad = operator_pad(server)
    pad.sample(buttons=(DEADMAN, ESTOP))
    watcher.recv_until(lambda m: m["type"] == "state" and m["status"] == "estop")
    time.sleep(0.6)  # far past the 250 ms watchdog
    pad.close()
    time.sleep(0.3)
    statuses = set()
    try:
        while True:
            msg = watcher.recv(timeout=0.5)
            if msg["type"] == "state":
                statuses.add(msg["status"])
    except TimeoutError:
        pass
    assert statuses == {"estop"}, statuses
    assert server.state()["status"] == "estop"
    watcher.close()
    reset = operator_pad(server)  # the next operator resets it (operator_pad does)
    assert not reset.sample()["estop"]
    reset.close()


# ----- restarts ----------------------------------------------------------------------------------------
def test_a_restart_keeps_a_latched_estop_and_the_joints(tmp_path):
    with live_server(state_dir=tmp_path) as server:
        pad = operator_pad(server)
        assert "no saved safety state" in pad.first["state"]["estop_reason"]
        # (pressing afresh after a stale link: the station shares this process's GIL)
        drive_until_moving(pad, (0.6, 0.4, 0, 0))
        latched = pad.sample(buttons=(ESTOP,))
        pad.close()
    saved = json.loads((tmp_path / FILE_NAME).read_text())
    # the e-stop braked the arm to rest where its stop ended, and that is what was saved
    assert saved["estop_reason"]
    np.testing.assert_allclose(saved["joints"], latched["stop_joints"], atol=1e-5)
    with live_server(state_dir=tmp_path) as server:
        pad = Pad(server)
        state = pad.first["state"]
        assert state["estop"] and state["status"] == "estop"
        assert "e-stop button pressed" in state["estop_reason"]
        np.testing.assert_allclose(state["joints"], saved["joints"], atol=0)
        pad.sample()
        after = pad.drive(5, axes=(1, 0, 0, 0))  # nothing moves until a reset
        assert {s["status"] for s in after} == {"estop"}
        np.testing.assert_allclose(after[-1]["joints"], saved["joints"], atol=0)
        pad.close()


def test_an_unlatched_restart_comes_back_where_it_was_but_disarmed(tmp_path):
    with live_server(state_dir=tmp_path) as server:
        pad = operator_pad(server)
        pad.drive(20, axes=(0, 0.5, 0, 0))
        last = pad.sample()  # released: the controlled stop ends at its stop_joints
        time.sleep(1.0)  # the stop ends well within this; its joints reach the disk in 100 ms
        pad.close()
    with live_server(state_dir=tmp_path) as server:
        pad = Pad(server)
        state = pad.first["state"]
        assert not state["estop"] and state["needs_rearm"]
        np.testing.assert_allclose(state["joints"], last["stop_joints"], atol=1e-5)
        assert pad.sample((1, 0, 0, 0), (DEADMAN,))["status"] == "deadman_released"
        pad.close()


@pytest.mark.parametrize("content", ["{not json", '{"format": 1}', "", '{"format": 99}'])
def test_a_corrupt_state_file_starts_latched_and_says_so(tmp_path, content):
    (tmp_path / FILE_NAME).write_text(content)
    with live_server(state_dir=tmp_path) as server:
        pad = Pad(server, role="observer")
        state = pad.first["state"]
        assert state["estop"] and state["status"] == "estop"
        assert "saved safety state" in state["estop_reason"]
        assert str(tmp_path) in state["estop_reason"]
        pad.close()
