"""Compiled kernels of position priority: the position first, then the orientation as close as
the arm allows there (Section 3.2's PSO-1 -> PSO-2, Step 8: "the end effector position remains
the same but the desired orientation is obtained", made exact).

`constrained_solve` minimises half the squared geodesic orientation error t subject to the
position, p(q) = p*, and the joint limits, from a start q:
- While the position is more than NEWTON_SWITCH away (PSO-1's hand-over distance), only the
  position moves: dq = J_p^T (J_p J_p^T + mu I)^-1 e_p, taken if it lowers the position error.
- Then SQP: Newton steps on the Lagrangian t^2 / 2 + nu . (p - p*) with its exact Hessian in
  closed form (`_newton_matrix`), made positive definite by a modified Cholesky and Levenberg's
  mu, solved through the Schur complement of the position rows (`_kkt`): the position is met to
  first order at every step. The gradient of t^2 / 2 is exactly -J_o^T e for the rotation
  vector e of R_target R^T (e is an eigenvector of the log map's Jacobian), so the fixed points
  are the constrained minima of the geodesic angle itself.
- Joints at a limit whose step points outward are frozen and the step solved again (an active
  set); after each step up to CORRECTIONS minimum-norm corrections bring the position back (the
  second-order correction of SQP), and the step is taken only if an exact-penalty merit
  t^2 / 2 + kappa |e_p| falls, so the iterate only goes downhill from where it starts, which is
  what keeps a warm start on the seed's branch.
Where the full pose is out of reach the minimum lies where the reachable orientations fold (on
this arm th4 = +-pi/2, a singular Jacobian) or at a joint limit. A Gauss-Newton model (J_o^T J_o
for the Hessian) crawls there, with linear convergence, since the residual does not vanish and
the fold's curvature is second order; the exact Hessian converges in a few steps.

`priority_round` is one compiled round of the cold (or widened) search: a swarm, PSO-1 on the
position (eq. 15) and PSO-2 around its best (eq. 18), then the constrained solve from the best
personal bests of both, keeping the best answer (`offer`): position within tolerance first, then
the smallest orientation error, then (given a seed) the smallest joint change.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

from app.dh_kernels import JIT, LOWER, UPPER, chain_with_frames, rotation_error
from app.ik.dpso_kernels import interleaved, ranked_swarms
from app.ik.lm import AIM_O, AIM_P, TOL_O, TOL_P, _capped_step, _change
from app.ik.swarm_kernels import penalty, scratch

# settings of constrained_solve.
MAX_ITERATIONS, MAX_STEP, BAND, DAMPING, STALL, NEAR_FACTOR, NEAR_SLACK, INSIDE, \
    CANDIDATES, AGREE, POSITION_CHECK, ORIENTATION_CHECK, GIVE_UP_MARGIN, NEWTON_SWITCH = range(14)
# info of priority_round: the best answer so far and the work spent (carried across rounds).
MISSED, ERROR, CHANGE, EXACT, AGREED, PSO1_IT, PSO2_IT, STEPS, EVALUATIONS = range(9)
INFO_SIZE = 9
# params of priority_round (the swarm half; the solve's own settings are apart).
POSITION_SWITCH, PSO2_SPREAD, VMAX_FRACTION = range(3)

POSITION_SOFT = 1e-6  # eps / mu: how soft the position rows are (a position singularity's guard)
MIN_DAMPING, MAX_DAMPING = 1e-9, 1e12
STALL_STEP = 1e-12  # rad or m: a trust radius this small means the minimum is reached
AT_LIMIT = 1e-12  # rad or m: a joint this close to a limit is at it
POSITION_FINISH = 4  # corrections of the position alone at the end, when above its aim
CORRECTIONS = 3  # corrections back onto the position after a step along it
STEP_DONE = 1e-6  # rad or m: a Newton step this small (position in band) means converged
RHO = 10.0  # weight of J_p^T J_p added to the Newton matrix (convexity along the position rows)
PIVOT_FLOOR = 1e-10  # of the largest diagonal: the smallest pivot _cholesky keeps
KAPPA = 10.0  # per metre: the least weight of the position in the merit t^2 / 2 + kappa |e_p|


@njit(**JIT)
def _errors(c, goal, e):
    """Fill e (position difference, rotation vector of goal_R R^T); returns (pos, ori)."""
    e[0], e[1], e[2] = goal[0, 3] - c[9], goal[1, 3] - c[10], goal[2, 3] - c[11]
    e[3], e[4], e[5], ori = rotation_error(c, goal)
    return math.sqrt(e[0] * e[0] + e[1] * e[1] + e[2] * e[2]), ori


@njit(**JIT)
def _cholesky(A, L):
    """A + D = L L^T with D >= 0 diagonal, zero when A is positive definite: a pivot below
    PIVOT_FLOOR times the largest diagonal (a direction of negative or no curvature) is raised
    to its magnitude, or to the floor (Gill and Murray's modified Cholesky, simplified): one
    pass, and the step it gives always goes downhill."""
    n = A.shape[0]
    floor = 0.0
    for j in range(n):
        floor = max(floor, abs(A[j, j]))
    floor = PIVOT_FLOOR * max(floor, 1e-300)
    for j in range(n):
        s = A[j, j]
        for k in range(j):
            s -= L[j, k] * L[j, k]
        if s < floor:
            s = max(abs(s), floor)
        s = math.sqrt(s)
        L[j, j] = s
        for i in range(j + 1, n):
            t = A[i, j]
            for k in range(j):
                t -= L[i, k] * L[j, k]
            L[i, j] = t / s


@njit(**JIT)
def _newton_matrix(J, c, goal, e, nu, rho, m, g, H):
    """H = the Hessian of the Lagrangian t^2 / 2 + nu . (p - p*), t the geodesic orientation
    error, plus rho J_p^T J_p (convexity along the position rows, which the constraint fixes
    anyway); m (3, 3) and g (n) are scratch.

    With u_i the signed axis of revolute joint i (J's angular column, 0 for a prismatic joint),
    x_k the tool's axes, a_k the target's and M = R_target R^T, f = 1 - cos t =
    (3 - sum_k a_k . x_k) / 2 has, since d x_k / d q_i = u_i x x_k and, for j <= i,
    d^2 x_k / d q_i d q_j = u_j x (u_i x x_k), the Hessian ((u_i . u_j) tr M - u_i^T M u_j) / 2.
    Then t^2 / 2 = F(f) gives (t / sin t) H_f + ((1 - t cot t) / t^2) g g^T with
    g = J_o^T e (e the rotation vector, t = |e|): convex along t where f is not (t > pi / 2).
    The position's second derivative for j <= i is u_j x J_p[:, i] (joint j turns everything
    after it)."""
    n = J.shape[1]
    for a in range(3):
        for b in range(3):
            m[a, b] = goal[a, 0] * c[3 * b] + goal[a, 1] * c[3 * b + 1] + goal[a, 2] * c[3 * b + 2]
    trace = m[0, 0] + m[1, 1] + m[2, 2]
    t = math.sqrt(e[3] * e[3] + e[4] * e[4] + e[5] * e[5])
    if t < 1e-4:
        s1, k2 = 1.0 + t * t / 6.0, 1.0 / 3.0 + t * t / 45.0
    else:
        sine = max(math.sin(t), 1e-3)
        s1, k2 = t / sine, (1.0 - t * math.cos(t) / sine) / (t * t)
    for i in range(n):
        g[i] = J[3, i] * e[3] + J[4, i] * e[4] + J[5, i] * e[5]
    for i in range(n):
        ux, uy, uz = J[3, i], J[4, i], J[5, i]
        mux = m[0, 0] * ux + m[1, 0] * uy + m[2, 0] * uz  # (u_i^T M) as a row
        muy = m[0, 1] * ux + m[1, 1] * uy + m[2, 1] * uz
        muz = m[0, 2] * ux + m[1, 2] * uy + m[2, 2] * uz
        for k in range(i + 1):
            vx, vy, vz = J[3, k], J[4, k], J[5, k]
            h = 0.5 * s1 * ((ux * vx + uy * vy + uz * vz) * trace
                            - (mux * vx + muy * vy + muz * vz)) + k2 * g[i] * g[k]
            # nu . (u_k x Jp_i) = Jp_i . (nu x u_k)
            cx, cy, cz = nu[1] * vz - nu[2] * vy, nu[2] * vx - nu[0] * vz, nu[0] * vy - nu[1] * vx
            h += J[0, i] * cx + J[1, i] * cy + J[2, i] * cz
            h += rho * (J[0, i] * J[0, k] + J[1, i] * J[1, k] + J[2, i] * J[2, k])
            H[i, k] = h
            H[k, i] = h


@njit(**JIT)
def _kkt(J, H, b, ep, free, mu, work, dq, lam):
    """Solve H dq = b + J_p^T lam, J_p dq = ep (softened by POSITION_SOFT * mu) over the free
    joints: with H + D = L L^T (`_cholesky`), Y = L^-1 J_p^T, y = L^-1 b, the position rows'
    Schur complement S = Y^T Y + eps I gives lam = S^-1 (ep - Y^T y), dq = L^-T (y + Y lam)."""
    n = J.shape[1]
    L, Y, y, S, r = work[1], work[2], work[3], work[4], work[6]
    _cholesky(H, L)
    for i in range(n):  # forward substitution of J_p^T's three columns and of b at once
        t0 = J[0, i] if free[i] else 0.0
        t1 = J[1, i] if free[i] else 0.0
        t2 = J[2, i] if free[i] else 0.0
        t3 = b[i] if free[i] else 0.0
        for k in range(i):
            lik = L[i, k]
            t0 -= lik * Y[0, k]
            t1 -= lik * Y[1, k]
            t2 -= lik * Y[2, k]
            t3 -= lik * y[k]
        d = 1.0 / L[i, i]
        Y[0, i], Y[1, i], Y[2, i], y[i] = t0 * d, t1 * d, t2 * d, t3 * d
    eps = POSITION_SOFT * mu
    for a in range(3):
        t = ep[a]
        for i in range(n):
            t -= Y[a, i] * y[i]
        r[a] = t
        for k in range(a + 1):
            s = 0.0
            for i in range(n):
                s += Y[a, i] * Y[k, i]
            S[a, k] = s
            S[k, a] = s
        S[a, a] += eps
    _solve3(S, r, lam)
    for i in range(n - 1, -1, -1):  # back substitution of y + Y lam
        t = y[i] + Y[0, i] * lam[0] + Y[1, i] * lam[1] + Y[2, i] * lam[2]
        for k in range(i + 1, n):
            t -= L[k, i] * dq[k]
        dq[i] = t / L[i, i]


@njit(**JIT)
def _solve3(S, r, out):
    """out = S^-1 r for a symmetric positive semi-definite 3x3 S (pivots floored as in
    `_cholesky`: a position singularity leaves its direction unmoved rather than fly off)."""
    floor = PIVOT_FLOOR * max(max(S[0, 0], S[1, 1], S[2, 2]), 1e-300)
    l00 = math.sqrt(max(S[0, 0], floor))
    l10, l20 = S[1, 0] / l00, S[2, 0] / l00
    l11 = math.sqrt(max(S[1, 1] - l10 * l10, floor))
    l21 = (S[2, 1] - l20 * l10) / l11
    l22 = math.sqrt(max(S[2, 2] - l20 * l20 - l21 * l21, floor))
    z0 = r[0] / l00
    z1 = (r[1] - l10 * z0) / l11
    z2 = (r[2] - l20 * z0 - l21 * z1) / l22
    out[2] = z2 / l22
    out[1] = (z1 - l21 * out[2]) / l11
    out[0] = (z0 - l10 * out[1] - l20 * out[2]) / l00


@njit(**JIT)
def _position_step(q, J, e, mu, model, work, free, dq):
    """The position alone: dq = J_p^T (J_p J_p^T + mu I)^-1 e_p over the free joints, joints at
    a limit whose step points outward frozen (once): the phase before the orientation, and the
    corrections back onto the position after a step along it."""
    n = q.shape[0]
    S, lam = work[4], work[7]
    for i in range(n):
        free[i] = True
    for _ in range(2):
        for a in range(3):
            for k in range(a + 1):
                s = 0.0
                for i in range(n):
                    if free[i]:
                        s += J[a, i] * J[k, i]
                S[a, k] = s
                S[k, a] = s
            S[a, a] += mu
        _solve3(S, e, lam)
        for i in range(n):
            dq[i] = (J[0, i] * lam[0] + J[1, i] * lam[1] + J[2, i] * lam[2]) if free[i] else 0.0
        if not _freeze_outward(q, dq, model, free):
            break
    for i in range(n):
        if not free[i]:
            dq[i] = 0.0


@njit(**JIT)
def _freeze_outward(q, dq, model, free):
    """Freeze the free joints at a limit whose step points out of it; True if any was."""
    changed = False
    for i in range(q.shape[0]):
        if free[i] and ((dq[i] < 0.0 and q[i] <= model[LOWER, i] + AT_LIMIT)
                        or (dq[i] > 0.0 and q[i] >= model[UPPER, i] - AT_LIMIT)):
            free[i] = False
            changed = True
    return changed


@njit(**JIT)
def _newton_step(q, J, c, e, goal, mu, nu, rho, model, work, free, dq):
    """The SQP step on half the squared orientation error under the position, with an active
    set (joints at a limit whose step points outward are frozen and the step solved again,
    until none does); nu, the position's multipliers, is updated in place."""
    n = q.shape[0]
    H, m, lam, b, H0, b0 = work[0], work[5], work[7], work[8], work[9], work[10]
    _newton_matrix(J, c, goal, e, nu, rho, m, b, H0)
    for i in range(n):
        # -grad t^2 / 2 = J_o^T e (the rotation vector is an eigenvector of the log map's
        # Jacobian), plus rho J_p^T e_p (the convexity term's share of the right-hand side)
        b0[i] = J[3, i] * e[3] + J[4, i] * e[4] + J[5, i] * e[5] \
            + rho * (J[0, i] * e[0] + J[1, i] * e[1] + J[2, i] * e[2])
    for i in range(n):
        free[i] = True
    for _ in range(n + 1):
        for i in range(n):
            for k in range(n):
                H[i, k] = H0[i, k] if free[i] and free[k] else 0.0
            H[i, i] += mu if free[i] else 1.0
            b[i] = b0[i] if free[i] else 0.0
        _kkt(J, H, b, e, free, mu, work, dq, lam)
        if not _freeze_outward(q, dq, model, free):
            break
    for a in range(3):  # H dq = b + J_p^T lam: the Lagrangian's nu is -lam
        nu[a] = -lam[a]


@njit(**JIT)
def _move(q, dq, radius, model, q_new):
    """q_new = q + dq scaled to at most radius per joint, clipped to the limits; returns the
    largest joint change."""
    _capped_step(q, dq, radius, model, q_new)
    return _change(q_new, q)


@njit(**JIT)
def _largest(v):
    biggest = 0.0
    for x in v:
        biggest = max(biggest, abs(x))
    return biggest


@njit(**JIT)
def _workspace(n):
    """Scratch arrays: H, L (n, n), Y (3, n), y (n), S, m (3, 3), r, lam (3), b (n), H0 (n, n),
    b0 (n)."""
    return (np.empty((n, n)), np.empty((n, n)), np.empty((3, n)), np.empty(n),
            np.empty((3, 3)), np.empty((3, 3)), np.empty(3), np.empty(3), np.empty(n),
            np.empty((n, n)), np.empty(n))


@njit(**JIT)
def _evaluate(q, model, goal, fz, fo, J, c, e):
    """FK and Jacobian of q into J, the pose into c (12), the errors into e: position
    difference (0-2), rotation vector of goal_R R^T (3-5); returns (pos, ori)."""
    out = chain_with_frames(q, model, fz, fo, J)
    for k in range(12):
        c[k] = out[k]
    pos, ori = _errors(out, goal, e)
    return pos, ori


@njit(**JIT)
def constrained_solve(q, model, goal, tol, settings, give_up):
    """Position first, then the smallest orientation error the position leaves, from q, in
    place (the module docstring's method); returns (iterations, evaluations, pos err, ori err).

    Position-only steps while the position is more than max(settings[NEWTON_SWITCH],
    settings[BAND] * tolerance) away, Newton steps within (a step may not leave that distance).
    Stops when both errors are within their aims (tol[AIM_P], tol[AIM_O]: the full pose is
    reached); when, with the position inside settings[BAND] times its tolerance, a Newton step
    is under STEP_DONE or an accepted one lowers the merit by less than settings[STALL] of it;
    when the trust radius collapses; or after settings[MAX_ITERATIONS] steps. The trust radius
    starts at settings[MAX_STEP] rad or m per joint, halves on a refused step and doubles on a
    taken one (settings[DAMPING] is the initial mu). Once both errors are well inside their
    tolerances (settings[INSIDE] of them) at a largest joint change c from the start, it stops
    rather than move further than max(settings[NEAR_FACTOR] * c, c + settings[NEAR_SLACK]) on
    its way to the aims, as the warm start's local solve does (app/ik/lm.py). If the position
    is then still above its aim, up to POSITION_FINISH corrections settle it.

    A start that has not brought the position within the Newton distance after
    settings[POSITION_CHECK] steps, or whose orientation error is still above `give_up`
    settings[ORIENTATION_CHECK] steps after that (inf: never), is given up: the search has
    better uses for the time.
    """
    n = q.shape[0]
    max_iter, max_step = int(settings[MAX_ITERATIONS]), settings[MAX_STEP]
    band = settings[BAND] * tol[TOL_P]
    switch = max(band, settings[NEWTON_SWITCH])
    stall = settings[STALL]
    near_factor, near_slack = settings[NEAR_FACTOR], settings[NEAR_SLACK]
    inside_p, inside_o = settings[INSIDE] * tol[TOL_P], settings[INSIDE] * tol[TOL_O]
    start = q.copy()
    fz, fo = np.empty((n, 3)), np.empty((n, 3))
    J, J_try = np.empty((6, n)), np.empty((6, n))
    c, c_try = np.empty(12), np.empty(12)
    e, e_try = np.zeros(6), np.zeros(6)
    nu = np.zeros(3)
    work = _workspace(n)
    free = np.empty(n, dtype=np.bool_)
    dq, q_try = np.empty(n), np.empty(n)
    pos, ori = _evaluate(q, model, goal, fz, fo, J, c, e)
    evaluations, it = 1, 0
    merit = merit_try = 0.0
    mu, radius, rho = settings[DAMPING], max_step, RHO
    bound = np.inf
    if pos <= inside_p and ori <= inside_o:
        bound = near_slack
    inside_at = -1
    position_check, orientation_check = settings[POSITION_CHECK], settings[ORIENTATION_CHECK]
    while it < max_iter:
        if pos <= tol[AIM_P] and ori <= tol[AIM_O]:
            return it, evaluations, pos, ori
        along = pos <= switch
        if along and inside_at < 0:
            inside_at = it
        if (not along and it >= position_check) or (
                along and it - inside_at >= orientation_check and ori > give_up):
            return it, evaluations, pos, ori
        it += 1
        if along:
            _newton_step(q, J, c, e, goal, mu, nu, rho, model, work, free, dq)
            if pos <= band and _largest(dq) <= STEP_DONE:
                break  # converged: what is left of the orientation error is second order in it
        else:
            _position_step(q, J, e, mu, model, work, free, dq)
        step = _move(q, dq, radius, model, q_try)
        pos_try, ori_try = _evaluate(q_try, model, goal, fz, fo, J_try, c_try, e_try)
        evaluations += 1
        if along:
            # A step along the position's constraint leaves it at third order and by the trust
            # radius' cut: minimum-norm corrections back onto it before the step is judged
            # (SQP's second-order correction).
            for _ in range(CORRECTIONS):
                if pos_try <= max(pos, tol[AIM_P]):
                    break
                _position_step(q_try, J_try, e_try, MIN_DAMPING, model, work, free, dq)
                _move(q_try, dq, max_step, model, q_try)
                pos_try, ori_try = _evaluate(q_try, model, goal, fz, fo, J_try, c_try, e_try)
                evaluations += 1
            # An exact penalty merit (kappa above the multipliers): judged on the orientation
            # alone, the iterate trades position for orientation and sticks to the edge of
            # what it may give up.
            kappa = max(KAPPA, 2.0 * math.sqrt(nu[0] * nu[0] + nu[1] * nu[1] + nu[2] * nu[2]))
            merit = 0.5 * ori * ori + kappa * pos
            merit_try = 0.5 * ori_try * ori_try + kappa * pos_try
            better = pos_try <= switch and merit_try < merit
        else:
            better = pos_try < pos
        if better and bound < np.inf and _change(q_try, start) > bound:
            break
        if better:
            converged = pos_try <= band and merit - merit_try <= stall * merit
            q[:] = q_try
            J, J_try, c, c_try, e, e_try = J_try, J, c_try, c, e_try, e
            pos, ori = pos_try, ori_try
            mu = max(mu / 3.0, MIN_DAMPING)
            radius = min(2.0 * radius, max_step)
            if bound == np.inf and pos <= inside_p and ori <= inside_o:
                change = _change(q, start)
                bound = max(near_factor * change, change + near_slack)
            if converged:
                break
        else:
            if step <= STALL_STEP or mu >= MAX_DAMPING:
                break
            mu = min(4.0 * mu, MAX_DAMPING)
            radius = 0.5 * step
    for _ in range(POSITION_FINISH):
        if pos <= tol[AIM_P]:
            break
        _position_step(q, J, e, MIN_DAMPING, model, work, free, dq)
        _move(q, dq, max_step, model, q_try)
        pos_try, ori_try = _evaluate(q_try, model, goal, fz, fo, J_try, c_try, e_try)
        evaluations += 1
        if pos_try >= pos:
            break
        q[:] = q_try
        J, J_try, c, c_try, e, e_try = J_try, J, c_try, c, e_try, e
        pos, ori = pos_try, ori_try
    return it, evaluations, pos, ori


@njit(**JIT)
def offer(q, pos, ori, tol, seed, agree, best_q, info, blocked):
    """Keep q if it beats the best answer so far: position within tolerance first, then the
    smallest orientation error, and among orientation errors within `agree` of each other (the
    same minimum found again) the smallest joint change from the seed (when it has joints).
    Counts in info[AGREED] how many answers found the best minimum. A `blocked` answer (inside
    the cell's stop distance) has missed the position, ranked by its position error."""
    missed = 0.0 if pos <= tol[TOL_P] and not blocked else 1.0
    error = ori if missed == 0.0 else pos
    change = _change(q, seed) if seed.shape[0] > 0 else 0.0
    if missed < info[MISSED]:
        take, same = True, False
    elif missed > info[MISSED]:
        take, same = False, False
    elif missed == 0.0 and abs(error - info[ERROR]) <= agree:
        take = change < info[CHANGE] if seed.shape[0] > 0 else error < info[ERROR]
        same = True
    else:
        take, same = error < info[ERROR], False
    if same:
        info[AGREED] += 1.0
    elif take:
        info[AGREED] = 1.0
    if take:
        best_q[:] = q
        info[MISSED], info[ERROR], info[CHANGE] = missed, error, change
        if missed == 0.0 and ori <= tol[AIM_O] and pos <= tol[AIM_P]:
            info[EXACT] = 1.0


@njit(**JIT)
def priority_round(model, goal, tol, state, centers, n, spread, k1, k2, pso1, pso2, params,
                   settings, seed, best_q, info, cell):
    """One PSO-1 -> PSO-2 -> constrained-solve round; returns True once the full pose is
    reached (both within their aims).

    The swarm has n particles, uniform inside the limits (spread < 0) or within +-spread of each
    joint's range around centers[0]. PSO-1 ranks (k1 iterations of eq. 15) on the position,
    PSO-2 (k2 iterations of eq. 18 around PSO-1's best half) on position and orientation; up to
    settings[CANDIDATES] of their best personal bests, taken in turn (PSO-2's first), are solved
    by constrained_solve and offered to the best answer (`offer`). With a cell (swarm_kernels'
    layout) both swarms carry its penalty and an answer inside its stop distance is blocked.
    """
    ranked1, ranked2, it1, it2, evaluations = ranked_swarms(
        model, goal, True, state, centers, n, spread, k1, k2, pso1, pso2,
        params[POSITION_SWITCH], params[PSO2_SPREAD], params[VMAX_FRACTION], True,
        int(settings[CANDIDATES]), cell)
    info[PSO1_IT] += it1
    info[PSO2_IT] += it2
    info[EVALUATIONS] += evaluations
    candidates = interleaved(ranked2, ranked1, int(settings[CANDIDATES]))
    ends, out = scratch(cell)
    for j in range(candidates.shape[0]):
        q = candidates[j]
        give_up = info[ERROR] + settings[GIVE_UP_MARGIN] if info[MISSED] == 0.0 else np.inf
        steps, spent, pos, ori = constrained_solve(q, model, goal, tol, settings, give_up)
        info[STEPS] += steps
        info[EVALUATIONS] += spent
        blocked = pos <= tol[TOL_P] and cell[0].shape[0] > 0 and penalty(q, model, cell, ends,
                                                                           out) > 0.0
        offer(q, pos, ori, tol, seed, settings[AGREE], best_q, info, blocked)
        if info[EXACT] > 0.0:
            return True
    return False
