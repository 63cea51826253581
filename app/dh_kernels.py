"""Compiled (numba) kinematics of standard-DH serial arms: the solver's hot path.

Why compiled: a numpy FK of a 48-particle swarm costs ~35 us in array overhead; the same
arithmetic compiled is ~0.2 us per configuration, which is what lets a solve finish in tens of
microseconds.

A robot is passed as `model`, one (MODEL_ROWS, dof) float array (one array is one argument to
unbox per call, ~0.2 us, where a tuple of six arrays cost ~1 us): rows IS_PRISMATIC, THETA, D, A,
COS_ALPHA, SIN_ALPHA (precomputed: half the trigonometry of an FK), SIGN, LOWER, UPPER. The joint
variable q adds `sign * q` to d for a prismatic joint and to theta for a revolute one (sign = -1
is the downward mast). A target is `goal`, a (4, 4) homogeneous pose (identity rotation when the
target is position only, with orient = False). Every kernel is deterministic and releases the GIL.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

from app import kernel_cache

# Numba caches the machine code next to this file, so only the very first run pays to compile;
# kernel_cache drops that cache when any kernel module's source changed (numba would not).
JIT = {"cache": True, "nogil": True, "fastmath": False}
kernel_cache.check()

IS_PRISMATIC, THETA, D, A, COS_ALPHA, SIN_ALPHA, SIGN, LOWER, UPPER = range(9)
MODEL_ROWS = 9
JACOBI_SWEEPS = 30
LIMIT_SLACK = 1e-9  # joints this far outside a limit still pass (rounding in a caller's arithmetic)


@njit(**JIT)
def chain(q, model, frames_z, frames_o):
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
        th = model[THETA, j]
        d = model[D, j]
        if model[IS_PRISMATIC, j] > 0.5:
            d += model[SIGN, j] * q[j]
        else:
            th += model[SIGN, j] * q[j]
        ct, st = math.cos(th), math.sin(th)
        ca, sa, aj = model[COS_ALPHA, j], model[SIN_ALPHA, j], model[A, j]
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
def fk_batch(Q, model, out):
    """FK of every row of Q (n, dof) into out (n, 4, 4)."""
    none = np.empty((0, 3))
    for k in range(Q.shape[0]):
        x0, x1, x2, y0, y1, y2, z0, z1, z2, px, py, pz = chain(Q[k], model, none, none)
        o = out[k]
        o[0, 0], o[0, 1], o[0, 2], o[0, 3] = x0, x1, x2, px
        o[1, 0], o[1, 1], o[1, 2], o[1, 3] = y0, y1, y2, py
        o[2, 0], o[2, 1], o[2, 2], o[2, 3] = z0, z1, z2, pz
        o[3, 0], o[3, 1], o[3, 2], o[3, 3] = 0.0, 0.0, 0.0, 1.0
    return out


@njit(**JIT)
def pose_error(c, goal, orient):
    """(position error, geodesic orientation error) of chain output c against the goal."""
    pos = math.sqrt((c[9] - goal[0, 3]) ** 2 + (c[10] - goal[1, 3]) ** 2
                    + (c[11] - goal[2, 3]) ** 2)
    if not orient:
        return pos, 0.0
    return pos, rotation_error(c, goal)[3]


@njit(**JIT)
def errors(q, model, goal, orient):
    """(position error, orientation error) of one configuration."""
    return pose_error(chain(q, model, np.empty((0, 3)), np.empty((0, 3))), goal, orient)


@njit(**JIT)
def evaluate(X, model, goal, orient, pos_out, ori_out):
    """Position and orientation errors of every row of X against one goal."""
    none = np.empty((0, 3))
    for k in range(X.shape[0]):
        pos_out[k], ori_out[k] = pose_error(chain(X[k], model, none, none), goal, orient)


@njit(**JIT)
def rotation_error(c, goal):
    """(e_x, e_y, e_z, angle): the world-frame rotation vector e with goal_R = exp([e]x) R
    (axis * angle, robust near pi), and its angle, the geodesic orientation error."""
    x0, x1, x2, y0, y1, y2, z0, z1, z2 = c[0], c[1], c[2], c[3], c[4], c[5], c[6], c[7], c[8]
    # E = goal_R R^T, entry (i, k) = goal_R[i, :] . R[k, :]
    e00 = goal[0, 0] * x0 + goal[0, 1] * x1 + goal[0, 2] * x2
    e01 = goal[0, 0] * y0 + goal[0, 1] * y1 + goal[0, 2] * y2
    e02 = goal[0, 0] * z0 + goal[0, 1] * z1 + goal[0, 2] * z2
    e10 = goal[1, 0] * x0 + goal[1, 1] * x1 + goal[1, 2] * x2
    e11 = goal[1, 0] * y0 + goal[1, 1] * y1 + goal[1, 2] * y2
    e12 = goal[1, 0] * z0 + goal[1, 1] * z1 + goal[1, 2] * z2
    e20 = goal[2, 0] * x0 + goal[2, 1] * x1 + goal[2, 2] * x2
    e21 = goal[2, 0] * y0 + goal[2, 1] * y1 + goal[2, 2] * y2
    e22 = goal[2, 0] * z0 + goal[2, 1] * z1 + goal[2, 2] * z2
    vx, vy, vz = 0.5 * (e21 - e12), 0.5 * (e02 - e20), 0.5 * (e10 - e01)
    s = math.sqrt(vx * vx + vy * vy + vz * vz)
    cth = 0.5 * (e00 + e11 + e22 - 1.0)
    theta = math.atan2(s, cth)
    if s > 1e-7:
        k = theta / s
        return vx * k, vy * k, vz * k, theta
    if cth > 0.0:
        return vx, vy, vz, theta
    # theta ~ pi: the axis a is the dominant column of (E + I) / 2 ~ a a^T.
    if e00 >= e11 and e00 >= e22:
        ax, ay, az, norm = 0.5 * (e00 + 1.0), 0.5 * (e10 + e01), 0.5 * (e20 + e02), e00
    elif e11 >= e22:
        ax, ay, az, norm = 0.5 * (e01 + e10), 0.5 * (e11 + 1.0), 0.5 * (e21 + e12), e11
    else:
        ax, ay, az, norm = 0.5 * (e02 + e20), 0.5 * (e12 + e21), 0.5 * (e22 + 1.0), e22
    k = theta / math.sqrt(max(0.5 * (norm + 1.0), 1e-300))
    return ax * k, ay * k, az * k, theta


@njit(**JIT)
def _wrapped(angle, wrap):
    return math.atan2(math.sin(angle), math.cos(angle)) if wrap else angle


@njit(**JIT)
def rpy_error(c, goal, wrap):
    """The paper's eq. 8 posture error: target minus current intrinsic X-Y-Z roll, pitch, yaw,
    raw or wrapped to (-pi, pi]; undefined at pitch = +-pi/2 (Table 3's pose 3)."""
    roll = math.atan2(-goal[1, 2], goal[2, 2]) - math.atan2(-c[5], c[8])
    pitch = math.asin(min(1.0, max(-1.0, goal[0, 2]))) - math.asin(min(1.0, max(-1.0, c[2])))
    yaw = math.atan2(-goal[0, 1], goal[0, 0]) - math.atan2(-c[1], c[0])
    return _wrapped(roll, wrap), _wrapped(pitch, wrap), _wrapped(yaw, wrap)


@njit(**JIT)
def chain_with_frames(q, model, fz, fo, J):
    """FK of q that also fills the geometric Jacobian J (6, dof); returns the chain output."""
    c = chain(q, model, fz, fo)
    px, py, pz = c[9], c[10], c[11]
    for j in range(fz.shape[0]):
        sign = model[SIGN, j]
        zx, zy, zz = sign * fz[j, 0], sign * fz[j, 1], sign * fz[j, 2]
        if model[IS_PRISMATIC, j] > 0.5:
            J[0, j], J[1, j], J[2, j] = zx, zy, zz
            J[3, j] = J[4, j] = J[5, j] = 0.0
        else:
            rx, ry, rz = px - fo[j, 0], py - fo[j, 1], pz - fo[j, 2]
            J[0, j], J[1, j], J[2, j] = zy * rz - zz * ry, zz * rx - zx * rz, zx * ry - zy * rx
            J[3, j], J[4, j], J[5, j] = zx, zy, zz
    return c


@njit(**JIT)
def jacobian(q, model, J):
    """Geometric Jacobian (6, dof) into J (rows: linear, angular, in the base frame)."""
    n = q.shape[0]
    chain_with_frames(q, model, np.empty((n, 3)), np.empty((n, 3)), J)


@njit(**JIT)
def _symmetric_eigenvalues(S, out):
    """Eigenvalues of the symmetric matrix S (destroyed) by cyclic Jacobi rotations.

    Written out because numba's np.linalg needs SciPy's LAPACK at run time, and for a 6x6 matrix
    a few sweeps (~2 us) are as cheap as a LAPACK call would be through its wrapper.
    """
    n = S.shape[0]
    for _ in range(JACOBI_SWEEPS):
        off = diag = 0.0
        for p in range(n):
            diag += S[p, p] * S[p, p]
            for r in range(p + 1, n):
                off += S[p, r] * S[p, r]
        if off <= 1e-32 * diag or off == 0.0:
            break
        for p in range(n):
            for r in range(p + 1, n):
                apr = S[p, r]
                if apr == 0.0:
                    continue
                theta = (S[r, r] - S[p, p]) / (2.0 * apr)
                t = 1.0 / (abs(theta) + math.sqrt(theta * theta + 1.0))
                if theta < 0.0:
                    t = -t
                cs = 1.0 / math.sqrt(t * t + 1.0)
                sn = t * cs
                for k in range(n):
                    akp, akr = S[k, p], S[k, r]
                    S[k, p], S[k, r] = cs * akp - sn * akr, sn * akp + cs * akr
                for k in range(n):
                    apk, ark = S[p, k], S[r, k]
                    S[p, k], S[r, k] = cs * apk - sn * ark, sn * apk + cs * ark
    for p in range(n):
        out[p] = S[p, p]


@njit(**JIT)
def singularity(q, model):
    """(manipulability, smallest singular value) of the geometric Jacobian at q.

    Manipulability is Yoshikawa's sqrt(det(J J^T)) (sqrt(det(J^T J)) for arms with fewer than six
    joints): both come from the eigenvalues of the smaller Gram matrix. The rows mix metres and
    radians, as the Jacobian does; accurate down to ~1e-7 (the Gram matrix squares the condition).
    """
    n = q.shape[0]
    J = np.empty((6, n))
    jacobian(q, model, J)
    rows = min(n, 6)
    S = np.empty((rows, rows))
    for i in range(rows):
        for k in range(rows):
            s = 0.0
            if n <= 6:
                for r in range(6):
                    s += J[r, i] * J[r, k]
            else:
                for r in range(n):
                    s += J[i, r] * J[k, r]
            S[i, k] = s
    eig = np.empty(rows)
    _symmetric_eigenvalues(S, eig)
    det, smallest = 1.0, np.inf
    for value in eig:
        value = max(value, 0.0)
        det *= value
        smallest = min(smallest, value)
    return math.sqrt(det), math.sqrt(smallest)


@njit(**JIT)
def finish(q, seed, model, goal, orient):
    """Settle a method's answer in place and return its (position, orientation) errors.

    Clips q into the limits, then, given a seed (size > 0), brings each revolute angle to its
    2 pi equivalent nearest the seed when that is inside the limits: an answer a full turn away
    is the same pose, and the arm should not make the turn.
    """
    two_pi = 2.0 * math.pi
    for j in range(q.shape[0]):
        lo, hi = model[LOWER, j], model[UPPER, j]
        x = min(max(q[j], lo), hi)
        if seed.shape[0] > 0 and model[IS_PRISMATIC, j] < 0.5:
            turned = x - two_pi * round((x - seed[j]) / two_pi)
            if lo <= turned <= hi:
                x = turned
        q[j] = x
    return errors(q, model, goal, orient)


@njit(**JIT)
def first_bad_joint(q, model, slack):
    """Index of the first joint that is not finite or is outside its limits by more than slack
    (slack = inf: finiteness only), or -1: the check every request's joints go through."""
    for j in range(q.shape[0]):
        x = q[j]
        if not math.isfinite(x) or x < model[LOWER, j] - slack or x > model[UPPER, j] + slack:
            return j
    return -1
