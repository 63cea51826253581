"""Rate mode's command shaping: the stick's twist ramps at rates the joints can follow, reaches
it exactly, and never asks a joint for more than its speed headroom."""

from __future__ import annotations

import numpy as np

from app.robot import paper_robot
from app.teleop.mapping import Command
from app.teleop.motion.output import OPERATING_FRACTION
from app.teleop.motion.shaping import SHAPING_FRACTION, SPEED_HEADROOM, CommandShaper

ROBOT = paper_robot()
HOME = np.array(ROBOT.home)
DT = 1 / 60


def joint_velocities(twist: np.ndarray) -> np.ndarray:
    return np.linalg.lstsq(ROBOT.jacobian(HOME), twist, rcond=None)[0]


def run(shaper: CommandShaper, cmd: Command, steps: int) -> list[np.ndarray]:
    return [np.concatenate([(c := shaper.step(cmd, HOME, DT)).linear, c.angular])
            for _ in range(steps)]


def test_the_ramp_reaches_the_stick_within_the_joints_rates_and_comes_back_to_rest() -> None:
    shaper = CommandShaper(ROBOT)
    stick = Command(linear=np.array([-0.25, 0.1, 0.0]), angular=np.array([0.0, 0.0, 0.3]))
    up = run(shaper, stick, 240)
    down = run(shaper, Command(), 240)
    np.testing.assert_array_equal(up[-1], np.concatenate([stick.linear, stick.angular]))
    np.testing.assert_array_equal(down[-1], np.zeros(6))
    assert np.linalg.norm(up[0]) < 0.01 * np.linalg.norm(up[-1])  # no jump at the press
    # At one configuration the joints' velocities are the twist through the Jacobian: their
    # accelerations (finite differences) stay within the shaped share of the operating limits.
    q_dot = np.array([joint_velocities(t) for t in [np.zeros(6), *up, *down]])
    accelerations = np.abs(np.diff(q_dot, axis=0)) / DT
    limit = SHAPING_FRACTION * OPERATING_FRACTION * ROBOT.max_acceleration
    assert np.all(accelerations <= limit * (1 + 1e-6))
    # along the stick's direction all the way
    direction = up[-1] / np.linalg.norm(up[-1])
    for t in up + down:
        np.testing.assert_allclose(t, np.dot(t, direction) * direction, atol=1e-9)


def test_a_stick_beyond_the_joints_speeds_is_aimed_within_their_headroom() -> None:
    shaper = CommandShaper(ROBOT)
    stick = Command(linear=np.array([0.0, 0.0, 2.0]))  # the mast moves at most 0.5 m/s
    final = run(shaper, stick, 600)[-1]
    loads = np.abs(joint_velocities(final)) / (SPEED_HEADROOM * ROBOT.max_velocity)
    assert np.isclose(loads.max(), 1.0)  # the most loaded joint exactly at its headroom
