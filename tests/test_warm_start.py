"""Warm starts stay on the seed's branch, next to singularities too: an exact local least-squares
solve from the same seed (scipy, on the independent FK) is the reference."""

import numpy as np
import pytest
from oracle import oracle_errors, oracle_fk, oracle_local_solve
from scipy.spatial.transform import Rotation

from app import ik
from app.ik import SolveOptions
from app.pose import Target

N = 60
PAPER = (0.005, 0.008)


def _pairs(robot, rng, singular):
    """(seed, target 5 mm / 0.005 rad from the seed's pose); `singular` puts the seed within
    1e-4..1e-2 rad of the arm's singular surface th3 = 0, th4 + th5 = 0."""
    out = []
    for q in robot.random_joints(rng, N):
        if singular:
            q[2], q[3] = 0.0, rng.uniform(-2.0, 2.0)
            q[4] = -q[3] + rng.choice([-1.0, 1.0]) * 10 ** rng.uniform(-4, -2)
        T = oracle_fk(robot, q)
        step, axis = rng.normal(size=3), rng.normal(size=3)
        rotation = Rotation.from_rotvec(0.005 * axis / np.linalg.norm(axis)).as_matrix()
        out.append((q, Target(T[:3, 3] + 0.005 * step / np.linalg.norm(step),
                              rotation @ T[:3, :3])))
    return out


@pytest.mark.parametrize("singular", [False, True], ids=["random", "near-singular"])
def test_warm_answer_is_local_and_no_farther_than_least_squares(robot, singular):
    rng = np.random.default_rng(8 + singular)
    ours, reference = [], []
    for seed, target in _pairs(robot, rng, singular):
        result = ik.solve(robot, target, "dpso", SolveOptions(seed_joints=seed, random_seed=1))
        pos, ori = oracle_errors(robot, result.joints, target.position, target.rotation)
        assert pos <= PAPER[0] and ori <= PAPER[1] and result.reached
        assert np.all(result.joints >= robot.lower) and np.all(result.joints <= robot.upper)
        assert result.branch == "local"
        ours.append(np.max(np.abs(result.joints - seed)))
        exact = oracle_local_solve(robot, seed, target.position, target.rotation)
        reference.append(np.max(np.abs(exact - seed)))
    ours, reference = np.array(ours), np.array(reference)
    assert np.all(ours < 1.0)
    assert np.all(ours <= reference + 0.2)
    assert np.percentile(ours, 99) <= 1.2 * np.percentile(reference, 99)


def test_no_local_answer_widens_and_says_so(robot):
    """A target far from the seed on another branch: when the local solve cannot reach it the
    search widens (branch "global"); every revolute joint is then the 2 pi equivalent nearest
    the seed among those inside the limits."""
    rng = np.random.default_rng(5)
    branches = set()
    for seed, goal in zip(robot.random_joints(rng, 30), robot.random_joints(rng, 30),
                          strict=True):
        target = Target.of_pose(oracle_fk(robot, goal))
        result = ik.solve(robot, target, "dpso", SolveOptions(seed_joints=seed, random_seed=2))
        pos, ori = oracle_errors(robot, result.joints, target.position, target.rotation)
        assert result.reached and pos <= PAPER[0] and ori <= PAPER[1]
        branches.add(result.branch)
        for j in np.flatnonzero(robot.revolute):
            turns = result.joints[j] + 2 * np.pi * np.arange(-3, 4)
            inside = turns[(turns >= robot.lower[j]) & (turns <= robot.upper[j])]
            nearest = inside[np.argmin(np.abs(inside - seed[j]))]
            assert result.joints[j] == pytest.approx(nearest, abs=1e-9)
    assert branches == {"local", "global"}


def test_jacobian_from_a_seed_is_local(robot, rng):
    seed = robot.random_joints(rng, 1)[0]
    T = oracle_fk(robot, seed)
    target = Target(T[:3, 3] + [0.002, 0.0, 0.0], T[:3, :3].copy())
    result = ik.solve(robot, target, "jacobian", SolveOptions(seed_joints=seed))
    assert result.branch == "local" and result.reached
    pos, ori = oracle_errors(robot, result.joints, target.position, target.rotation)
    assert pos <= PAPER[0] and ori <= PAPER[1]
