"""The readings of the paper the benchmark reports: Table 5's bookkeeping reading and the
roll-pitch-yaw error of the inverse-Jacobian claim, checked with the independent FK and scipy."""

import math

import numpy as np
import pytest
from conftest import TABLE3
from oracle import oracle_errors, oracle_fk
from scipy.spatial.transform import Rotation

from app import dh_kernels
from app.ik import SolveOptions
from app.ik.base import Problem
from app.ik.dpso_paper import BOOKKEEPING_READING, run_paper
from app.pose import Target


@pytest.mark.parametrize("index", range(4))
def test_bookkeeping_reading_stops_each_swarm_as_read(robot, index):
    """PSO-1 stops within 0.5 mm (by the oracle) or at its cap; PSO-2 at most 14 iterations and,
    before that, only once its orientation alone is within 0.008 rad."""
    target = Target.build(*TABLE3[index])
    for seed in range(3):
        problem = Problem(robot, target, SolveOptions(random_seed=seed))
        run = run_paper(problem, problem.options.random_state(), math.inf, BOOKKEEPING_READING)
        pos1, _ = oracle_errors(robot, run.pso1.gbest, target.position, target.rotation)
        assert pos1 <= 5e-4 or run.pso1.iterations == 1000
        assert run.pso1.best_errors[0] == pytest.approx(pos1, abs=1e-12)
        assert len(run.pso2.X) == 34 and run.pso2.iterations <= 14
        _, ori2 = oracle_errors(robot, run.pso2.gbest, target.position, target.rotation)
        if run.pso2.iterations < 14:
            assert ori2 <= 0.008
        assert run.pso2.best_errors[1] == pytest.approx(ori2, abs=1e-9)


def _chain_output(T):
    return (*T[:3, :3].ravel(), *T[:3, 3])


@pytest.mark.parametrize("wrap", [False, True])
def test_rpy_error_is_the_intrinsic_xyz_difference(robot, rng, wrap):
    for q, q_goal in zip(robot.random_joints(rng, 50), robot.random_joints(rng, 50), strict=True):
        T, goal = oracle_fk(robot, q), oracle_fk(robot, q_goal)
        expected = (Rotation.from_matrix(goal[:3, :3]).as_euler("XYZ")
                    - Rotation.from_matrix(T[:3, :3]).as_euler("XYZ"))
        if wrap:
            expected = np.arctan2(np.sin(expected), np.cos(expected))
        got = dh_kernels.rpy_error(_chain_output(T), np.ascontiguousarray(goal), wrap)
        assert np.allclose(got, expected, atol=1e-9)
