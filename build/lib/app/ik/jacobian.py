"""`jacobian`: the paper's inverse-Jacobian iteration (eq. 8).

It is the compiled Levenberg-Marquardt kernel the dpso polish uses (`lm.damped_least_squares`)
with zero damping and no step cap a step is dq = (J^T J)^-1 J^T dP, which for this square 6x6 Jacobian is
eq. 8's J^-1 dP (the pseudo-inverse where J is full rank). Faithful reading of dP: the paper's
posture vector differences RPY angles, which wraps at +-pi and is undefined at pitch = +-pi/2
(pose 3); here dP's angular part is the rotation vector of R_target R^T, the quantity the
geometric Jacobian (eqs. 11-12) actually maps to. Joints are clipped to their limits each step.
"""

from __future__ import annotations

import math

import numpy as np

from app.ik.base import Attempt, Problem
from app.ik.lm import ROTATION_VECTOR, damped_least_squares
from app.ik.swarm import particles

PAPER_JACOBIAN_ITERATIONS = 2000


def solve_jacobian(problem: Problem, rng: np.ndarray, deadline: float,
                   iterations: int = PAPER_JACOBIAN_ITERATIONS, damping: float = 0.0,
                   angular: int = ROTATION_VECTOR) -> Attempt:
    """Eq. 8 from the seed joints (or one random start), up to 2000 iterations; the deadline
    is not checked (2000 compiled iterations take ~1 ms).

    The defaults are the method `jacobian`; the benchmark's reading of Section 5.1's 55 % varies
    the iterations, the damping and the angular error (app.ik.lm.RPY_RAW / RPY_WRAPPED).
    """
    seed = problem.seed
    q = particles(problem, rng, 1, None, 0.0)[0] if seed is None else seed.copy()
    it, _, _, _ = damped_least_squares(q, problem.robot.model, problem.goal, problem.orient,
                                       problem.options.tolerance_position,
                                       problem.tolerance_orientation, iterations, damping,
                                       math.inf, angular, -1, math.inf)
    return Attempt(q, {"jacobian": it}, it + 1, branch="global" if seed is None else "local")
