"""Teleop with position priority (issue 10): absolute mode reaches every point of the stick's
square with the orientation as close as the arm allows there, and rate mode keeps following the
position when a turn goes out of reach. Checked with tests/oracle.py's FK and an SLSQP reference,
never with the session's own figures."""

import numpy as np
import pytest
from oracle import oracle_closest_orientation, oracle_errors, oracle_fk
from scipy.spatial.transform import Rotation
from test_teleop_unit import DT, Driver

from app.pose import Target

TOLERANCE = (1e-4, 1e-3)  # the session's (TeleopConfig)
BRANCH_GAIN = 0.05  # rad: documented in README (absolute mode picks a branch this much closer)
STICKS = 0.7  # absolute mode's square spans 0.7 of the workspace radius (README)


def serpentine(n):
    """A n x n grid of stick positions, row by row, every other row backwards."""
    line = np.linspace(-1.0, 1.0, n)
    return [(x, y) for i, y in enumerate(line) for x in (line if i % 2 == 0 else line[::-1])]


def settle(d, axes, limit=900):
    """Hold the sticks until the arm stops (two equal joint readings) or `limit` samples."""
    states = [d.send(axes=axes, buttons=(4,))]
    while len(states) < limit:
        states.append(d.send(axes=axes, buttons=(4,)))
        if np.array_equal(states[-1].joints, states[-2].joints):
            break
    return states


def test_absolute_mode_reaches_every_point_of_the_square(robot):
    # The station's 4 ms of IK a step (at most half the step) is wall-clock time: on a loaded
    # machine other processes take it, and a reachable point reads "unreachable". What is
    # tested is the policy: 200 ms a step, which a solve that converges never spends.
    d = Driver(robot, solve_budget=0.2, min_solve_budget=0.2)
    d.command("mode", "absolute")
    d.send()  # a mode change needs a fresh deadman press
    z = d.session.target.position[2]
    radius = d.session.workspace.radius
    rng = np.random.default_rng(10)
    limit = robot.max_velocity * DT + 1e-9
    limited, reached = [], 0
    for x, y in serpentine(5):
        yaw, pitch = rng.uniform(-1.0, 1.0, 2)
        states = settle(d, (x, y, yaw, pitch))
        assert np.all(np.abs(np.diff([s.joints for s in states], axis=0)) <= limit)
        last = states[-1]
        assert last.status in ("moving", "holding", "orientation_limited"), last.message
        # The point the stick asks for (left stick x right, y up), at the height the mode began.
        point = np.array([STICKS * radius * x, -STICKS * radius * y, z])
        assert np.allclose(last.target.position, point, atol=1e-9)
        # The orientation asked: pitch from the right stick's vertical, yaw from its horizontal.
        _, asked_pitch, asked_yaw = Rotation.from_matrix(last.target.rotation).as_euler("XYZ")
        assert asked_pitch == pytest.approx(-pitch * np.pi / 2 * 0.99, abs=1e-9)
        assert asked_yaw == pytest.approx(yaw * np.pi, abs=1e-9)
        pos, ori = oracle_errors(robot, last.joints, point, last.target.rotation)
        assert pos <= TOLERANCE[0]  # the arm is at the point: it never freezes short of it
        if ori > TOLERANCE[1]:
            assert last.status == "orientation_limited" and f"({ori:.3f} rad)" in last.message
            limited.append((Target(point, last.target.rotation), last.joints, ori))
        else:
            reached += 1
    assert limited and reached  # the square has both kinds of points at this height
    for target, joints, ori in limited[:5]:
        best = oracle_closest_orientation(robot, target, [joints, *robot.random_joints(rng, 6)],
                                          TOLERANCE[0])
        assert ori <= 1.05 * best + BRANCH_GAIN + 1e-3, (ori, best)


def test_rate_mode_follows_the_position_when_the_turn_is_out_of_reach(robot):
    """Stick right and roll held: past the reachable rolls the target keeps moving along x, its
    orientation stops at the arm's, and the arm stays on it at its joint speed limits.

    Where the roll runs out the wrist brakes into its limit (it no longer stops dead there) and
    the other joints take over the turn at their acceleration limits: the arm falls behind the
    target for a moment (under 3 cm) and closes the gap again; everywhere else it stays within
    the tight tolerance."""
    d = Driver(robot)
    states, goals = [], []  # goals: the IK answers the arm is driven to
    for _ in range(360):
        states.append(d.send(axes=(0.6, 0, 0, 0), buttons=(4, 14)))
        goals.append(d.session.goal.copy())
    statuses = [s.status for s in states]
    assert "unreachable" not in statuses
    assert statuses.count("orientation_limited") >= 30
    limit = robot.max_velocity * DT + 1e-9
    assert np.all(np.abs(np.diff([s.joints for s in states], axis=0)) <= limit)
    start = states[0].target.position
    hand_over = statuses.index("orientation_limited") - 10  # the wrist braking into its limit
    for i, s in enumerate(states):
        assert np.allclose(s.pose, oracle_fk(robot, s.joints))
        assert np.allclose(s.target.position[1:], start[1:], atol=1e-9)  # along x only
        if i < hand_over:
            assert s.position_error < 0.002 and s.orientation_error < 0.003, s.status
        else:
            assert s.position_error < 0.03 and s.orientation_error < 0.025, s.status
    late = [s.position_error for s in states[-30:]]
    assert np.all(np.diff(late) < 0) and late[-1] < 0.005  # the gap closes
    dx = np.diff([s.target.position[0] for s in states])
    free = np.median([d for d, s in zip(dx, states[1:], strict=True)
                      if s.status in ("moving", "joint_speed_limit")])
    held = [d for d, s in zip(dx, states[1:], strict=True) if s.status == "orientation_limited"]
    assert free > 0 and np.median(held) >= 0.5 * free  # the position still follows the stick
    for s, goal in zip(states, goals, strict=True):
        if s.status == "orientation_limited":  # the orientation asked is the arm's goal's own
            assert oracle_errors(robot, goal, s.target.position,
                                 s.target.rotation)[1] <= TOLERANCE[1]
