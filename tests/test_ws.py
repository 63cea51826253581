"""The teleop websocket with a real websocket client against the shared station process (and
the 3D scene against a station in this process, whose scene it reads)."""

import json
import time

import numpy as np
import pytest
from oracle import oracle_fk
from scipy.spatial.transform import Rotation
from teleop_client import DEADMAN, ESTOP, FASTER, PERIOD, TOKEN, Pad, operator_pad
from websockets.sync.client import connect

from app.teleop.arm import IN_POSITION
from app.teleop.workspace import Workspace

pytestmark = [pytest.mark.e2e, pytest.mark.drives_arm]  # a real server (tests/live_server.py) or process


# The statuses in which the arm follows the stick (which one depends on where the shared
# station's arm is: near a singular wrist, at a joint's speed limit, at the workspace's edge).
FOLLOWING = ("moving", "joint_speed_limit", "workspace_limit", "singularity", "orientation_limited")


@pytest.fixture
def operator(server):
    pad = operator_pad(server)
    yield pad
    # The shared station is left in rate mode at normal speed even by a test that failed half-way
    # (the next test would inherit an absolute mode or a fast speed).
    pad.command("mode", value="rate")
    pad.command("speed", value="normal")
    pad.recv_until(lambda m: m["type"] == "state" and (m["mode"], m["speed"]) == ("rate", "normal"))
    pad.close()
    time.sleep(0.1)


def _check_pose_is_fk(robot, state):
    T = oracle_fk(robot, state["joints"])
    assert np.allclose(state["pose"]["position"], T[:3, 3], atol=1e-9)
    R = Rotation.from_quat(np.roll(state["pose"]["quaternion"], -1)).as_matrix()
    assert np.allclose(R, T[:3, :3], atol=1e-9)


def test_deadman_and_stick_move_the_arm_then_release_stops(server, robot, operator):
    start = np.array(operator.sample()["joints"])
    states = operator.drive(40, axes=(0.9, 0, 0, 0))
    assert states[-1]["status"] in FOLLOWING
    moved = np.array(states[-1]["joints"])
    assert np.max(np.abs(moved - start)) > 0.01
    for s in states:
        _check_pose_is_fk(robot, s)
    assert all(s["solve_time_ms"] > 0 for s in states if s["status"] == "moving")
    # The target moved along +x, and the arm followed it.
    assert states[-1]["target"]["position"][0] > states[0]["target"]["position"][0] + 0.05
    assert states[-1]["position_error"] < 0.005
    # Released: a controlled stop ("stopping" while it brakes) to the rest pose it began with.
    released = operator.drive(90, axes=(0.9, 0, 0, 0), buttons=())
    assert {s["status"] for s in released} <= {"stopping", "deadman_released"}
    assert released[-1]["status"] == "deadman_released"
    assert np.allclose(released[-1]["joints"], released[0]["stop_joints"], atol=1e-6)
    assert np.allclose(released[0]["joints"], moved, atol=0.05)


def test_released_stick_stops_the_target(operator):
    operator.drive(10, axes=(0, -0.8, 0, 0))
    a = operator.drive(120)  # the shaped command ramps down (at most the ramp's 1.5 s), then stops
    assert np.allclose(a[-1]["target"]["position"], a[-10]["target"]["position"], atol=1e-9)
    assert a[-1]["status"] == "holding"


def test_watchdog_reports_stale_on_its_own(operator):
    """When it turns stale is test_control_loop's (on a manual clock); here, that it does."""
    operator.drive(5, axes=(0.3, 0, 0, 0))
    stale = operator.recv_until(lambda m: m["type"] == "state" and m["status"] == "stale",
                                timeout=5.0)
    rest = np.array(stale["stop_joints"])
    # Resuming needs the deadman pressed afresh; the arm brakes on to where the stop ends.
    s = operator.sample((0.3, 0, 0, 0), (DEADMAN,))
    assert s["status"] in ("stopping", "deadman_released") and s["needs_rearm"]
    assert np.allclose(s["stop_joints"], rest)
    operator.sample()
    assert operator.drive(10, axes=(0.3, 0, 0, 0))[-1]["status"] in FOLLOWING


