"""Jacobian methods: the paper's inverse-Jacobian iteration (eq. 8) and the damped least-squares
polish that the dependable DPSO applies to its swarm's best particles.

Both are one compiled Levenberg-Marquardt kernel (`dh_kernels.damped_least_squares`): with zero
damping and no step cap a step is dq = (J^T J)^-1 J^T dP, which for this square 6x6 Jacobian is
eq. 8's J^-1 dP (the pseudo-inverse where J is full rank). Faithful reading of dP: the paper's
posture vector differences RPY angles, which wraps at +-pi and is undefined at pitch = +-pi/2
(pose 3); here dP's angular part is the rotation vector of R_target R^T, the quantity the
geometric Jacobian (eqs. 11-12) actually maps to. Joints are clipped to their limits each step.
"""

from __future__ import annotations

import math

import numpy as np

from app import dh_kernels
from app.ik.base import MIN_TOLERANCE, Attempt, Problem

PAPER_JACOBIAN_ITERATIONS = 2000
POLISH_DAMPING = 0.1  # Chan-Lawrence k; measured 0.01-1 converge alike, 0.1 is rtb's choice
POLISH_MAX_STEP = 1.0  # rad or m per joint per step: keeps a far start from flying off


def refine(problem: Problem, q: np.ndarray, max_iter: int, *, margin: float = 1.0,
           damping: float = POLISH_DAMPING, max_step: float = POLISH_MAX_STEP
           ) -> tuple[np.ndarray, int, float, float]:
    """Run the LM kernel from q (copied) until within margin * tolerance; returns (joints,
    iterations, pos err, ori err)."""
    q = np.array(q, dtype=float)
    it, pos, ori = dh_kernels.damped_least_squares(
        q, problem.robot.dh, problem.target_rotation, problem.target_position, problem.orient,
        max(problem.options.tolerance_position * margin, MIN_TOLERANCE),
        max(problem.tolerance_orientation * margin, MIN_TOLERANCE), max_iter,
        problem.robot.lower, problem.robot.upper, damping, max_step)
    return q, it, pos, ori


def solve_jacobian(problem: Problem, rng: np.random.Generator) -> Attempt:
    """Eq. 8 from the seed joints (or one random start), up to 2000 iterations."""
    seed = problem.options.seed_joints
    q0 = problem.robot.random_joints(rng, 1)[0] if seed is None else seed
    q, it, _, _ = refine(problem, q0, PAPER_JACOBIAN_ITERATIONS, damping=0.0, max_step=math.inf)
    return Attempt(q, {"jacobian": it}, it + 1)
