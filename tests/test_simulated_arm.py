"""The simulated arm as a servo: a first-order lag behind its commands (exact for any dt), hard
stops, seeded encoder noise, and a following error reported by joint."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from app.robot import paper_robot
from app.teleop.arm import FOLLOWING_ERROR_LIMIT, SERVO_TIME_CONSTANT, SimulatedArm
from app.teleop.motion.output import JointState, OutputStage

ROBOT = paper_robot()
HOME = np.array(ROBOT.home)


def ramp(arm: SimulatedArm, speed: np.ndarray, seconds: float, dt: float) -> np.ndarray:
    """Command HOME + speed * t, step by step; the last command."""
    t, command = 0.0, HOME
    while t < seconds - 1e-12:
        t += dt
        command = HOME + speed * t
        arm.follow(JointState.at_rest(command), dt)
    return command


def test_at_a_constant_speed_the_arm_trails_by_speed_times_tau() -> None:
    arm = SimulatedArm(ROBOT, HOME)
    speed = 0.5 * ROBOT.max_velocity
    command = ramp(arm, speed, 0.3, 0.01)  # 30 time constants: settled
    assert np.allclose(command - arm.measured(), speed * SERVO_TIME_CONSTANT, atol=1e-9)
    assert np.allclose(arm.velocities(), speed, atol=1e-9)


def test_with_the_velocity_fed_forward_a_constant_speed_leaves_no_lag() -> None:
    """A ramp whose commands carry their velocity: once the start-up lag has decayed the arm is
    on the command (the servo's loop only corrects what the feed-forward misses)."""
    arm = SimulatedArm(ROBOT, HOME)
    speed = 0.5 * ROBOT.max_velocity
    t = 0.0
    while t < 0.3 - 1e-12:
        t += 0.01
        command = HOME + speed * t
        arm.follow(JointState(command, speed, np.zeros_like(speed)), 0.01)
    # the first step (its feed-forward ramping up from rest) leaves an error, decayed by e^-29
    assert np.allclose(command, arm.measured(), atol=1e-12)
    assert np.allclose(arm.velocities(), speed, atol=1e-9)


def test_the_lag_is_solved_exactly_whatever_the_step() -> None:
    """One step of 20 ms or twenty of 1 ms along the same command ramp: the same arm."""
    speed = ROBOT.max_velocity
    coarse, fine = SimulatedArm(ROBOT, HOME), SimulatedArm(ROBOT, HOME)
    ramp(coarse, speed, 0.02, 0.02)
    ramp(fine, speed, 0.02, 0.001)
    assert np.allclose(coarse.measured(), fine.measured(), atol=1e-12)
    # and against the closed form: x(t) = c(t) - v tau (1 - exp(-t / tau))
    expected = HOME + speed * 0.02 - speed * SERVO_TIME_CONSTANT * (1 - math.exp(-2.0))
    assert np.allclose(coarse.measured(), expected, atol=1e-12)


def test_a_joint_that_cannot_follow_is_named_with_its_error() -> None:
    arm = SimulatedArm(ROBOT, HOME)
    command = HOME.copy()
    command[2] += 0.5  # joint 3 told to jump
    arm.follow(JointState.at_rest(command), 0.001)
    error = arm.following_error()
    assert error is not None and error.joint == 2
    # the command ramps 0.5 rad in 1 ms: the drive moves at most its max_velocity for 1 ms
    expected = 0.5 - ROBOT.max_velocity[2] * 0.001
    assert error.error == pytest.approx(expected)
    assert error.message == f"following error on joint 3: {expected:.2f} rad"
    command[2] = HOME[2]
    command[0] += 1.0
    arm.follow(JointState.at_rest(command), 0.001)
    assert arm.following_error().message.endswith(" m")  # the mast is prismatic


def test_hard_stops_hold_and_noise_is_seeded() -> None:
    arm = SimulatedArm(ROBOT, HOME)
    beyond = HOME.copy()
    beyond[3] = ROBOT.upper[3] + 1.0
    for _ in range(100):  # at most 1.2 rad/s: 2.4 rad, more than the 1.86 rad to the stop
        arm.follow(JointState.at_rest(beyond), 0.02)
    assert arm.measured()[3] == ROBOT.upper[3] and arm.velocities()[3] == 0.0
    noisy = [SimulatedArm(ROBOT, HOME, noise=1e-4, seed=5) for _ in range(2)]
    readings = [np.array([a.measured() for _ in range(500)]) for a in noisy]
    assert np.array_equal(readings[0], readings[1])
    assert 0.5e-4 < float(np.std(readings[0] - HOME)) < 2e-4


def test_catching_up_never_exceeds_the_speed_limit() -> None:
    """The feed-forward at full speed plus a lag to make up: the drive still moves each joint
    at most max_velocity * dt a step."""
    arm = SimulatedArm(ROBOT, HOME)
    arm.follow(JointState.at_rest(HOME + 0.05), 0.01)  # behind by most of 0.05
    before = arm.measured()
    arm.follow(JointState(HOME + 0.05 + ROBOT.max_velocity * 0.01, ROBOT.max_velocity,
                          np.zeros(ROBOT.dof)), 0.01)
    assert np.allclose(arm.measured() - before, ROBOT.max_velocity * 0.01, rtol=1e-12)
    assert np.all(np.abs(arm.velocities()) <= ROBOT.max_velocity)


def test_bad_servo_parameters_are_refused() -> None:
    with pytest.raises(ValueError, match="time constant"):
        SimulatedArm(ROBOT, HOME, time_constant=0.0)
    with pytest.raises(ValueError, match="noise"):
        SimulatedArm(ROBOT, HOME, noise=-1.0)


@settings(max_examples=15, deadline=None)
@given(seed=st.integers(0, 2 ** 32 - 1))
def test_the_arm_follows_the_output_stage_without_a_following_error(seed: int) -> None:
    """Commands within the joints' limits (the output stage's) never trip the threshold."""
    rng = np.random.default_rng(seed)
    stage, arm = OutputStage(ROBOT, HOME), SimulatedArm(ROBOT, HOME)
    worst = 0.0
    for _ in range(300):
        goal = rng.uniform(ROBOT.lower, ROBOT.upper) if rng.random() < 0.05 else stage.state.position
        dt = float(rng.uniform(0.004, 0.05))
        arm.follow(stage.track(goal, None, dt), dt)
        assert arm.following_error() is None
        worst = max(worst, float(np.max(np.abs(stage.state.position - arm.measured()))))
    assert worst <= FOLLOWING_ERROR_LIMIT
