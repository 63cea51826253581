"""Warm starts stay on the seed's branch, next to singularities too: an exact local least-squares
solve from the same seed (scipy, on the independent FK) is the reference."""

import numpy as np
import pytest
from oracle import oracle_errors, oracle_fk, oracle_local_solve
from scipy.spatial.transform import Rotation

from app import ik
from app.ik import SolveOptions, lm, nearest
from app.ik.dpso import DEFAULT_SETTINGS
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


def test_a_far_local_answer_is_walked_back_toward_the_seed_inside_the_tolerance(robot):
    """Next to the singular surface the local solve's answer can be much farther from the seed
    than the tolerance needs: nearest.toward_seed moves it toward the seed, never out of the
    tolerance (oracle FK) and never farther; on these seeds at least a quarter nearer at the
    median (measured: about half)."""
    rng = np.random.default_rng(21)
    tol = np.array([1e-3, 2e-3, 1e-6, 2e-6])  # Problem.tolerances' layout: 1 mm / 2 mrad
    ratios = []
    for seed, target in _pairs(robot, rng, singular=True):
        q = seed.copy()
        _, _, pos, ori = lm.local_least_squares(q, robot.model, target.goal, True, tol,
                                                DEFAULT_SETTINGS.local_params)
        if pos > tol[0] or ori > tol[1] or np.max(np.abs(q - seed)) < DEFAULT_SETTINGS.near_slack:
            continue  # no local answer, or one already near (solve_dpso walks only far ones)
        walked = q.copy()
        nearest.toward_seed(walked, seed, robot.model, target.goal, True, tol,
                            DEFAULT_SETTINGS.near_inside)
        pos, ori = oracle_errors(robot, walked, target.position, target.rotation)
        assert pos <= tol[0] and ori <= tol[1]
        assert np.all(walked >= robot.lower) and np.all(walked <= robot.upper)
        ratios.append(np.linalg.norm(walked - seed) / np.linalg.norm(q - seed))
    assert len(ratios) >= 10 and max(ratios) <= 1.0
    assert np.median(ratios) <= 0.75


def test_a_warm_start_answers_no_farther_than_its_local_solve(robot):
    """ik.solve keeps the walked answer only when it is near_factor times nearer (largest joint
    change), else the local solve's own exact one."""
    rng = np.random.default_rng(22)
    opts = {"tolerance_position": 1e-3, "tolerance_orientation": 2e-3, "random_seed": 1}
    tol = np.array([1e-3, 2e-3, 1e-6, 2e-6])
    nearer = 0
    for seed, target in _pairs(robot, rng, singular=True):
        q = seed.copy()
        _, _, pos, ori = lm.local_least_squares(q, robot.model, target.goal, True, tol,
                                                DEFAULT_SETTINGS.local_params)
        result = ik.solve(robot, target, "dpso", SolveOptions(seed_joints=seed, **opts))
        if result.branch != "local":
            continue
        pos, ori = oracle_errors(robot, result.joints, target.position, target.rotation)
        assert pos <= 1e-3 and ori <= 2e-3
        local_change = np.max(np.abs(q - seed))
        change = np.max(np.abs(result.joints - seed))
        assert change <= local_change + 1e-12
        if change < local_change:
            assert DEFAULT_SETTINGS.near_factor * change <= local_change + 1e-12
            nearer += 1
    assert nearer >= 5