def test_estop_latches_until_reset(operator):
    s = operator.sample(buttons=(DEADMAN, ESTOP))
    assert s["status"] == "estop" and s["estop"]
    held = np.array(s["joints"])
    after = operator.drive(10, axes=(1, 0, 0, 0))  # e-stop button up again: still latched
    assert {x["status"] for x in after} == {"estop"}
    assert np.allclose(after[-1]["joints"], held)
    operator.command("reset")
    reset = operator.recv_until(lambda m: m["type"] == "error"
                                or (m["type"] == "state" and not m["estop"]))
    # Reset with the deadman still held: it must be released and pressed again.
    assert reset["status"] == "deadman_released" and reset["needs_rearm"] and not reset["estop"]
    assert operator.sample((1, 0, 0, 0), (DEADMAN,))["status"] == "deadman_released"
    operator.sample()
    assert operator.drive(5, axes=(0, 0.5, 0, 0))[-1]["status"] in FOLLOWING


def test_reset_refused_while_the_estop_button_is_held(operator):
    operator.sample(buttons=(ESTOP,))
    operator.command("reset")
    refused = operator.recv_until(lambda m: m["type"] == "error")
    assert refused["code"] == "estop_held"
    assert operator.sample(buttons=(ESTOP,))["estop"]
    operator.sample()
    operator.command("reset")
    # States broadcast before the reset was applied may come first: the reset's own state, or an
    # error, ends the wait (a refused reset would time out or answer an error here).
    answer = operator.recv_until(lambda m: m["type"] == "error"
                                 or (m["type"] == "state" and not m["estop"]))
    assert answer["type"] == "state", answer


def test_observer_cannot_drive_but_sees_the_stream(server, operator):
    observer = Pad(server, role="observer", token="")
    try:
        assert observer.first["role"] == "observer"
        before = np.array(server.state()["joints"])
        observer.sample((1, 0, 0, 0), (DEADMAN,), wait=False)
        err = observer.recv_until(lambda m: m["type"] == "error")
        assert err["code"] == "read_only"
        assert np.allclose(server.state()["joints"], before)
        operator.drive(3, axes=(0.5, 0, 0, 0))
        seen = observer.recv_until(lambda m: m["type"] == "state" and m["seq"] == operator.seq)
        assert seen["operator"] == operator.first["client_id"]
        observer.command("home")
        assert observer.recv_until(lambda m: m["type"] == "error")["code"] == "read_only"
    finally:
        observer.close()


def test_second_operator_is_refused_until_release(server, operator):
    second = Pad(server)
    try:
        assert second.first["type"] == "error" and second.first["code"] == "control_held"
        assert "held by" in second.first["message"]
        assert second.recv()["role"] == "observer"
        operator.command("release")
        operator.recv_until(lambda m: m.get("type") == "welcome" and m["role"] == "observer")
        second.command("take", token=TOKEN)
        welcome = second.recv_until(lambda m: m["type"] == "welcome")
        assert welcome["role"] == "operator"
    finally:
        second.close()


def test_dropped_socket_holds_the_arm(server):
    pad = operator_pad(server)  # unlatched: a latched station shows "estop" when it leaves
    pad.drive(5, axes=(0, 0.5, 0, 0))
    # Connected while the pad holds control: the "no_operator" it sees is this pad's leaving.
    watcher = Pad(server, role="observer")
    assert watcher.first["state"]["operator"] == pad.first["client_id"]
    pad.close()
    s = watcher.recv_until(lambda m: m["type"] == "state" and m["status"] == "no_operator")
    assert s["operator"] is None
    # a controlled stop, braking on the control loop's ticks to the rest pose it began with
    rest = np.array(s["stop_joints"])
    time.sleep(0.4)
    assert np.allclose(server.state()["joints"], rest, atol=1e-5)
    watcher.close()


