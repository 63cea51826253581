"""The gamepad mapping and the teleop session without any network: inputs -> safety decisions."""

import numpy as np
import pytest
from oracle import oracle_fk

from app.teleop.mapping import PadMapping, Sample, shaped
from app.teleop.persistence import SavedState
from app.teleop.records import TeleopConfig
from app.teleop.safety import Claim, Refused
from app.teleop.session import TeleopSession

DT = 1 / 60


def sample(seq, axes=(0, 0, 0, 0), buttons=(), pad=0):
    return Sample(seq, tuple(float(a) for a in axes), tuple(i in buttons for i in range(17)), pad)


def unlatched(robot, **config):
    return TeleopSession(robot, TeleopConfig(**config), SavedState(None, robot.home))


class Driver:
    def __init__(self, robot, **config):
        self.session = unlatched(robot, **config)
        assert self.session.claim("op", 0.0)[0] is Claim.GRANTED
        self.seq, self.t = 0, 0.0
        self.send()  # deadman up: arms

    def send(self, axes=(0, 0, 0, 0), buttons=(), dt=DT):
        self.seq += 1
        self.t += dt
        self.session.samples("op", [sample(self.seq, axes, buttons)], self.t)
        return self.session.state()

    def command(self, action, value=None):
        self.session.command("op", action, value)
        return self.session.state()


def test_deadzone_is_continuous_and_signed():
    dz = PadMapping().deadzone
    assert shaped(dz, dz) == 0.0 and shaped(-0.05, dz) == 0.0
    assert 0 < shaped(dz + 0.01, dz) < 0.001
    assert shaped(1.0, dz) == 1.0 and shaped(-1.0, dz) == -1.0


def up_to_speed(d, axes=(-1, 0, 0, 0), steps=150):
    """The stick held at `axes` until the shaped command has ramped up (2.5 s); the target's
    step lengths on the way."""
    position, lengths = d.session.target.position.copy(), []
    for _ in range(steps):
        now = d.send(axes=axes, buttons=(4,)).target.position
        lengths.append(float(np.linalg.norm(now - position)))
        position = now.copy()
    return lengths


def test_rate_mode_velocity_matches_the_mapping(robot):
    """The stick's speed is reached by a ramp (the command is shaped so the joints can follow),
    then held exactly."""
    d = Driver(robot)
    d.send(buttons=(4,))
    lengths = up_to_speed(d)
    full = PadMapping().linear_speed * DT
    assert 0 < lengths[0] < 0.01 * full  # the first step barely moves
    assert np.all(np.diff(lengths) >= -1e-12) and lengths[-1] == pytest.approx(full, rel=1e-9)
    start = d.session.target.position.copy()
    for _ in range(30):
        last = d.send(axes=(-1, 0, 0, 0), buttons=(4,))
    moved = last.target.position - start
    assert moved[0] == pytest.approx(-PadMapping().linear_speed * 30 * DT, rel=1e-6)
    assert abs(moved[1]) < 1e-12 and abs(moved[2]) < 1e-12
    assert np.allclose(last.pose, oracle_fk(robot, last.joints))


def test_deadman_held_at_connect_must_be_pressed_again(robot):
    session = unlatched(robot)
    session.claim("op", 0.0)
    session.samples("op", [sample(1, (1, 0, 0, 0), (4,))], 0.01)
    s = session.state()
    assert s.status == "deadman_released" and s.needs_rearm
    np.testing.assert_array_equal(s.joints, robot.home)


def test_large_sample_gaps_carry_at_most_max_dt(robot):
    d = Driver(robot, max_dt=0.05)
    d.send(buttons=(4,))
    up_to_speed(d)
    start = d.session.target.position[0]
    after = d.send(axes=(-1, 0, 0, 0), buttons=(4,), dt=0.2).target.position[0]
    assert start - after == pytest.approx(PadMapping().linear_speed * 0.05, rel=1e-6)


