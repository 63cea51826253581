"""Compiled particle-swarm kernels and the random numbers they draw.

The generator is SplitMix64 on a one-element uint64 array owned by the solve: drawing inside the
kernels is what lets a whole round run as one compiled call, a fixed random_seed reproduces the
answer exactly, and threads solving in parallel share no generator state (numba's own np.random
is per thread, so a solve's answer would depend on which thread ran it).

A cell the answers keep clear of (app/ik/base.py's Keepout) enters the fitness as `cell`:
(capsules, obstacles, limits) in app/cell/kernels' layout, limits = STOP, WEIGHT, OFFSET. NO_CELL
has no capsules, and its penalty is 0 without any work: the plain solve's answers are unchanged.
"""

from __future__ import annotations

import numpy as np
from numba import njit

from app.cell.kernels import OBSTACLE_COLUMNS, OUT_SIZE, capsule_ends, closest_within
from app.dh_kernels import JIT, LOWER, UPPER, chain, evaluate, pose_error

GAMMA = np.uint64(0x9E3779B97F4A7C15)
MIX1 = np.uint64(0xBF58476D1CE4E5B9)
MIX2 = np.uint64(0x94D049BB133111EB)
S30, S27, S31, S11 = np.uint64(30), np.uint64(27), np.uint64(31), np.uint64(11)
TO_UNIT = 1.0 / 9007199254740992.0  # 2^-53
STOP, WEIGHT, OFFSET = range(3)
NO_CELL = (np.zeros((0, 3)), np.zeros((0, OBSTACLE_COLUMNS)), np.zeros(3))


@njit(**JIT)
def generator(seed):
    """A solve's generator state from its seed: random_seed's 64 bits, passed as the int64
    with the same bits (SolveOptions.random_state's uint64 state, without Python making it)."""
    state = np.empty(1, dtype=np.uint64)
    state[0] = np.uint64(seed)
    return state


@njit(**JIT)
def uniform(state):
    """The next SplitMix64 draw, uniform in [0, 1)."""
    z = state[0] + GAMMA
    state[0] = z
    z = (z ^ (z >> S30)) * MIX1
    z = (z ^ (z >> S27)) * MIX2
    z = z ^ (z >> S31)
    return (z >> S11) * TO_UNIT


@njit(**JIT)
def random_joints(X, model, state):
    """Every row of X uniform inside the joint limits."""
    for k in range(X.shape[0]):
        for j in range(X.shape[1]):
            lo = model[LOWER, j]
            X[k, j] = lo + (model[UPPER, j] - lo) * uniform(state)


@njit(**JIT)
def around(X, centers, spread, model, state):
    """Row 0 = centers[0]; row k within +-spread of each joint's range around centers[k % c]
    (clipped to the limits): a swarm drawn around a seed, or around another swarm's best."""
    for j in range(X.shape[1]):
        X[0, j] = centers[0, j]
    for k in range(1, X.shape[0]):
        center = centers[k % centers.shape[0]]
        for j in range(X.shape[1]):
            lo, hi = model[LOWER, j], model[UPPER, j]
            x = center[j] + spread * (hi - lo) * (2.0 * uniform(state) - 1.0)
            X[k, j] = min(max(x, lo), hi)


@njit(**JIT)
def penalty(q, model, cell, ends, out):
    """The fitness's clearance term: 0 while every checked pair is at least the stop distance
    apart, else OFFSET + WEIGHT * how far the closest pair is inside it. The offset ranks a
    particle in collision behind clear ones near the target, the slope leads the swarm out;
    `ends` and `out` are scratch (capsules x 6, OUT_SIZE)."""
    caps, obstacles, limits = cell
    if caps.shape[0] == 0:
        return 0.0
    capsule_ends(q, model, caps, ends)
    d = closest_within(ends, caps, obstacles, limits[STOP], out)
    return 0.0 if d >= limits[STOP] else limits[OFFSET] + limits[WEIGHT] * (limits[STOP] - d)


@njit(**JIT)
def scratch(cell):
    """The scratch arrays `penalty` needs."""
    return np.empty((cell[0].shape[0], 6)), np.empty(OUT_SIZE)


@njit(**JIT)
def swarm_init(X, P, Pf, Perr, model, goal, orient, rho, sigma, cell):
    """Personal bests = the particles, objective rho * pos + sigma * ori (+ the cell's
    penalty); returns the best index.

    An objective without orientation (sigma = 0, PSO-1's eq. 15) does not evaluate it (a third
    of an FK's cost): its Perr orientation column stays 0.
    """
    evaluate(X, model, goal, orient and sigma != 0.0, Perr[:, 0], Perr[:, 1])
    P[:, :] = X
    ends, out = scratch(cell)
    for k in range(X.shape[0]):
        Pf[k] = rho * Perr[k, 0] + sigma * Perr[k, 1] + penalty(X[k], model, cell, ends, out)
    return int(np.argmin(Pf))


@njit(**JIT)
def swarm_step(X, V, P, Pf, Perr, best, state, w, c1, c2, rho, sigma, vmax_fraction, model,
               goal, orient, cell):
    """One PSO iteration (eqs. 6-7, or 17 when c1 = 0) with Step 10's clip to the limits.

    Velocities are clamped to +-vmax_fraction of each joint's range (Section 2.1's v_max); a
    particle clipped at a limit stops there. Re-evaluates f = rho * pos + sigma * ori (+ the
    cell's penalty, computed only where f alone would beat the personal best: the penalty is
    never negative), keeps the personal bests (P, Pf and their (pos, ori) errors Perr) and
    returns the new best's index.
    """
    n, dof = X.shape
    g = P[best].copy()
    none = np.empty((0, 3))
    ends, out = scratch(cell)
    for k in range(n):
        for j in range(dof):
            lo, hi = model[LOWER, j], model[UPPER, j]
            vmax = vmax_fraction * (hi - lo)
            r1, r2 = uniform(state), uniform(state)
            v = w * V[k, j] + c1 * r1 * (P[k, j] - X[k, j]) + c2 * r2 * (g[j] - X[k, j])
            v = min(max(v, -vmax), vmax)
            x = X[k, j] + v
            if x < lo:
                x, v = lo, 0.0
            elif x > hi:
                x, v = hi, 0.0
            X[k, j] = x
            V[k, j] = v
        pos, ori = pose_error(chain(X[k], model, none, none), goal, orient and sigma != 0.0)
        f = rho * pos + sigma * ori
        if f < Pf[k]:
            f += penalty(X[k], model, cell, ends, out)
        if f < Pf[k]:
            Pf[k] = f
            Perr[k, 0], Perr[k, 1] = pos, ori
            P[k, :] = X[k, :]
    return int(np.argmin(Pf))
