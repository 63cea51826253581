"""The whole dpso solve as one compiled, nogil call: the warm start's local solve, the rounds
with their schedule, restarts and extra rounds, the deadline and the cancel flag, and the
answer settled (`dh_kernels.finish`). Python builds the arguments once and reads the answer:
measured before it, the Python between the kernels (one call per round, the local solve, the
finish) was about half of a cold solve and most of a warm one, and it held the GIL, so threads
solving in parallel waited on each other.

The rounds run exactly as app/ik/dpso.py describes (and as they did from Python): the same
seed draws the same numbers in the same order, so a fixed random_seed gives the same answer.
"""

from __future__ import annotations

import numpy as np
from numba import njit

from app.cell.kernels import OBSTACLE_COLUMNS
from app.dh_kernels import JIT, LIMIT_SLACK, LOWER, UPPER, finish, first_bad_joint, singularity
from app.ik import dpso_kernels as dk
from app.ik.clock import monotonic
from app.ik.lm import (
    INSIDE,
    NEAR_FACTOR,
    NEAR_SLACK,
    TOL_O,
    TOL_P,
    _change,
    local_least_squares,
    tolerances,
)
from app.ik.nearest import toward_seed
from app.ik.swarm_kernels import generator, penalty, scratch
from app.solve_bounds import MAX_POSITION

# info: dpso_kernels' round info, then what the solve adds.
# SECONDS: the solve's own time, filled by dpso_solve_many.
LOCAL_IT, ROUNDS, LOCAL, POSITION_ERROR, ORIENTATION_ERROR, SECONDS = range(dk.INFO_SIZE,
                                                                            dk.INFO_SIZE + 6)
INFO_SIZE = dk.INFO_SIZE + 6
# settings: one array (each argument costs the dispatcher time, with the GIL held): these
# scalars, then the sections at these offsets (DpsoSettings.packed builds it).
EXTRA_ROUNDS, SCHEDULE_ROUNDS, SPREADS, NEAR_SINGULAR, RANK_PARTICLES = range(5)
PSO1_AT = 5  # PSO-1's coefficients (dpso_kernels' W..SIGMA)
PSO2_AT = PSO1_AT + dk.SIGMA + 1
PARAMS_AT = PSO2_AT + dk.SIGMA + 1  # the round's params
LOCAL_AT = PARAMS_AT + dk.GIVE_UP_ABOVE + 1  # the local solve's (lm.local_least_squares')
SCHEDULE_AT = LOCAL_AT + INSIDE + 1  # rounds x (PSO-1 steps, PSO-2 steps), then the spreads
# dpso_plain_solve_many's rows: each solve's scalars, one array (one argument, made in one call).
ROW_TOL_P, ROW_TOL_O, ROW_BUDGET, ROW_ORIENT, ROW_SEEDED = range(5)


@njit(**JIT)
def _clear(q, model, cell):
    """True when q keeps the cell's stop distance (always, without a cell)."""
    if cell[0].shape[0] == 0:
        return True
    ends, out = scratch(cell)
    return penalty(q, model, cell, ends, out) == 0.0


@njit(**JIT)
def _local(q, seed, model, goal, orient, tol, local_params, near_singular, cell, info):
    """The warm start's local solve from the seed into q: True when its answer is within
    tolerance and clear of the cell; else it is the best so far in `info`. From a seed whose
    Jacobian's smallest singular value is below near_singular, an answer farther than
    NEAR_SLACK from it is then walked back toward it (`nearest.toward_seed`), and the walked
    one kept when it is clear and NEAR_FACTOR times nearer. Elsewhere the local solve's path
    is already about the shortest, and its exact answer is kept."""
    q[:] = seed
    it, evaluations, pos, ori = local_least_squares(q, model, goal, orient, tol, local_params)
    info[LOCAL_IT], info[dk.EVALUATIONS] = it, evaluations
    if not (pos <= tol[TOL_P] and ori <= tol[TOL_O] and _clear(q, model, cell)):
        info[dk.NOT_REACHED], info[dk.ERROR] = 1.0, pos + ori if orient else pos
        return False
    info[LOCAL] = 1.0
    change = _change(q, seed)
    if change > local_params[NEAR_SLACK] and singularity(seed, model)[1] < near_singular:
        near = q.copy()
        info[dk.EVALUATIONS] += toward_seed(near, seed, model, goal, orient, tol,
                                            local_params[INSIDE])
        if local_params[NEAR_FACTOR] * _change(near, seed) <= change and _clear(near, model, cell):
            q[:] = near
    return True


