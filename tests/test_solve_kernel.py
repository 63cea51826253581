"""The one-call dpso solve (app/ik/dpso_solve_kernel.py): its clock is the caller's, a Cancel
stops it mid-solve, and solve_many's compiled chunks answer as one solve at a time, warm starts,
position-only targets and other methods mixed in."""

import threading
import time

import numpy as np
from numba import njit
from oracle import oracle_errors, oracle_fk

from app import ik
from app.ik import Cancel, SolveOptions
from app.ik.clock import monotonic
from app.pose import Target

UNREACHABLE = Target(np.array([2.5, 2.5, 2.5]), np.eye(3))


@njit
def _now():
    return monotonic()


def test_the_compiled_clock_is_perf_counter():
    _now()
    for _ in range(100):
        before = time.perf_counter()
        now = _now()
        after = time.perf_counter()
        assert before <= now <= after


def test_a_cancel_set_mid_solve_stops_it_with_its_best_joints(robot):
    cancel = Cancel()
    results = []
    solver = threading.Thread(target=lambda: results.append(ik.solve(
        robot, UNREACHABLE, "dpso", SolveOptions(time_budget=10.0, cancel=cancel))))
    solver.start()
    time.sleep(0.05)
    cancel.set("test")
    solver.join(timeout=5.0)  # the budget is 10 s: only the flag can end it this soon
    assert not solver.is_alive()
    (result,) = results
    assert not result.reached and np.all(np.isfinite(result.joints))
    assert result.iterations["rounds"] >= 1


def test_chunks_answer_as_one_solve_at_a_time(robot, rng):
    qs = robot.random_joints(rng, 20)
    targets, methods, opts = [], [], []
    for i, q in enumerate(qs):
        T = oracle_fk(robot, q)
        seed = None if i % 3 else q + rng.uniform(-0.05, 0.05, robot.dof)
        targets.append(Target(T[:3, 3].copy()) if i % 4 == 1 else Target.of_pose(T))
        methods.append("jacobian" if i == 7 else "dpso")
        opts.append(SolveOptions(random_seed=i, seed_joints=seed, tolerance_position=1e-5,
                                 tolerance_orientation=1e-5))
    targets.append(UNREACHABLE)
    methods.append("dpso")
    opts.append(SolveOptions(random_seed=99, time_budget=0.01))
    many = ik.solve_many(robot, targets, methods, opts, workers=2)
    for target, method, o, result in zip(targets, methods, opts, many, strict=True):
        one = ik.solve(robot, target, method, o)
        assert result.method == method and result.branch == one.branch
        if target is not UNREACHABLE:  # the unreachable one's rounds depend on the clock
            assert np.array_equal(result.joints, one.joints)
            assert result.iterations == one.iterations and result.evaluations == one.evaluations
            pos, ori = oracle_errors(robot, result.joints, target.position, target.rotation)
            assert result.reached == (pos <= 1e-5 and ori <= 1e-5)
            assert result.position_error == one.position_error
        assert result.solve_time_ms > 0.0
    assert many[-1].reached is False


def test_a_round_that_only_ranks_orders_its_particles_by_their_fitness(robot, rng):
    """The first rounds run no swarm iteration (DpsoSettings' schedules): their candidates are
    the drawn particles best first, by eq. 15's fitness (PSO-1: position) and PSO-2's, each
    computed here by the oracle FK."""
    from app.ik import dpso, dpso_kernels, dpso_solve_kernel
    from app.ik.swarm_kernels import NO_CELL

    packed = dpso.DEFAULT_SETTINGS.packed
    params = packed[dpso_solve_kernel.PARAMS_AT:dpso_solve_kernel.LOCAL_AT]
    goal_q = robot.random_joints(rng, 1)[0]
    target = Target.of_pose(oracle_fk(robot, goal_q))
    X = robot.random_joints(rng, 48)
    for name, at in (("pso1", dpso_solve_kernel.PSO1_AT), ("pso2", dpso_solve_kernel.PSO2_AT)):
        coefficients = packed[at:at + dpso_kernels.SIGMA + 1]
        rho, sigma = coefficients[dpso_kernels.RHO], coefficients[dpso_kernels.SIGMA]
        ranked, iterations, evaluations = dpso_kernels._swarm(
            X.copy(), 0, coefficients, params[dpso_kernels.POSITION_SWITCH],
            params[dpso_kernels.VMAX_FRACTION], robot.model, target.goal, True,
            np.array([1], dtype=np.uint64), 8, NO_CELL)
        fitness = [rho * p + sigma * o for p, o in (
            oracle_errors(robot, q, target.position, target.rotation) for q in ranked)]
        assert (iterations, evaluations) == (0, 48), name
        assert sorted(map(tuple, ranked)) == sorted(map(tuple, X)), name  # the same particles
        assert np.all(np.diff(fitness) >= -1e-12), name  # best first