def test_old_samples_are_dropped(operator, server):
    operator.drive(3, axes=(0.5, 0, 0, 0))
    before = np.array(server.state()["joints"])
    operator.seq -= 2
    operator.sample((1, 0, 0, 0), (DEADMAN,), wait=False)
    time.sleep(0.1)
    assert np.allclose(server.state()["joints"], before)
    operator.seq += 5
    assert operator.sample()["seq"] == operator.seq


def test_joint_steps_are_limited_in_absolute_mode(server, robot, operator):
    operator.command("mode", value="absolute")
    operator.recv_until(lambda m: m["type"] == "state" and m["mode"] == "absolute")
    operator.sample()  # a mode change needs a fresh deadman press
    # The goal is far (over a metre): the time-synchronised move reaches the slowest joint's
    # speed limit (the mast: 0.5 m/s at 1 m/s^2, 4 m/s^3) 0.75 s after the press, and the
    # status says so then. Driven for up to 3 s of samples, not a fixed count: on a quiet
    # machine 30 samples span 0.5 s.
    states = operator.drive_until(lambda states: states[-1]["status"] == "joint_speed_limit", 180,
                                  axes=(0.5, 0.5, 0.5, 0))
    limit = robot.max_velocity * 0.05 + 1e-9  # the session never integrates more than 50 ms
    steps = np.abs(np.diff([s["joints"] for s in states], axis=0))
    assert np.all(steps <= limit)
    assert states[-1]["status"] == "joint_speed_limit", [(s["status"], s["position_error"])
                                                         for s in states[-5:]]


def test_absolute_mode_never_freezes_on_a_reachable_point(server, robot, operator):
    """Over the wire, at four points of the stick's square (three with an orientation out of
    reach there, one within it): the arm arrives at each (oracle FK), and says when the
    orientation is limited. The whole square (5 x 5 points, the policy itself) is driven in
    process on a simulated clock: test_teleop_priority's
    test_absolute_mode_reaches_every_point_of_the_square. Here each point is seconds of real
    time (the last five of the old 3 x 3 took 20 s and found nothing those do not)."""
    operator.command("mode", value="absolute")
    operator.recv_until(lambda m: m["type"] == "state" and m["mode"] == "absolute")
    operator.sample()  # a mode change needs a fresh deadman press
    sticks = [(-0.8, -0.8), (0, -0.8), (0.8, -0.8), (0.8, 0)]
    rng = np.random.default_rng(3)
    statuses = set()
    for x, y in sticks:
        axes = (x, y, *rng.uniform(-1, 1, 2))
        states = [operator.sample(axes, (DEADMAN,))]
        # until the arm has stopped at the point and says so (not "moving" any more); a far
        # branch's long wrist turn at the joints' speed limits takes several seconds
        while len(states) < 1200 and (len(states) < 2 or states[-1]["joints"] != states[-2]["joints"]
                                     or states[-1]["needs_rearm"]
                                     or states[-1]["status"] == "moving"):
            time.sleep(PERIOD)
            if states[-1]["needs_rearm"]:  # a stale link on a loaded machine: press afresh
                operator.sample()
            states.append(operator.sample(axes, (DEADMAN,)))
        last = states[-1]
        assert last["status"] in ("moving", "holding", "orientation_limited"), last["message"]
        target = last["target"]
        R = Rotation.from_quat(np.roll(target["quaternion"], -1)).as_matrix()
        T = oracle_fk(robot, last["joints"])
        assert np.linalg.norm(T[:3, 3] - target["position"]) <= 1e-4
        ori = Rotation.from_matrix(R.T @ T[:3, :3]).magnitude()
        if ori > 1e-3:
            assert last["status"] == "orientation_limited" and f"({ori:.3f} rad)" in last["message"]
        statuses.add(last["status"])
    assert "orientation_limited" in statuses


