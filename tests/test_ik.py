import numpy as np
import pytest
from conftest import TABLE3
from oracle import oracle_errors, oracle_fk

from app import ik
from app.ik import SolveError, SolveOptions
from app.ik.dpso_paper import particle_count, pso2_particle_count
from app.pose import PoseError, Target, rpy_to_matrix


def _target_from_joints(robot, q, orient=True):
    T = oracle_fk(robot, q)
    return Target(T[:3, 3].copy(), T[:3, :3].copy() if orient else None)


def _assert_answer(robot, target, result, tol_p, tol_o):
    """Check an IK answer with the independent FK, never with what the solver reported."""
    q = result.joints
    assert np.all(q >= robot.lower) and np.all(q <= robot.upper)
    pos, ori = oracle_errors(robot, q, target.position, target.rotation)
    assert pos <= tol_p and ori <= tol_o
    assert result.reached
    assert result.position_error == pytest.approx(pos, abs=1e-9)
    assert np.allclose(result.pose, oracle_fk(robot, q), atol=1e-12)


@pytest.mark.parametrize("index", range(4))
def test_table3_poses_within_paper_tolerance(robot, index):
    position, rpy = TABLE3[index]
    target = Target.build(position, rpy)
    result = ik.solve(robot, target, "dpso", SolveOptions(random_seed=index))
    _assert_answer(robot, target, result, 0.005, 0.008)


def test_random_reachable_targets_at_tight_tolerance(robot, rng):
    opts = SolveOptions(tolerance_position=1e-6, tolerance_orientation=1e-6, random_seed=3)
    for q in robot.random_joints(rng, 60):
        target = _target_from_joints(robot, q)
        _assert_answer(robot, target, ik.solve(robot, target, "dpso", opts), 1e-6, 1e-6)


def test_tolerance_down_to_1e9(robot, rng):
    opts = SolveOptions(tolerance_position=1e-9, tolerance_orientation=1e-9, random_seed=4)
    for q in robot.random_joints(rng, 10):
        target = _target_from_joints(robot, q)
        _assert_answer(robot, target, ik.solve(robot, target, "dpso", opts), 1e-9, 1e-9)


def test_position_only(robot, rng):
    for q in robot.random_joints(rng, 20):
        target = _target_from_joints(robot, q, orient=False)
        result = ik.solve(robot, target, "dpso", SolveOptions(tolerance_position=1e-6))
        _assert_answer(robot, target, result, 1e-6, np.inf)
        assert result.orientation_error == 0.0


@pytest.mark.parametrize("method", sorted(ik.METHODS))
def test_same_seed_same_answer(robot, method):
    target = Target.build(*TABLE3[0])
    opts = SolveOptions(random_seed=11, time_budget=0.5)
    a = ik.solve(robot, target, method, opts)
    b = ik.solve(robot, target, method, opts)
    assert np.array_equal(a.joints, b.joints)


@pytest.mark.parametrize("method", sorted(ik.METHODS))
def test_every_method_reports_honestly_and_respects_limits(robot, method, rng):
    for q in robot.random_joints(rng, 3):
        target = _target_from_joints(robot, q)
        result = ik.solve(robot, target, method, SolveOptions(random_seed=1, time_budget=0.1))
        assert np.all(result.joints >= robot.lower) and np.all(result.joints <= robot.upper)
        pos, ori = oracle_errors(robot, result.joints, target.position, target.rotation)
        assert result.position_error == pytest.approx(pos, abs=1e-9)
        assert result.orientation_error == pytest.approx(ori, abs=1e-7)
        assert result.reached == (pos <= 0.005 and ori <= 0.008)
        assert result.evaluations > 0 and result.iterations


