"""A short seeded motion soak through the whole session (app/bench/motion_soak.py; the bench runs
60 s of it): random stick paths with deadman releases, e-stops, mode and speed changes and changes
of hands stay within every joint's velocity, acceleration and jerk limits at every step, measured
from the states alone, and no joint ever reaches a position limit."""

import numpy as np
import pytest

from app.bench.motion_soak import Record, check_limits, soak


@pytest.fixture(scope="module")
def records(robot):
    return soak(robot, 5.0, seed=7)


def test_a_soak_stays_within_every_limit_at_every_step(robot, records):
    check = check_limits(robot, records)
    assert check.steps > 250  # most of the 300 samples made a step of their own
    assert check.from_velocities == {"velocity": 1.0, "acceleration": 1.0, "jerk": 1.0}
    assert check.from_joints == {"velocity": 1.0, "acceleration": 1.0, "jerk": 1.0}
    assert check.overshoots == 0


def test_the_soak_moved_and_stopped(robot, records):
    """Not a soak that stood still: the arm moved at a good share of some joint's speed and
    came to rest in between."""
    speeds = np.array([np.abs(r.velocities) / robot.max_velocity for r in records]).max(axis=1)
    assert speeds.max() > 0.2 and (speeds == 0).any()


def test_the_check_catches_a_step_over_a_limit(robot, records):
    """The check can fail: one velocity jump of a joint's max_acceleration over a step, or one
    state on a position limit, is counted."""
    k = len(records) // 2
    bumped = list(records)
    r = bumped[k]
    jump = np.zeros(robot.dof)
    jump[2] = 2 * robot.max_acceleration[2] * (r.time - records[k - 1].time)
    bumped[k] = Record(r.time, r.joints, r.velocities + jump)
    assert check_limits(robot, bumped).from_velocities["acceleration"] < 1.0
    at_limit = r.joints.copy()
    at_limit[0] = robot.lower[0]
    bumped[k] = Record(r.time, at_limit, r.velocities)
    assert check_limits(robot, bumped).overshoots == 1