FAST_LAG = 0.03  # m: the most a moving arm trails its target at fast speed, at full stretch
# After a limited step (joint speed, orientation) the jerk-limited arm may go on falling behind
# for several steps while its slowed joints accelerate back at their jerk limits (CI saw
# 0.0448 -> 0.0458 m, and 0.0304 -> 0.0361 m, on the first moving step after limited ones), then
# makes the lag up. The rule bounds that excursion in time and in size, not step by step.
CATCH_UP_STEPS = 30  # steps (0.5 s at 60 Hz) within which a limited step's lag is made up
MAX_LAG = 0.1  # m: the most it may fall behind meanwhile (0.16 s of the fast target's 0.625 m/s)
BOUNDARY = {"workspace_limit", "unreachable"}


def test_workspace_boundary_holds_the_target(robot, operator, server):
    operator.command("speed", value="fast")
    operator.sample()  # a speed change needs a fresh deadman press
    # The shaped stick ramps up first; driven on for a second after the boundary is reached
    # (a sample count, not a time: a quiet machine answers 300 samples in under 6 s).
    def a_second_past_the_boundary(states):
        return any(s["status"] in BOUNDARY for s in states[:-60])

    states = operator.drive_until(a_second_past_the_boundary, 900, axes=(1, 0, 0, 0))
    assert {s["status"] for s in states} & BOUNDARY, {s["status"] for s in states}
    radius = Workspace.of(robot).radius  # what the station computes from the same arm
    since = CATCH_UP_STEPS + 1  # steps since the last limited step
    for s in states:
        _check_pose_is_fk(robot, s)
        assert np.hypot(*s["target"]["position"][:2]) <= radius + 1e-9
        if s["status"] not in ("unreachable", "workspace_limit", "moving"):
            since = 0  # a limited step: the arm may fall behind for a while after it
            continue
        # The arm at its target, or braking to it: a step refused while the arm moves is a
        # controlled stop (it no longer stops dead), its target the pose where the stop ends.
        # At fast speed the jerk-limited arm may trail its target for a few steps where a joint
        # hands over at its speed limit (the lag `bench motion` reports), also on the step a
        # limit refuses; after a limited step it may trail farther, for a bounded while.
        since += 1
        rest = oracle_fk(robot, s["stop_joints"])[:3, 3]
        braking = np.linalg.norm(rest - s["target"]["position"]) < 1e-3
        catching_up = since <= CATCH_UP_STEPS and s["position_error"] < MAX_LAG
        assert s["position_error"] < FAST_LAG or braking or catching_up, (
            s["status"], s["message"], s["position_error"],
            float(np.linalg.norm(rest - s["target"]["position"])), since,
            [(x["status"], round(x["position_error"], 4))
             for x in states[max(0, states.index(s) - 5):states.index(s)]])


def test_home_command_returns_home_smoothly(robot, operator):
    operator.drive(20, axes=(0.6, 0.6, 0, 0))
    operator.command("home")
    # a controlled stop first ("stopping"), then the request to press afresh; the pad keeps
    # sending (deadman up) meanwhile, as a console does, so the link never goes stale
    asked = operator.sample()
    for _ in range(300):
        if asked["status"] != "stopping":
            break
        time.sleep(PERIOD)
        asked = operator.sample()
    assert asked["status"] == "deadman_released" and "home" in asked["message"]
    operator.sample()  # homing needs a fresh deadman press
    states = operator.drive(60)
    while states[-1]["status"] == "homing" and len(states) < 1200:  # from wherever the arm is
        states += operator.drive(60)
    assert states[0]["status"] == "homing"
    assert states[-1]["status"] == "holding"
    # home to within the simulated servo's in-position window (it then holds its command)
    assert np.allclose(states[-1]["joints"], robot.home, atol=IN_POSITION)
    steps = np.abs(np.diff([s["joints"] for s in states], axis=0))
    assert np.all(steps <= robot.max_velocity * 0.05 + 1e-9)