def test_coalesced_batch_reads_every_sample_but_steps_once(robot):
    d = Driver(robot)
    d.send(buttons=(4,))
    before = d.session.joints.copy()
    # Ten samples arrive at once; the fifth releases the deadman: the step holds.
    batch = [sample(d.seq + i + 1, (1, 0, 0, 0), () if i == 4 else (4,)) for i in range(10)]
    d.seq += 10
    d.session.samples("op", batch, d.t + DT)
    np.testing.assert_array_equal(d.session.joints, before)
    assert d.session.state().seq == d.seq
    # An e-stop press anywhere in a batch latches.
    batch = [sample(d.seq + i + 1, (1, 0, 0, 0), (4, 1) if i == 2 else (4,)) for i in range(6)]
    d.seq += 6
    d.session.samples("op", batch, d.t + 2 * DT)
    assert d.session.state().status == "estop"
    np.testing.assert_array_equal(d.session.joints, before)


def test_commands(robot):
    d = Driver(robot)
    assert d.command("estop").status == "estop"
    assert d.send(axes=(1, 0, 0, 0), buttons=(4,)).status == "estop"
    assert d.command("reset").estop is False
    assert d.command("speed", "slow").speed == "slow"
    assert d.command("mode", "absolute").mode == "absolute"
    for action, value, code in (("mode", "warp", "bad_command"), ("speed", "3", "bad_command")):
        with pytest.raises(Refused) as err:
            d.command(action, value)
        assert err.value.code == code
    with pytest.raises(Refused) as err:
        d.session.command("someone-else", "reset")
    assert err.value.code == "read_only"


def test_reset_is_refused_while_the_estop_button_is_held(robot):
    d = Driver(robot)
    d.send(buttons=(1,))
    with pytest.raises(Refused) as err:
        d.command("reset")
    assert err.value.code == "estop_held"
    d.send()
    assert d.command("reset").status != "estop"


def test_second_claim_refused_until_release_or_stale(robot):
    session = unlatched(robot)
    assert session.claim("a", 0.0) == (Claim.GRANTED, None)
    assert session.claim("b", 0.1) == (Claim.HELD, "a")
    assert not session.release("b")
    session.samples("a", [sample(1)], 0.2)
    assert session.claim("b", 2.0) == (Claim.HELD, "a")  # stale, but for less than 2 s
    assert session.claim("b", 2.5) == (Claim.DISPLACED, "a")
    assert session.operator == "b"
    assert session.release("b") and session.state().status == "no_operator"


def test_rate_mode_never_lets_the_target_run_ahead_of_the_arm(robot):
    """Fast stick into singular and unreachable regions: the arm stays on the target, joint
    steps stay within the speed limits, and the joints never jump to another branch."""
    d = Driver(robot)
    d.command("speed", "fast")
    d.send()  # the speed change needs a fresh press
    states = [d.send(axes=axes, buttons=(4,)) for axes in
              [(1, 0, 0, 0)] * 120 + [(0, 1, 0.5, 0.3)] * 120 + [(-1, -0.5, 0, -0.4)] * 120]
    assert {"joint_speed_limit", "moving"} <= {s.status for s in states}
    limit = robot.max_velocity * DT + 1e-9
    steps = np.abs(np.diff([s.joints for s in states], axis=0))
    assert np.all(steps <= limit)
    for s in states:
        # Within the paper's tolerance: any lag is one sample's residual, it never builds up.
        assert s.position_error < 0.005 and s.orientation_error < 0.008, s.status
        assert np.allclose(s.pose, oracle_fk(robot, s.joints))


def test_switching_mode_starts_from_the_arm(robot):
    d = Driver(robot)
    d.command("mode", "absolute")
    d.send()
    for _ in range(5):
        d.send(axes=(0.5, 0.5, 0.5, 0), buttons=(4,))
    s = d.command("mode", "rate")
    # The arm brakes to rest (a controlled stop): the target is the pose it comes to rest at,
    # and the arm is on it once it has settled.
    rest = oracle_fk(robot, s.stop_joints)
    np.testing.assert_allclose(s.target.position, rest[:3, 3], atol=1e-12)
    for _ in range(120):
        d.t += DT
        d.session.tick(d.t)
    s = d.session.state()
    assert s.status != "stopping"
    assert s.position_error < 1e-6 and s.orientation_error < 1e-6
