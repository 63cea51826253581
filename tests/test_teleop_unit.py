"""The gamepad mapping and the teleop session without any network: inputs -> safety decisions."""

import numpy as np
import pytest
from oracle import oracle_fk

from app.teleop.mapping import PadMapping, SampleError, parse_sample, shaped
from app.teleop.session import TeleopConfig, TeleopSession

DT = 1 / 60


def sample(seq, axes=(0, 0, 0, 0), buttons=(), pad=0):
    return parse_sample({"type": "gamepad", "seq": seq, "axes": list(axes), "pad": pad,
                         "buttons": [1.0 if i in buttons else 0.0 for i in range(17)]})


class Driver:
    def __init__(self, robot, **config):
        self.session = TeleopSession(robot, TeleopConfig(**config))
        assert self.session.claim("op")
        self.seq, self.t = 0, 0.0
        self.send()  # deadman up: arms

    def send(self, axes=(0, 0, 0, 0), buttons=(), dt=DT):
        self.seq += 1
        self.t += dt
        return self.session.handle_sample(sample(self.seq, axes, buttons), self.t)


def test_button_formats_and_clamping():
    s = parse_sample({"seq": 3, "axes": [2.0, -0.5], "buttons": [
        {"pressed": True, "value": 1.0}, {"value": 0.7}, 0.2, True, {"pressed": False}]})
    assert s.axes == (1.0, -0.5)
    assert s.pressed == (True, True, False, True, False)
    assert s.axis(7) == 0.0 and not s.button(30)


@pytest.mark.parametrize("msg, field", [
    ({"seq": -1, "axes": [], "buttons": []}, "seq"),
    ({"seq": True, "axes": [], "buttons": []}, "seq"),
    ({"seq": 1, "axes": "x", "buttons": []}, "axes"),
    ({"seq": 1, "axes": [float("nan")], "buttons": []}, "axes\\[0\\]"),
    ({"seq": 1, "axes": [0] * 40, "buttons": []}, "axes"),
    ({"seq": 1, "axes": [], "buttons": ["on"]}, "buttons\\[0\\]"),
    ({"seq": 1, "axes": [], "buttons": [], "pad": 3}, "pad"),
    ({"seq": 1, "axes": [], "buttons": [], "t": "now"}, "t must"),
])
def test_bad_samples_name_the_field(msg, field):
    with pytest.raises(SampleError, match=field):
        parse_sample(msg)


def test_deadzone_is_continuous_and_signed():
    dz = PadMapping().deadzone
    assert shaped(dz, dz) == 0.0 and shaped(-0.05, dz) == 0.0
    assert 0 < shaped(dz + 0.01, dz) < 0.001
    assert shaped(1.0, dz) == 1.0 and shaped(-1.0, dz) == -1.0


def test_rate_mode_velocity_matches_the_mapping(robot):
    d = Driver(robot)
    start = d.send(buttons=(4,))["target"]["position"]
    for _ in range(30):
        last = d.send(axes=(1, 0, 0, 0), buttons=(4,))
    moved = np.array(last["target"]["position"]) - start
    assert moved[0] == pytest.approx(PadMapping().linear_speed * 30 * DT, rel=1e-6)
    assert abs(moved[1]) < 1e-12 and abs(moved[2]) < 1e-12
    assert np.allclose(last["pose"]["position"], oracle_fk(robot, last["joints"])[:3, 3])


def test_deadman_held_at_connect_must_be_pressed_again(robot):
    session = TeleopSession(robot)
    session.claim("op")
    s = session.handle_sample(sample(1, (1, 0, 0, 0), (4,)), 0.0)
    assert s["status"] == "deadman_released" and np.allclose(s["joints"], robot.home)


def test_large_sample_gaps_carry_at_most_max_dt(robot):
    d = Driver(robot, max_dt=0.05)
    start = d.send(buttons=(4,))["target"]["position"][0]
    after = d.send(axes=(1, 0, 0, 0), buttons=(4,), dt=0.2)["target"]["position"][0]
    assert after - start == pytest.approx(PadMapping().linear_speed * 0.05, rel=1e-6)


def test_commands(robot):
    d = Driver(robot)
    assert d.session.handle_command("estop")["status"] == "estop"
    assert d.send(axes=(1, 0, 0, 0), buttons=(4,))["status"] == "estop"
    assert d.session.handle_command("reset")["estop"] is False
    assert d.session.handle_command("speed", "slow")["speed"] == "slow"
    assert d.session.handle_command("mode", "absolute")["mode"] == "absolute"
    for action, value, message in (("mode", "warp", "mode must"), ("speed", 3, "speed must"),
                                   ("dance", None, "unknown action")):
        with pytest.raises(ValueError, match=message):
            d.session.handle_command(action, value)


def test_second_claim_refused_until_release(robot):
    session = TeleopSession(robot)
    assert session.claim("a") and not session.claim("b")
    assert session.release("b") is None
    assert session.release("a")["status"] == "no_operator"
    assert session.claim("b")


def test_rate_mode_never_lets_the_target_run_ahead_of_the_arm(robot):
    """Fast stick into singular and unreachable regions: the arm stays on the target, joint
    steps stay within the speed limits, and the joints never jump to another branch."""
    d = Driver(robot)
    d.session.handle_command("speed", "fast")
    states = [d.send(axes=axes, buttons=(4,)) for axes in
              [(1, 0, 0, 0)] * 120 + [(0, 1, 0.5, 0.3)] * 120 + [(-1, -0.5, 0, -0.4)] * 120]
    assert {"joint_speed_limit", "moving"} <= {s["status"] for s in states}
    limit = robot.max_velocity * DT + 1e-9
    steps = np.abs(np.diff([s["joints"] for s in states], axis=0))
    assert np.all(steps <= limit)
    for s in states:
        # Within the paper's tolerance: any lag is one sample's residual, it never builds up.
        assert s["position_error"] < 0.005 and s["orientation_error"] < 0.008, s["status"]
        assert np.allclose(s["pose"]["position"], oracle_fk(robot, s["joints"])[:3, 3])


def test_switching_mode_starts_from_the_arm(robot):
    d = Driver(robot)
    d.session.handle_command("mode", "absolute")
    for _ in range(5):
        d.send(axes=(0.5, 0.5, 0.5, 0), buttons=(4,))
    s = d.session.handle_command("mode", "rate")
    assert s["position_error"] < 1e-9 and s["orientation_error"] < 1e-9
