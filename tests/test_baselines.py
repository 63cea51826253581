"""Third-party IK adapters: reach FK-generated targets by OUR FK, stay inside OUR limits."""

from __future__ import annotations

import sys

import numpy as np
import pytest

from app.bench.baselines import available_baselines, check_same_fk
from app.pose import geodesic_angle
from app.robot import Joint, Robot, paper_robot

TOL_P, TOL_O = 1e-4, 1e-3
N_TARGETS = 50
TRACIK_TIMEOUT = 0.05  # s: ten times the benchmark's, so a loaded machine does not fail a test
BASELINES = [("roboticstoolbox", "rtb-ik_LM"), ("pytracik", "trac-ik")]


def _baseline(robot: Robot, module: str, name: str):
    pytest.importorskip(module)
    return next(b for b in available_baselines(robot, TOL_P, TOL_O, TRACIK_TIMEOUT)
                if b.name == name)


def _within_limits(robot: Robot, q: np.ndarray) -> bool:
    return q.shape == (robot.dof,) and bool(np.all((q >= robot.lower) & (q <= robot.upper)))


@pytest.mark.parametrize("position_only", [False, True], ids=["pose", "position"])
@pytest.mark.parametrize(("module", "name"), BASELINES)
def test_reaches_random_targets(module: str, name: str, position_only: bool) -> None:
    robot = paper_robot()
    baseline = _baseline(robot, module, name)
    rng = np.random.default_rng(7)
    targets = robot.fk_batch(robot.random_joints(rng, N_TARGETS))
    seeds = robot.random_joints(rng, N_TARGETS)
    hits = 0
    for target, seed in zip(targets, seeds, strict=True):
        q = baseline.solve(target, seed, position_only)
        assert _within_limits(robot, q)
        T = robot.fk(q)
        hits += (np.linalg.norm(T[:3, 3] - target[:3, 3]) <= TOL_P
                 and (position_only or geodesic_angle(target[:3, :3], T[:3, :3]) <= TOL_O))
    assert hits >= 0.95 * N_TARGETS


@pytest.mark.parametrize(("module", "name"), BASELINES)
def test_unreachable_target_still_returns_joints_within_limits(module: str, name: str) -> None:
    robot = paper_robot()
    target = np.eye(4)
    target[:3, 3] = (50.0, 0.0, 0.0)
    seed = np.array(robot.home)
    assert _within_limits(robot, _baseline(robot, module, name).solve(target, seed, False))


@pytest.mark.parametrize(("module", "name"), BASELINES)
def test_offsets_and_flips_convert_exactly(module: str, name: str) -> None:
    """Nonzero theta/d offsets and flipped joints of both kinds: the adapter's FK check passes."""
    robot = Robot("odd", (
        Joint("p1", "prismatic", 0.3, 0.2, 0.1, 0.4, -0.5, 1.0, flip=True),
        Joint("r1", "revolute", 0.7, 0.3, 0.2, -1.1, -2.0, 2.0, flip=True),
        Joint("r2", "revolute", -0.4, 0.1, 0.5, 0.9, -3.0, 3.0),
        Joint("p2", "prismatic", 1.2, -0.3, 0.05, 1.3, 0.0, 0.4),
    ))
    baseline = _baseline(robot, module, name)
    q_goal = np.array([0.2, 0.5, -1.0, 0.1])
    q = baseline.solve(robot.fk(q_goal), np.array(robot.home), True)
    assert np.linalg.norm(robot.fk(q)[:3, 3] - robot.fk(q_goal)[:3, 3]) <= TOL_P


def test_fk_check_rejects_a_wrong_conversion() -> None:
    robot = paper_robot()
    with pytest.raises(RuntimeError, match="differs"):
        check_same_fk(robot, lambda q: robot.fk(q) + 1e-6, "wrong")


def test_missing_packages_give_no_baselines(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setitem(sys.modules, "roboticstoolbox", None)
    monkeypatch.setitem(sys.modules, "pytracik", None)
    assert available_baselines(paper_robot(), TOL_P, TOL_O) == []