@njit(**JIT)
def settle(q, seed, model, goal, orient):
    """The answer as the caller gets it, in place: q if finite, else the seed, else the middle
    of every range; clipped and turned nearest the seed (`finish`). Returns its errors."""
    finite = True
    for j in range(q.shape[0]):
        finite = finite and np.isfinite(q[j])
    if not finite:
        for j in range(q.shape[0]):
            q[j] = seed[j] if seed.shape[0] > 0 else 0.5 * (model[LOWER, j] + model[UPPER, j])
    return finish(q, seed, model, goal, orient)


@njit(**JIT)
def dpso_solve(model, goal, orient, tol, state, seed, n, settings, caps, obstacles, limits, deadline,
               cancel, q, info):
    """Solve into q (info: INFO_SIZE zeros). seed: the warm start's joints, or empty for a cold
    solve; n: the swarm's particles (a cold solve's round without a cell in which neither
    swarm iterates draws at most RANK_PARTICLES); settings: the packed DpsoSettings; caps,
    obstacles, limits: the cell (swarm_kernels' NO_CELL for none). Round i runs the
    schedule's row min(i, last), around the seed within the i-th spread of each joint's range
    while a warm start has spreads left, else uniformly; the rounds stop at an exact answer,
    EXTRA_ROUNDS after the first one within tolerance (none for a warm start: the first
    answer near the seed), at `deadline` (CLOCK_MONOTONIC seconds, as time.perf_counter) or
    once cancel[0] is set, after at least one round."""
    cell = (caps, obstacles, limits)
    warm = seed.shape[0] > 0
    pso1 = settings[PSO1_AT:PSO2_AT]
    pso2 = settings[PSO2_AT:PARAMS_AT]
    params = settings[PARAMS_AT:LOCAL_AT]
    rounds = int(settings[SCHEDULE_ROUNDS])
    spreads = settings[SCHEDULE_AT + 2 * rounds:SCHEDULE_AT + 2 * rounds + int(settings[SPREADS])]
    q[:] = np.nan
    info[dk.NOT_REACHED], info[dk.ERROR] = 1.0, np.inf
    if warm and _local(q, seed, model, goal, orient, tol, settings[LOCAL_AT:SCHEDULE_AT],
                       settings[NEAR_SINGULAR], cell, info):
        info[POSITION_ERROR], info[ORIENTATION_ERROR] = settle(q, seed, model, goal, orient)
        return
    centers = seed.reshape(1, -1) if warm else np.zeros((1, 1))
    extra = 0 if warm else int(settings[EXTRA_ROUNDS])
    ranks_only = not warm and caps.shape[0] == 0  # where a ranking round draws RANK_PARTICLES
    first_reached, index = -1, 0
    while True:
        spread = spreads[index] if warm and index < spreads.shape[0] else -1.0
        row = SCHEDULE_AT + 2 * min(index, rounds - 1)
        k1, k2 = int(settings[row]), int(settings[row + 1])
        drawn = min(n, int(settings[RANK_PARTICLES])) if ranks_only and k1 == 0 and k2 == 0 \
            else n
        exact = dk.dpso_round(model, goal, orient, tol, state, centers, drawn, spread, k1, k2,
                              pso1, pso2, params, q, info, cell)
        if first_reached < 0 and info[dk.NOT_REACHED] == 0.0:
            first_reached = index
        if exact or (first_reached >= 0 and index - first_reached >= extra) \
                or monotonic() >= deadline or cancel[0] != 0:
            break
        index += 1
    info[ROUNDS] = index + 1
    info[POSITION_ERROR], info[ORIENTATION_ERROR] = settle(q, seed, model, goal, orient)


@njit(**JIT)
def _plain_goal(model, position, rotation, seed, goal):
    """The goal (4, 4 zeros) of a plain solve's target arrays, in place: False when they are
    not a solve the kernels take (a position not three coordinates within MAX_POSITION, a
    rotation not 3 x 3, a seed neither empty (cold) nor one finite joint inside its limits per
    joint)."""
    if not (position.shape[0] == 3 and rotation.shape[0] == 3 and rotation.shape[1] == 3
            and (seed.shape[0] == 0 or seed.shape[0] == model.shape[1])):
        return False
    for i in range(3):
        if not -MAX_POSITION <= position[i] <= MAX_POSITION:  # NaN too
            return False
    if first_bad_joint(seed, model, LIMIT_SLACK) >= 0:
        return False
    goal[:3, :3] = rotation
    goal[:3, 3] = position
    goal[3, 3] = 1.0
    return True


