"""The warm start's answer pulled back toward the seed, inside the tolerance.

The local solve (`lm.local_least_squares`) ends at the first answer inside the tolerance on
its way to the polish margin. Near a singular Jacobian that can be much farther from the seed
than needed: the tolerance band is wide along the weak direction, and the path to it is not
the shortest one (measured: a joint moved 0.155 rad where an answer within tolerance 0.063 rad
from the seed exists). `toward_seed` walks from that answer to the nearest point of the band
(2-norm of the joint change), each step the linearised problem

    min |dq - (seed - q)|^2  subject to  |W (e - J dq)| <= reach,

W scaling the position rows by 1 / tolerance_position and the rotation rows by 1 /
tolerance_orientation, solved on its damping curve dq(lam) = (J^T W^2 J + lam I)^-1
(J^T W^2 e + lam (seed - q)) by bisection on log lam (the residual grows with lam), and
taken (halved until it is) only if the true errors stay within `inside` of the tolerance and
the change shrinks.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

from app.dh_kernels import JIT, LOWER, UPPER, chain_with_frames
from app.ik.lm import ROTATION_VECTOR, TOL_O, TOL_P, _residual, _solve_damped

STEPS = 12  # linearised steps at most
REACH = 0.8  # the scaled residual a step aims at (the band is 1; the margin is nonlinearity)
HALVINGS = 5  # of a step whose true errors leave the band or that does not come nearer
BISECTIONS = 40  # on log lam in [LAM_LOW, LAM_HIGH]
LAM_LOW, LAM_HIGH = 1e-12, 1e12
DONE = 1e-6  # rad or m: a step shrinking the change less than this ends the walk


@njit(**JIT)
def _distance(q, seed):
    s = 0.0
    for i in range(q.shape[0]):
        s += (q[i] - seed[i]) ** 2
    return math.sqrt(s)


@njit(**JIT)
def _step(J, e, rows, w, v, lam, A, b, L, dq):
    """dq(lam) on the damping curve; returns its scaled residual |W (e - J dq)|."""
    n = A.shape[0]
    for i in range(n):
        s = 0.0
        for r in range(rows):
            s += J[r, i] * w[r] * w[r] * e[r]
        b[i] = s + lam * v[i]
        for k in range(i + 1):
            s = 0.0
            for r in range(rows):
                s += J[r, i] * w[r] * w[r] * J[r, k]
            A[i, k] = s
            A[k, i] = s
    _solve_damped(A, lam, b, L, dq)
    total = 0.0
    for r in range(rows):
        s = e[r]
        for i in range(n):
            s -= J[r, i] * dq[i]
        total += (w[r] * s) ** 2
    return math.sqrt(total)


@njit(**JIT)
def toward_seed(q, seed, model, goal, orient, tol, inside):
    """Move q (inside the tolerance) in place toward the seed while every true error stays
    within `inside` times its tolerance; returns the FK evaluations spent."""
    n = q.shape[0]
    rows = 6 if orient else 3
    fz, fo, J = np.empty((n, 3)), np.empty((n, 3)), np.empty((6, n))
    e, w = np.zeros(6), np.empty(6)
    A, L = np.empty((n, n)), np.empty((n, n))
    b, dq, v, q_try = np.empty(n), np.empty(n), np.empty(n), np.empty(n)
    for r in range(6):
        w[r] = 1.0 / (tol[TOL_P] if r < 3 else tol[TOL_O])
    evaluations = 0
    for _ in range(STEPS):
        _residual(chain_with_frames(q, model, fz, fo, J), goal, orient, ROTATION_VECTOR, e)
        evaluations += 1
        for i in range(n):
            v[i] = seed[i] - q[i]
        if _step(J, e, rows, w, v, LAM_LOW, A, b, L, dq) > REACH:
            break  # not even the constraint's own step reaches the band's core
        low, high = math.log(LAM_LOW), math.log(LAM_HIGH)
        for _ in range(BISECTIONS):
            mid = 0.5 * (low + high)
            if _step(J, e, rows, w, v, math.exp(mid), A, b, L, dq) > REACH:
                high = mid
            else:
                low = mid
        _step(J, e, rows, w, v, math.exp(low), A, b, L, dq)
        before, fraction, taken = _distance(q, seed), 1.0, False
        for _ in range(HALVINGS):  # the linear model can be too hopeful: shorter steps
            for i in range(n):
                q_try[i] = min(max(q[i] + fraction * dq[i], model[LOWER, i]), model[UPPER, i])
            _, pos, ori = _residual(chain_with_frames(q_try, model, fz, fo, J), goal, orient,
                                    ROTATION_VECTOR, e)
            evaluations += 1
            after = _distance(q_try, seed)
            if pos <= inside * tol[TOL_P] and ori <= inside * tol[TOL_O] and after < before:
                taken = True
                break
            fraction *= 0.5
        if not taken:
            break
        q[:] = q_try
        if before - after < DONE:
            break
    return evaluations
