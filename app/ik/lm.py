"""Compiled Levenberg-Marquardt kernels on the geometric Jacobian (see app/dh_kernels.py for the
model and goal arrays).

Two damping rules, because they serve two different purposes:
- `damped_least_squares`, Chan-Lawrence damping (lambda = k * E, what roboticstoolbox's ik_LM
  uses): every step is taken, so a start far from any solution still travels, which is what the
  cold polish of swarm particles needs (and, undamped, the paper's eq. 8 iteration).
- `local_least_squares`, Nielsen's adaptive damping with a step cap: a step that does not lower
  the error is refused and the damping raised, so the iterate only ever goes downhill from the
  seed and stays on the seed's branch, however singular the Jacobian is there; it stops at the
  answer inside the tolerance nearest the seed when going on would cost much more motion. That
  is the warm start's local solve.
The error vector is the position difference and the rotation vector of R_target R^T (angular
mode 0) or, for the paper's reading of eq. 8, the raw (1) or wrapped (2) roll-pitch-yaw difference.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

from app.dh_kernels import JIT, LOWER, UPPER, chain_with_frames, rotation_error, rpy_error
from app.solve_bounds import MIN_TOLERANCE

ROTATION_VECTOR, RPY_RAW, RPY_WRAPPED = 0, 1, 2
# tol arrays (Problem.tolerances): what counts as reached, and the tighter aim of a refinement.
TOL_P, TOL_O, AIM_P, AIM_O = range(4)
# local_least_squares' settings array.
MAX_ITERATIONS, MAX_STEP, NEAR_FACTOR, NEAR_SLACK, INSIDE = range(5)
NIELSEN_TAU = 1e-6  # initial damping relative to the largest diagonal of J^T J: a warm start is close
STALL_STEP = 1e-13  # rad or m: a refused step this small means the local minimum is reached
MAX_DAMPING = 1e14


@njit(**JIT)
def tolerances(position, orientation, margin):
    """A tol array: [tolerance p, o, then margin * each (never below MIN_TOLERANCE)]."""
    tol = np.empty(4)
    tol[TOL_P], tol[TOL_O] = position, orientation
    tol[AIM_P] = max(position * margin, MIN_TOLERANCE)
    tol[AIM_O] = max(orientation * margin, MIN_TOLERANCE)
    return tol


@njit(**JIT)
def _residual(c, goal, orient, angular, e):
    """Fill the error vector e from chain output c; returns (0.5 e^T e over the rows used,
    position error, geodesic orientation error)."""
    e[0], e[1], e[2] = goal[0, 3] - c[9], goal[1, 3] - c[10], goal[2, 3] - c[11]
    energy = 0.5 * (e[0] * e[0] + e[1] * e[1] + e[2] * e[2])
    pos = math.sqrt(2.0 * energy)
    if not orient:
        return energy, pos, 0.0
    e[3], e[4], e[5], ori = rotation_error(c, goal)
    if angular != ROTATION_VECTOR:
        e[3], e[4], e[5] = rpy_error(c, goal, angular == RPY_WRAPPED)
    return energy + 0.5 * (e[3] * e[3] + e[4] * e[4] + e[5] * e[5]), pos, ori


@njit(**JIT)
def _normal_equations(J, e, rows, A, g):
    """A = J^T J and g = J^T e over the first `rows` rows."""
    n = A.shape[0]
    for i in range(n):
        s = 0.0
        for r in range(rows):
            s += J[r, i] * e[r]
        g[i] = s
        for k in range(i + 1):
            s = 0.0
            for r in range(rows):
                s += J[r, i] * J[r, k]
            A[i, k] = s
            A[k, i] = s


@njit(**JIT)
def _solve_damped(A, lam, b, L, out):
    """Solve (A + lam I) x = b for symmetric positive semi-definite A (Cholesky into L)."""
    n = A.shape[0]
    for j in range(n):
        s = A[j, j] + lam
        for k in range(j):
            s -= L[j, k] * L[j, k]
        s = math.sqrt(max(s, 1e-300))
        L[j, j] = s
        for i in range(j + 1, n):
            t = A[i, j]
            for k in range(j):
                t -= L[i, k] * L[j, k]
            L[i, j] = t / s
    for i in range(n):
        t = b[i]
        for k in range(i):
            t -= L[i, k] * out[k]
        out[i] = t / L[i, i]
    for i in range(n - 1, -1, -1):
        t = out[i]
        for k in range(i + 1, n):
            t -= L[k, i] * out[k]
        out[i] = t / L[i, i]


@njit(**JIT)
def _capped_step(q, dq, max_step, model, q_new):
    """q_new = q + dq scaled to at most max_step per joint, clipped to the limits."""
    biggest = 0.0
    for i in range(q.shape[0]):
        biggest = max(biggest, abs(dq[i]))
    scale = max_step / biggest if biggest > max_step else 1.0
    for i in range(q.shape[0]):
        q_new[i] = min(max(q[i] + scale * dq[i], model[LOWER, i]), model[UPPER, i])


@njit(**JIT)
def damped_least_squares(q, model, goal, orient, tol_p, tol_o, max_iter, damping, max_step,
                         angular, check_at, give_up_above):
    """Chan-Lawrence LM refinement of q in place; returns (iterations, pos err, ori err,
    converged).

    dq = (J^T J + (damping * E + 1e-9) I)^-1 J^T e with E = e^T e / 2: the damping vanishes with
    the error, so the last steps are Gauss-Newton and converge quadratically to 1e-9 and below.
    Each step is capped at max_step (rad or m per joint) and clipped to the limits. A start whose
    pos + ori error is still above give_up_above after check_at steps is given up (check_at < 0:
    never): measured on the swarm's candidates, 95 % of those that never converge are still
    above 0.1 after 6 steps, against 21 % of those that would have.
    """
    n = q.shape[0]
    fz, fo, J = np.empty((n, 3)), np.empty((n, 3)), np.empty((6, n))
    e, A, L = np.zeros(6), np.empty((n, n)), np.empty((n, n))
    g, dq = np.empty(n), np.empty(n)
    rows = 6 if orient else 3
    pos_err = ori_err = np.inf
    for it in range(max_iter + 1):
        c = chain_with_frames(q, model, fz, fo, J)
        energy, pos_err, ori_err = _residual(c, goal, orient, angular, e)
        if pos_err <= tol_p and ori_err <= tol_o:
            return it, pos_err, ori_err, True
        if it == max_iter or (it == check_at and pos_err + ori_err > give_up_above):
            return it, pos_err, ori_err, False
        _normal_equations(J, e, rows, A, g)
        _solve_damped(A, damping * energy + 1e-9, g, L, dq)
        _capped_step(q, dq, max_step, model, q)  # elementwise, so in place is safe
    return max_iter, pos_err, ori_err, False


@njit(**JIT)
def _change(q, seed):
    """Largest joint change from the seed."""
    biggest = 0.0
    for i in range(q.shape[0]):
        biggest = max(biggest, abs(q[i] - seed[i]))
    return biggest


@njit(**JIT)
def local_least_squares(q, model, goal, orient, tol, settings):
    """Downhill-only LM from q, in place; returns (iterations, evaluations, pos err, ori err).

    Aims at tol[AIM_P], tol[AIM_O]; stops there, at a local minimum (the gradient vanishes or
    only a refused step of STALL_STEP remains) or after settings[MAX_ITERATIONS] steps, each
    capped at settings[MAX_STEP] per joint. Once well inside the tolerance (settings[INSIDE]
    times tol[TOL_P], tol[TOL_O]: an answer on the boundary would be at the mercy of rounding)
    at a largest joint change c from the start, it stops rather than move the joints further
    than max(settings[NEAR_FACTOR] * c, c + settings[NEAR_SLACK]): near a singular Jacobian the
    last millimetres of error can cost radians of motion, and an answer inside the tolerance
    near the seed is what teleoperation wants. It ends on the last iterate well inside the
    tolerance if there was one (a step can lower the summed error while raising one of the two).
    """
    max_iter, max_step = int(settings[MAX_ITERATIONS]), settings[MAX_STEP]
    near_factor, near_slack = settings[NEAR_FACTOR], settings[NEAR_SLACK]
    inside_p, inside_o = settings[INSIDE] * tol[TOL_P], settings[INSIDE] * tol[TOL_O]
    n = q.shape[0]
    seed, inside = q.copy(), q.copy()
    fz, fo = np.empty((n, 3)), np.empty((n, 3))
    J, J_try = np.empty((6, n)), np.empty((6, n))
    e, e_try = np.zeros(6), np.zeros(6)
    A, L = np.empty((n, n)), np.empty((n, n))
    g, dq, q_try = np.empty(n), np.empty(n), np.empty(n)
    rows = 6 if orient else 3
    c = chain_with_frames(q, model, fz, fo, J)
    energy, pos_err, ori_err = _residual(c, goal, orient, ROTATION_VECTOR, e)
    evaluations, it = 1, 0
    if pos_err <= tol[AIM_P] and ori_err <= tol[AIM_O]:
        return it, evaluations, pos_err, ori_err
    bound, inside_errors = np.inf, (np.inf, np.inf)
    if pos_err <= inside_p and ori_err <= inside_o:
        bound, inside_errors = near_slack, (pos_err, ori_err)
    _normal_equations(J, e, rows, A, g)
    biggest = 0.0
    for i in range(n):
        biggest = max(biggest, A[i, i])
    mu, nu = NIELSEN_TAU * max(biggest, 1e-12), 2.0
    while it < max_iter:
        it += 1
        _solve_damped(A, mu, g, L, dq)
        _capped_step(q, dq, max_step, model, q_try)
        predicted = step = 0.0
        for i in range(n):
            h = q_try[i] - q[i]
            step = max(step, abs(h))
            s = 0.0
            for k in range(n):
                s += A[i, k] * (q_try[k] - q[k])
            predicted += h * g[i] - 0.5 * h * s
        c = chain_with_frames(q_try, model, fz, fo, J_try)
        evaluations += 1
        energy_try, pos_try, ori_try = _residual(c, goal, orient, ROTATION_VECTOR, e_try)
        if energy_try < energy and predicted > 0.0:
            change = _change(q_try, seed)
            if change > bound:
                break
            rho = (energy - energy_try) / predicted
            q[:] = q_try
            J, J_try, e, e_try = J_try, J, e_try, e
            energy, pos_err, ori_err = energy_try, pos_try, ori_try
            if pos_err <= tol[AIM_P] and ori_err <= tol[AIM_O]:
                return it, evaluations, pos_err, ori_err
            if pos_err <= inside_p and ori_err <= inside_o:
                inside[:] = q
                inside_errors = (pos_err, ori_err)
                if bound == np.inf:
                    bound = max(near_factor * change, change + near_slack)
            _normal_equations(J, e, rows, A, g)
            mu *= max(1.0 / 3.0, 1.0 - (2.0 * rho - 1.0) ** 3)
            nu = 2.0
        else:
            if step <= STALL_STEP or mu > MAX_DAMPING:
                break
            mu *= nu
            nu *= 2.0
    if not (pos_err <= inside_p and ori_err <= inside_o) and inside_errors[0] < np.inf:
        q[:] = inside
        pos_err, ori_err = inside_errors
    return it, evaluations, pos_err, ori_err
