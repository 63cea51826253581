"""Manipulability and smallest singular value, against an SVD of a finite-difference Jacobian of
the independent FK."""

import numpy as np
import pytest
from oracle import oracle_fk, oracle_singular_values

from app import ik
from app.ik import SolveOptions
from app.pose import Target
from app.robot import Joint, Robot

SEVEN_DOF = Robot("seven", tuple(
    Joint(f"j{i}", "revolute", 0.1 * i, d, a, alpha, -2.9, 2.9)
    for i, (d, a, alpha) in enumerate([(0.3, 0.0, -1.57), (0.0, 0.1, 1.57), (0.4, 0.0, -1.57),
                                       (0.0, 0.05, 1.57), (0.39, 0.0, -1.57), (0.0, 0.0, 1.57),
                                       (0.1, 0.0, 0.0)])))
PLANAR = Robot("planar", (Joint("a", "revolute", 0.0, 0.0, 1.0, 0.0, -3.0, 3.0),
                          Joint("b", "revolute", 0.0, 0.0, 0.5, 0.0, -3.0, 3.0)))


def _expected(robot, q):
    sv = oracle_singular_values(robot, q)
    return float(np.prod(sv[: min(robot.dof, 6)])), float(sv[min(robot.dof, 6) - 1])


@pytest.mark.parametrize("arm", ["paper", "seven", "planar"])
def test_singularity_measures_match_an_svd(robot, rng, arm):
    arm = {"paper": robot, "seven": SEVEN_DOF, "planar": PLANAR}[arm]
    for q in arm.random_joints(rng, 20):
        manipulability, smallest = _expected(arm, q)
        got = arm.singularity(q)
        assert got.manipulability == pytest.approx(manipulability, rel=1e-5, abs=1e-7)
        assert got.min_singular_value == pytest.approx(smallest, rel=1e-5, abs=1e-7)


def test_singular_configuration_reads_zero(robot, rng):
    """This arm's Jacobian is singular where th4 + th5 = 0 with th3 = 0 (not at th5 = 0 alone:
    joints 4 and 5 have parallel axes): both measures vanish there and not a little away."""
    q = robot.random_joints(rng, 1)[0]
    q[2], q[3], q[4] = 0.0, 0.7, -0.7
    assert _expected(robot, q)[1] < 1e-6
    assert robot.singularity(q).min_singular_value < 1e-6
    assert robot.singularity(q).manipulability < 1e-6
    q[4] = 0.0
    assert robot.singularity(q).min_singular_value == pytest.approx(_expected(robot, q)[1],
                                                                    rel=1e-5)
    assert robot.singularity(q).min_singular_value > 0.05


def test_every_result_carries_them_at_its_answer(robot, rng):
    for method in sorted(ik.METHODS):
        q = robot.random_joints(rng, 1)[0]
        target = Target.of_pose(oracle_fk(robot, q))
        result = ik.solve(robot, target, method, SolveOptions(random_seed=3, time_budget=0.05))
        manipulability, smallest = _expected(robot, result.joints)
        assert result.manipulability == pytest.approx(manipulability, rel=1e-5, abs=1e-7)
        assert result.min_singular_value == pytest.approx(smallest, rel=1e-5, abs=1e-7)
        wire = result.as_dict()
        assert wire["manipulability"] == result.manipulability
        assert wire["min_singular_value"] == result.min_singular_value
        assert wire["branch"] == "global"
