"""Compiled (numba) kernels for standard-DH serial arms: the solver's hot path.

Why compiled: a numpy FK of a 48-particle swarm costs ~35 us in array overhead, and a damped
least-squares step ~40 us; the same arithmetic compiled is ~0.2 us per configuration and ~1 us
per step, which is what lets the solver answer in well under a millisecond.

A robot is passed as `dh`, a tuple of six float arrays (one entry per joint):
(is_prismatic, theta0, d0, a, alpha, sign). The joint variable q adds `sign * q` to d for a
prismatic joint and to theta for a revolute one (sign = -1 is the downward mast).
Every kernel is deterministic and allocation-light; randomness is drawn by the caller.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

# Numba caches the machine code next to this file, so only the very first run pays to compile.
JIT = {"cache": True, "nogil": True, "fastmath": False}


@njit(**JIT)
def _link(j, qj, dh):
    """cos/sin of theta and alpha, d and a of joint j at joint value qj."""
    is_pri, theta0, d0, a, alpha, sign = dh
    th = theta0[j]
    d = d0[j]
    if is_pri[j] > 0.5:
        d += sign[j] * qj
    else:
        th += sign[j] * qj
    return math.cos(th), math.sin(th), math.cos(alpha[j]), math.sin(alpha[j]), d, a[j]


@njit(**JIT)
def _chain(q, dh, frames_z, frames_o):
    """FK of one configuration; returns (R 3x3 as 9 scalars, p as 3).

    With old rotation columns c0, c1, c2 and A = Rz(th) Tz(d) Tx(a) Rx(alpha):
    p += a (ct c0 + st c1) + d c2;  m = ct c1 - st c0;
    c0' = ct c0 + st c1;  c1' = ca m + sa c2;  c2' = ca c2 - sa m.
    When frames_z / frames_o have rows, the z axis and origin of frame j-1 (the axis joint j
    moves about) are written to row j, for the Jacobian.
    """
    x0, y0, z0 = 1.0, 0.0, 0.0  # column 0
    x1, y1, z1 = 0.0, 1.0, 0.0  # column 1
    x2, y2, z2 = 0.0, 0.0, 1.0  # column 2
    px = py = pz = 0.0
    store = frames_z.shape[0] > 0
    for j in range(q.shape[0]):
        if store:
            frames_z[j, 0], frames_z[j, 1], frames_z[j, 2] = x2, y2, z2
            frames_o[j, 0], frames_o[j, 1], frames_o[j, 2] = px, py, pz
        ct, st, ca, sa, d, aj = _link(j, q[j], dh)
        n0x, n0y, n0z = ct * x0 + st * x1, ct * y0 + st * y1, ct * z0 + st * z1
        mx, my, mz = ct * x1 - st * x0, ct * y1 - st * y0, ct * z1 - st * z0
        px += aj * n0x + d * x2
        py += aj * n0y + d * y2
        pz += aj * n0z + d * z2
        x1, y1, z1, x2, y2, z2 = (ca * mx + sa * x2, ca * my + sa * y2, ca * mz + sa * z2,
                                  ca * x2 - sa * mx, ca * y2 - sa * my, ca * z2 - sa * mz)
        x0, y0, z0 = n0x, n0y, n0z
    return x0, x1, x2, y0, y1, y2, z0, z1, z2, px, py, pz


@njit(**JIT)
def fk_batch(Q, dh, out):
    """FK of every row of Q (n, dof) into out (n, 4, 4)."""
    none = np.empty((0, 3))
    for k in range(Q.shape[0]):
        x0, x1, x2, y0, y1, y2, z0, z1, z2, px, py, pz = _chain(Q[k], dh, none, none)
        o = out[k]
        o[0, 0], o[0, 1], o[0, 2], o[0, 3] = x0, x1, x2, px
        o[1, 0], o[1, 1], o[1, 2], o[1, 3] = y0, y1, y2, py
        o[2, 0], o[2, 1], o[2, 2], o[2, 3] = z0, z1, z2, pz
        o[3, 0], o[3, 1], o[3, 2], o[3, 3] = 0.0, 0.0, 0.0, 1.0
    return out


@njit(**JIT)
def _pose_error(c, tR, tp, orient):
    """(position error, geodesic orientation error) of chain output c against the target."""
    x0, x1, x2, y0, y1, y2, z0, z1, z2, px, py, pz = c
    pos = math.sqrt((px - tp[0]) ** 2 + (py - tp[1]) ** 2 + (pz - tp[2]) ** 2)
    if not orient:
        return pos, 0.0
    # D = tR^T R; its trace and the vee of D - D^T give cos and sin of the angle.
    d00 = tR[0, 0] * x0 + tR[1, 0] * y0 + tR[2, 0] * z0
    d11 = tR[0, 1] * x1 + tR[1, 1] * y1 + tR[2, 1] * z1
    d22 = tR[0, 2] * x2 + tR[1, 2] * y2 + tR[2, 2] * z2
    d01 = tR[0, 0] * x1 + tR[1, 0] * y1 + tR[2, 0] * z1
    d10 = tR[0, 1] * x0 + tR[1, 1] * y0 + tR[2, 1] * z0
    d02 = tR[0, 0] * x2 + tR[1, 0] * y2 + tR[2, 0] * z2
    d20 = tR[0, 2] * x0 + tR[1, 2] * y0 + tR[2, 2] * z0
    d12 = tR[0, 1] * x2 + tR[1, 1] * y2 + tR[2, 1] * z2
    d21 = tR[0, 2] * x1 + tR[1, 2] * y1 + tR[2, 2] * z1
    s = 0.5 * math.sqrt((d21 - d12) ** 2 + (d02 - d20) ** 2 + (d10 - d01) ** 2)
    return pos, math.atan2(s, 0.5 * (d00 + d11 + d22 - 1.0))


@njit(**JIT)
def evaluate(X, dh, tR, tp, orient, pos_out, ori_out):
    """Position and orientation errors of every row of X against one target."""
    none = np.empty((0, 3))
    for k in range(X.shape[0]):
        pos_out[k], ori_out[k] = _pose_error(_chain(X[k], dh, none, none),
                                             tR, tp, orient)


@njit(**JIT)
def swarm_step(X, V, P, Pf, Perr, g, r1, r2, w, c1, c2, vmax, lower, upper,
               dh, tR, tp, orient, rho, sigma):
    """One PSO iteration (eqs. 6-7, or 17 when c1 = 0) with Step 10's clip to the limits.

    Updates X, V in place, re-evaluates f = rho * pos + sigma * ori, and keeps personal bests
    (P, their objective Pf and their (pos, ori) errors Perr). The caller picks the global best.
    """
    n, dof = X.shape
    none = np.empty((0, 3))
    for k in range(n):
        for j in range(dof):
            v = w * V[k, j] + c1 * r1[k, j] * (P[k, j] - X[k, j]) + c2 * r2[k, j] * (g[j] - X[k, j])
            v = min(max(v, -vmax[j]), vmax[j])
            x = X[k, j] + v
            if x < lower[j]:
                x, v = lower[j], 0.0
            elif x > upper[j]:
                x, v = upper[j], 0.0
            X[k, j] = x
            V[k, j] = v
        pos, ori = _pose_error(_chain(X[k], dh, none, none), tR, tp, orient)
        f = rho * pos + sigma * ori
        if f < Pf[k]:
            Pf[k] = f
            Perr[k, 0], Perr[k, 1] = pos, ori
            P[k, :] = X[k, :]


@njit(**JIT)
def _rotation_error(c, tR):
    """World-frame rotation vector e with tR = exp([e]x) R (axis * angle, robust near pi)."""
    x0, x1, x2, y0, y1, y2, z0, z1, z2 = c[0], c[1], c[2], c[3], c[4], c[5], c[6], c[7], c[8]
    # E = tR R^T
    e = np.empty((3, 3))
    for i in range(3):
        e[i, 0] = tR[i, 0] * x0 + tR[i, 1] * x1 + tR[i, 2] * x2
        e[i, 1] = tR[i, 0] * y0 + tR[i, 1] * y1 + tR[i, 2] * y2
        e[i, 2] = tR[i, 0] * z0 + tR[i, 1] * z1 + tR[i, 2] * z2
    vx, vy, vz = 0.5 * (e[2, 1] - e[1, 2]), 0.5 * (e[0, 2] - e[2, 0]), 0.5 * (e[1, 0] - e[0, 1])
    s = math.sqrt(vx * vx + vy * vy + vz * vz)
    cth = 0.5 * (e[0, 0] + e[1, 1] + e[2, 2] - 1.0)
    theta = math.atan2(s, cth)
    if s > 1e-7:
        k = theta / s
        return vx * k, vy * k, vz * k
    if cth > 0.0:
        return vx, vy, vz
    # theta ~ pi: axis from the symmetric part, (E + I) / 2 ~ a a^T.
    i = 0
    if e[1, 1] > e[i, i]:
        i = 1
    if e[2, 2] > e[i, i]:
        i = 2
    col = np.array([0.5 * (e[0, i] + e[i, 0]), 0.5 * (e[1, i] + e[i, 1]),
                    0.5 * (e[2, i] + e[i, 2])])
    col[i] = 0.5 * (e[i, i] + 1.0)
    col /= math.sqrt(max(col[i], 1e-300))
    return col[0] * theta, col[1] * theta, col[2] * theta


@njit(**JIT)
def jacobian(q, dh, J):
    """Geometric Jacobian (6, dof) into J (rows: linear, angular, in the base frame)."""
    n = q.shape[0]
    fz = np.empty((n, 3))
    fo = np.empty((n, 3))
    c = _chain(q, dh, fz, fo)
    _fill_jacobian(c, dh, fz, fo, J)
    return c


@njit(**JIT)
def _fill_jacobian(c, dh, fz, fo, J):
    is_pri, sign = dh[0], dh[5]
    px, py, pz = c[9], c[10], c[11]
    for j in range(fz.shape[0]):
        zx, zy, zz = sign[j] * fz[j, 0], sign[j] * fz[j, 1], sign[j] * fz[j, 2]
        if is_pri[j] > 0.5:
            J[0, j], J[1, j], J[2, j] = zx, zy, zz
            J[3, j] = J[4, j] = J[5, j] = 0.0
        else:
            rx, ry, rz = px - fo[j, 0], py - fo[j, 1], pz - fo[j, 2]
            J[0, j], J[1, j], J[2, j] = zy * rz - zz * ry, zz * rx - zx * rz, zx * ry - zy * rx
            J[3, j], J[4, j], J[5, j] = zx, zy, zz


@njit(**JIT)
def _solve_spd(A, b, out):
    """Solve A x = b for symmetric positive definite A (Cholesky, in place on A)."""
    n = A.shape[0]
    for j in range(n):
        s = A[j, j]
        for k in range(j):
            s -= A[j, k] * A[j, k]
        s = math.sqrt(max(s, 1e-300))
        A[j, j] = s
        for i in range(j + 1, n):
            t = A[i, j]
            for k in range(j):
                t -= A[i, k] * A[j, k]
            A[i, j] = t / s
    for i in range(n):
        t = b[i]
        for k in range(i):
            t -= A[i, k] * out[k]
        out[i] = t / A[i, i]
    for i in range(n - 1, -1, -1):
        t = out[i]
        for k in range(i + 1, n):
            t -= A[k, i] * out[k]
        out[i] = t / A[i, i]


@njit(**JIT)
def damped_least_squares(q, dh, tR, tp, orient, tol_p, tol_o, max_iter, lower, upper,
                         damping, max_step):
    """Levenberg-Marquardt refinement of q in place; returns (iterations, pos err, ori err).

    dq = (J^T W J + (damping * E + 1e-9) I)^-1 J^T W e with E = e^T W e / 2 (Chan-Lawrence
    damping: it vanishes as the error does, so the last steps are Gauss-Newton and converge
    quadratically to 1e-9 and below). W drops the rotation rows for position-only targets. Each
    step is capped at max_step (rad or m per joint) and clipped to the limits.
    """
    n = q.shape[0]
    fz = np.empty((n, 3))
    fo = np.empty((n, 3))
    J = np.empty((6, n))
    e = np.zeros(6)
    A = np.empty((n, n))
    g = np.empty(n)
    dq = np.empty(n)
    pos_err = ori_err = np.inf
    rows = 6 if orient else 3
    for it in range(max_iter + 1):
        c = _chain(q, dh, fz, fo)
        pos_err, ori_err = _pose_error(c, tR, tp, orient)
        if pos_err <= tol_p and ori_err <= tol_o:
            return it, pos_err, ori_err
        if it == max_iter:
            break
        e[0], e[1], e[2] = tp[0] - c[9], tp[1] - c[10], tp[2] - c[11]
        if orient:
            e[3], e[4], e[5] = _rotation_error(c, tR)
        energy = 0.0
        for r in range(rows):
            energy += 0.5 * e[r] * e[r]
        _fill_jacobian(c, dh, fz, fo, J)
        lam = damping * energy + 1e-9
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
            A[i, i] += lam
        _solve_spd(A, g, dq)
        biggest = 0.0
        for i in range(n):
            biggest = max(biggest, abs(dq[i]))
        scale = max_step / biggest if biggest > max_step else 1.0
        for i in range(n):
            q[i] = min(max(q[i] + scale * dq[i], lower[i]), upper[i])
    return max_iter, pos_err, ori_err


def warm_up() -> None:
    """Load (or compile, on a first run) every kernel now, so no solve pays for it."""
    dh = tuple(np.array([v]) for v in (0.0, 0.0, 0.0, 1.0, 0.0, 1.0))
    Q = np.zeros((2, 1))
    R, p = np.eye(3), np.zeros(3)
    fk_batch(Q, dh, np.empty((2, 4, 4)))
    pos, ori = np.empty(2), np.empty(2)
    for orient in (True, False):
        evaluate(Q, dh, R, p, orient, pos, ori)
        swarm_step(Q.copy(), Q.copy(), Q.copy(), np.full(2, np.inf), np.zeros((2, 2)),
                   np.zeros(1), Q, Q, 0.5, 1.0, 1.0, np.ones(1), -np.ones(1), np.ones(1),
                   dh, R, p, orient, 1.0, 1.0)
        damped_least_squares(np.zeros(1), dh, R, p, orient, 1e-3, 1e-3, 2, -np.ones(1),
                             np.ones(1), 0.1, 1.0)
    jacobian(np.zeros(1), dh, np.empty((6, 1)))