@pytest.mark.parametrize("method", ["dpso", "jacobian"])
def test_warm_start_converges_near_the_seed(robot, method, rng):
    """A target 5 mm from the seed's pose: the methods that solve locally from a seed (dpso's
    warm start, the inverse-Jacobian iteration) reach it with joints near the seed. pso and
    dpso-paper only start their swarms around the seed and promise no more than every method
    does (test_every_method_reports_honestly_and_respects_limits)."""
    for seed in robot.random_joints(rng, 5):
        T = oracle_fk(robot, seed)
        step = rng.normal(size=3)
        target = Target(T[:3, 3] + 0.005 * step / np.linalg.norm(step), T[:3, :3].copy())
        opts = SolveOptions(seed_joints=seed, random_seed=2, tolerance_position=1e-4,
                            tolerance_orientation=1e-3)
        result = ik.solve(robot, target, method, opts)
        _assert_answer(robot, target, result, 1e-4, 1e-3)
        assert np.max(np.abs(result.joints - seed)) < 0.05


def test_unreachable_target_reports_best_effort(robot):
    target = Target.build([50.0, 0.0, 0.0], [0, 0, 0])
    result = ik.solve(robot, target, "dpso", SolveOptions(time_budget=0.05, random_seed=0))
    assert not result.reached
    assert np.all(result.joints >= robot.lower) and np.all(result.joints <= robot.upper)
    pos, _ = oracle_errors(robot, result.joints, target.position, target.rotation)
    assert pos == pytest.approx(result.position_error, abs=1e-9)
    assert result.solve_time_ms < 1000


def test_paper_swarm_sizes():
    assert particle_count(6, 0.25, 0.005) == 48  # eq. 13 with E_p in mm
    assert pso2_particle_count(25, 0.0002, 0.008, 48) == 34  # eq. 16 < 1: the paper's 34
    assert pso2_particle_count(29, 0.21, 0.008, 48) == 48  # the paper's own run: capped at N


def test_dpso_paper_reports_both_swarms(robot):
    target = Target.build(*TABLE3[3])
    result = ik.solve(robot, target, "dpso-paper", SolveOptions(random_seed=5))
    assert result.iterations["pso1"] >= 1
    assert set(result.iterations) == {"pso1", "pso2"}


def test_history_is_recorded_for_plots(robot):
    target = Target.build(*TABLE3[0])
    result = ik.solve(robot, target, "pso", SolveOptions(random_seed=1, record_history=True,
                                                         time_budget=0.05))
    assert len(result.history) == result.iterations["pso"]
    assert all(b <= a + 1e-12 for a, b in zip(result.history, result.history[1:], strict=False))


@pytest.mark.parametrize("kwargs, message", [
    ({"tolerance_position": -1.0}, "tolerance_position"),
    ({"tolerance_orientation": 0.0}, "tolerance_orientation"),
    ({"tolerance_position": float("nan")}, "tolerance_position"),
    ({"time_budget": 0.0}, "time_budget"),
    ({"time_budget": float("inf")}, "time_budget"),
    ({"random_seed": -3}, "random_seed"),
    ({"random_seed": 1.5}, "random_seed"),
])
def test_bad_options(kwargs, message):
    with pytest.raises(SolveError, match=message):
        SolveOptions(**kwargs)


def test_bad_solve_arguments(robot):
    target = Target.build([0, 0.8, -5], [0, 0, 0])
    with pytest.raises(SolveError, match="unknown method 'newton'"):
        ik.solve(robot, target, "newton")
    with pytest.raises(SolveError, match="seed_joints must have 6"):
        ik.solve(robot, target, "dpso", SolveOptions(seed_joints=np.zeros(3)))
    with pytest.raises(SolveError, match="seed_joints must be finite"):
        ik.solve(robot, target, "dpso", SolveOptions(seed_joints=np.full(6, np.nan)))
    with pytest.raises(SolveError, match="outside"):
        ik.solve(robot, target, "dpso", SolveOptions(seed_joints=np.zeros(6)))
    with pytest.raises(PoseError, match="finite"):
        Target.build([0, np.inf, 0], rpy_to_matrix([0, 0, 0])[0])
