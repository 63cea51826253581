"""The IK solvers behind one interface: solve(robot, target, method, options) -> IKResult."""

from __future__ import annotations

import time
from collections.abc import Callable
from functools import cache

import numpy as np

from app import dh_kernels
from app.ik.base import MAX_POSITION, Attempt, Cancel, IKResult, Problem, SolveError, SolveOptions
from app.ik.dpso import solve_dpso
from app.ik.dpso_paper import solve_dpso_paper
from app.ik.jacobian import solve_jacobian
from app.ik.pso import solve_pso
from app.pose import Target
from app.robot import Robot, RobotError

Method = Callable[[Problem, np.random.Generator, float], Attempt]

METHODS: dict[str, Method] = {
    "dpso": solve_dpso,
    "dpso-paper": solve_dpso_paper,
    "pso": solve_pso,
    "jacobian": lambda problem, rng, deadline: solve_jacobian(problem, rng),
}
DEFAULT_METHOD = "dpso"

__all__ = ["DEFAULT_METHOD", "METHODS", "Cancel", "IKResult", "SolveError", "SolveOptions", "solve",
           "warm_up"]


# The first call of each compiled kernel loads it from numba's cache (~0.3 s, longer on a fresh
# checkout where it compiles): done once, before any solve's clock starts.
warm_up = cache(dh_kernels.warm_up)


def solve(robot: Robot, target: Target, method: str = DEFAULT_METHOD,
          options: SolveOptions | None = None) -> IKResult:
    """Solve IK with `method`; errors in the result are recomputed from FK of the joints, which
    are always finite and inside the limits."""
    options = options or SolveOptions()
    if method not in METHODS:
        raise SolveError(f"unknown method {method!r}; choose one of {sorted(METHODS)}")
    if not np.all(np.abs(target.position) <= MAX_POSITION):
        raise SolveError(f"position must be within +-{MAX_POSITION:g} m per coordinate")
    if options.seed_joints is not None:
        try:
            seed = robot.check_joints(options.seed_joints, "seed_joints")
        except RobotError as exc:
            raise SolveError(str(exc)) from exc
        options = SolveOptions(**{**options.__dict__, "seed_joints": seed})
    problem = Problem(robot, target, options)
    warm_up()
    start = time.perf_counter()
    attempt = METHODS[method](problem, options.rng(), start + options.time_budget)
    elapsed_ms = (time.perf_counter() - start) * 1000.0
    joints = _finite_joints(attempt.joints, problem)
    T = robot.fk(joints)
    pos_err, ori_err = target.errors(T)
    return IKResult(joints=joints, reached=problem.within(pos_err, ori_err),
                    position_error=pos_err, orientation_error=ori_err,
                    iterations=attempt.iterations, evaluations=attempt.evaluations,
                    solve_time_ms=elapsed_ms, method=method, pose=T, history=attempt.history)


def _finite_joints(joints: np.ndarray | None, problem: Problem) -> np.ndarray:
    """The method's joints clipped to the limits; if it gave none or non-finite ones (eq. 8
    diverging at a singularity), the seed, else the middle of every joint range: the caller
    always gets joints it can command, and `reached` is judged on them."""
    robot = problem.robot
    for q in (joints, problem.options.seed_joints):
        if q is not None and np.all(np.isfinite(q)):
            return np.clip(q, robot.lower, robot.upper)
    return 0.5 * (robot.lower + robot.upper)