def test_speed_buttons_and_two_pad_layout(operator):
    s = operator.sample(buttons=(DEADMAN, FASTER))
    assert s["speed"] == "fast" and s["needs_rearm"]
    operator.sample()  # a speed change needs a fresh deadman press
    start = operator.sample(buttons=(DEADMAN,))
    R0 = Rotation.from_quat(np.roll(start["target"]["quaternion"], -1))
    turned = 0.0  # rad: the yaw the second pad's stick has turned the target by
    for _ in range(120):  # 2 s of samples at most; the shaped stick ramps up first
        operator.sample(axes=(0, 0, 0.8, 0), pad=1)  # second pad: yaw
        last = operator.sample(buttons=(DEADMAN,))
        assert np.allclose(last["target"]["position"], start["target"]["position"], atol=1e-9)
        turned = (R0.inv() * Rotation.from_quat(np.roll(last["target"]["quaternion"], -1))).magnitude()
        if turned > 0.05:
            break
        time.sleep(PERIOD)
    assert turned > 0.05


def test_viser_scene_matches_the_last_state(local_server, robot):
    operator = operator_pad(local_server)
    operator.drive(10, axes=(0, 0.4, 0, 0))
    operator.close()
    time.sleep(1.0)  # the controlled stop its leaving began has ended: the scene is still
    last = local_server.state()
    scene = local_server.station.scene
    assert np.allclose(scene.ee_frame.position, last["pose"]["position"], atol=1e-6)
    assert np.allclose(scene.target_frame.position, last["target"]["position"], atol=1e-6)
    T = np.eye(4)
    for frame in scene.frames:
        F = np.eye(4)
        F[:3, :3] = Rotation.from_quat(np.roll(frame.wxyz, -1)).as_matrix()
        F[:3, 3] = frame.position
        T = T @ F
    assert np.allclose(T, oracle_fk(robot, last["joints"]), atol=1e-6)


def test_binary_and_oversized_frames_are_refused(operator):
    operator.ws.send(b"\x00\x01")
    assert operator.recv_until(lambda m: m["type"] == "error")["code"] == "bad_message"
    operator.ws.send(json.dumps({"type": "ping", "pad": "x" * 20000}))
    assert operator.recv_until(lambda m: m["type"] == "error")["code"] == "too_large"
    assert operator.sample()["type"] == "state"


@pytest.mark.parametrize("message, code", [
    ("not json", "bad_json"), (json.dumps([1]), "bad_message"),
    (json.dumps({"type": "dance"}), "bad_message"),
    (json.dumps({"type": "gamepad", "seq": "x", "axes": [], "buttons": []}), "bad_sample"),
    (json.dumps({"type": "gamepad", "seq": 10**6, "axes": ["a"], "buttons": []}), "bad_sample"),
    (json.dumps({"type": "command", "action": "fly"}), "bad_command"),
    (json.dumps({"type": "command", "action": "mode", "value": "turbo"}), "bad_command"),
])
def test_bad_messages_get_errors_and_the_socket_stays(operator, message, code):
    operator.ws.send(message)
    assert operator.recv_until(lambda m: m["type"] == "error")["code"] == code
    assert operator.sample()["type"] == "state"


@pytest.mark.parametrize("hello, code", [
    ({"type": "hello", "role": "operator", "token": "wrong"}, "bad_token"),
    ({"type": "hello", "role": "operator"}, "bad_token"),
    ({"type": "hello", "role": "pilot"}, "bad_hello"),
    ({"type": "gamepad"}, "bad_hello"),
])
def test_bad_handshakes_are_refused(server, hello, code):
    with connect(server.ws_url + "/ws/teleop") as ws:
        ws.send(json.dumps(hello))
        msg = json.loads(ws.recv(timeout=5))
        assert msg["type"] == "error" and msg["code"] == code
        assert msg["message"]