@njit(**JIT)
def _solve_plain(model, goal, orient, tol_p, tol_o, margin, random_seed, seed, n, settings,
                 deadline, cancel, q, info):
    """dpso_solve without a cell, with the tolerances and the generator state built here."""
    dpso_solve(model, goal, orient, tolerances(tol_p, tol_o, margin), generator(random_seed),
               seed, n, settings, np.zeros((0, 3)), np.zeros((0, OBSTACLE_COLUMNS)), np.zeros(3),
               deadline, cancel, q, info)


@njit(**JIT)
def dpso_plain_solve(model, position, rotation, orient, tol_p, tol_o, margin, random_seed, seed, n,
                     settings, deadline, cancel, out):
    """dpso_solve without a cell, from the target's own arrays (position (3,), rotation (3, 3),
    any when not orient), into out (dof + INFO_SIZE zeros: q, then info): teleop's every
    solve, with what Python would build for it built here (the goal, the tolerances with their
    polish margin, the generator state from random_seed's bits as an int64, the empty cell)
    and its arguments checked here. False, out untouched, when they are not a solve the
    kernels take (`_plain_goal`, or out of another size): the checked path names what is
    wrong. The caller's seed is never written."""
    dof, goal = model.shape[1], np.zeros((4, 4))
    if out.shape[0] != dof + INFO_SIZE or not _plain_goal(model, position, rotation, seed, goal):
        return False
    _solve_plain(model, goal, orient, tol_p, tol_o, margin, random_seed, seed.copy(), n, settings,
                 deadline, cancel, out[:dof], out[dof:])
    return True


@njit(**JIT)
def dpso_plain_solve_many(model, positions, rotations, rows, margin, random_seeds, seeds, n,
                          settings, cancel, out, solved):
    """dpso_plain_solve of every row i into out[i] (dof + INFO_SIZE zeros), with rows[i] its
    scalars (ROW_*: the tolerances, the time budget, whether it has an orientation and a seed,
    1.0 or 0.0), the seed seeds[i] if it has one and a deadline its budget after its own
    start; out[i]'s SECONDS is its time and solved[i] says whether it was a solve the kernels
    take (`_plain_goal`; else out[i] is untouched). One call for a chunk of a batch, with
    nothing built per target in Python but its rows."""
    dof, none = model.shape[1], np.empty(0)
    for i in range(positions.shape[0]):
        start = monotonic()
        seed = seeds[i] if rows[i, ROW_SEEDED] != 0.0 else none
        goal = np.zeros((4, 4))
        solved[i] = _plain_goal(model, positions[i], rotations[i], seed, goal)
        if solved[i]:
            _solve_plain(model, goal, rows[i, ROW_ORIENT] != 0.0, rows[i, ROW_TOL_P],
                         rows[i, ROW_TOL_O], margin, random_seeds[i], seed, n, settings,
                         start + rows[i, ROW_BUDGET], cancel, out[i, :dof], out[i, dof:])
            out[i, dof + SECONDS] = monotonic() - start


@njit(**JIT)
def dpso_solve_many(model, goals, orients, tols, states, seeds, seeded, budgets, n, settings, caps,
                    obstacles, limits, cancel, Q, infos):
    """dpso_solve of every row i into Q[i] and infos[i] (zeros): goals[i], orients[i], tols[i],
    the generator state states[i], the seed seeds[i] if seeded[i], a deadline budgets[i] s
    after its own start; infos[i, SECONDS] is its time. One call for a chunk of a batch: the
    thread holds the GIL once per chunk, not once per target."""
    none = np.empty(0)
    for i in range(goals.shape[0]):
        start = monotonic()
        dpso_solve(model, goals[i], orients[i], tols[i], states[i:i + 1],
                   seeds[i] if seeded[i] else none, n, settings, caps, obstacles, limits,
                   start + budgets[i], cancel, Q[i], infos[i])
        infos[i, SECONDS] = monotonic() - start
