"""One compiled dpso round: draw the swarm, run PSO-1 and PSO-2 on their schedule, rank the
personal bests, polish the candidates and keep the best answer, all without returning to Python
(measured: Python between these steps cost ~3x the arithmetic of a typical round).

`cell` (swarm_kernels' layout, NO_CELL for none): a cell the answers keep clear of. It is in
both swarms' fitness, so the ranked candidates are mostly clear ones, possibly on other IK
branches than the best plain fitness; a polished answer inside the stop distance counts as not
reached (it may still be the best effort, ranked by its pose error).
"""

from __future__ import annotations

import numpy as np
from numba import njit

from app.dh_kernels import JIT, evaluate
from app.ik.lm import AIM_O, AIM_P, ROTATION_VECTOR, TOL_O, TOL_P, damped_least_squares
from app.ik.swarm_kernels import around, penalty, random_joints, scratch, swarm_init, swarm_step

# info: the best answer so far and the work spent, carried from round to round.
NOT_REACHED, ERROR, EXACT, PSO1_IT, PSO2_IT, POLISH_IT, EVALUATIONS = range(7)
INFO_SIZE = 7
# params: the round's settings (DpsoSettings); coefficients: W, W_DAMP, C1, C2, RHO, SIGMA.
CANDIDATES, POLISH_ITERATIONS, POSITION_SWITCH, PSO2_SPREAD, VMAX_FRACTION, DAMPING, MAX_STEP, \
    CHECK_AT, GIVE_UP_ABOVE = range(9)
W, W_DAMP, C1, C2, RHO, SIGMA = range(6)


@njit(**JIT)
def _swarm(X, k, coefficients, switch, vmax_fraction, model, goal, orient, state, wanted, cell):
    """Run k iterations (fewer once the best position error is below `switch`); returns the
    personal bests ranked best first, their count of iterations and evaluations. In a cell
    with no iteration to run, only the first `wanted` ranks are exact (`_ranked_in_cell`)."""
    n = X.shape[0]
    if k == 0:  # a round that only ranks its particles: nothing of a swarm's state is needed
        if cell[0].shape[0] > 0:
            return _ranked_in_cell(X, coefficients, model, goal, orient, wanted, cell), 0, n
        return X[_plain_order(X, coefficients, model, goal, orient)[0]], 0, n
    V, P = np.zeros_like(X), np.empty_like(X)
    Pf, Perr = np.empty(n), np.empty((n, 2))
    best = swarm_init(X, P, Pf, Perr, model, goal, orient, coefficients[RHO], coefficients[SIGMA],
                      cell)
    w, it = coefficients[W], 0
    while it < k and Perr[best, 0] > switch:
        best = swarm_step(X, V, P, Pf, Perr, best, state, w, coefficients[C1], coefficients[C2],
                          coefficients[RHO], coefficients[SIGMA], vmax_fraction, model, goal, orient,
                          cell)
        w *= coefficients[W_DAMP]
        it += 1
    return P[np.argsort(Pf)], it, n * (1 + it)


@njit(**JIT)
def _plain_order(X, coefficients, model, goal, orient):
    """The order of X's rows by their fitness without the cell (best first), and the fitness:
    the same numbers, so the same order, as a swarm's personal bests before any iteration (a
    round that only ranks costs its FKs and a sort, ~30 % less than setting up a swarm)."""
    n = X.shape[0]
    rho, sigma = coefficients[RHO], coefficients[SIGMA]
    pos, ori = np.empty(n), np.empty(n)
    evaluate(X, model, goal, orient and sigma != 0.0, pos, ori)
    plain = rho * pos + sigma * ori
    return np.argsort(plain), plain


@njit(**JIT)
def _ranked_in_cell(X, coefficients, model, goal, orient, wanted, cell):
    """X's rows ranked by their fitness with the cell's penalty, exactly for the first `wanted`:
    the penalty costs ~20 FKs, and is never negative, so rows are taken in the order of the
    fitness alone and penalised until `wanted` of them are no worse than the next row's
    fitness alone; the rows never penalised follow in that order."""
    n, wanted = X.shape[0], max(wanted, 1)
    order, plain = _plain_order(X, coefficients, model, goal, orient)
    total = np.empty(n)
    ends, out = scratch(cell)
    m = 0
    while m < n and not (m >= wanted and np.sort(total[:m])[wanted - 1] <= plain[order[m]]):
        total[m] = plain[order[m]] + penalty(X[order[m]], model, cell, ends, out)
        m += 1
    ranked = np.empty_like(X)
    for i, r in enumerate(np.argsort(total[:m])):
        ranked[i] = X[order[r]]
    for i in range(m, n):
        ranked[i] = X[order[i]]
    return ranked


@njit(**JIT)
def _polish(q, model, goal, orient, tol, params, best_q, info, cell):
    """Polish q toward the aim; keep it if it beats the best; True when it reached the aim.
    An answer within tolerance but inside the cell's stop distance is refused: not reached."""
    it, pos, ori, converged = damped_least_squares(
        q, model, goal, orient, tol[AIM_P], tol[AIM_O], int(params[POLISH_ITERATIONS]),
        params[DAMPING], params[MAX_STEP], ROTATION_VECTOR, int(params[CHECK_AT]),
        params[GIVE_UP_ABOVE])
    info[POLISH_IT] += it
    info[EVALUATIONS] += it + 1
    within = pos <= tol[TOL_P] and ori <= tol[TOL_O]
    if within and cell[0].shape[0] > 0:
        ends, out = scratch(cell)
        if penalty(q, model, cell, ends, out) > 0.0:
            within = converged = False
    missed = 0.0 if within else 1.0
    error = pos + ori if orient else pos
    if missed < info[NOT_REACHED] or (missed == info[NOT_REACHED] and error < info[ERROR]):
        best_q[:] = q
        info[NOT_REACHED], info[ERROR] = missed, error
    if converged:
        info[EXACT] = 1.0
    return converged


@njit(**JIT)
def ranked_swarms(model, goal, orient, state, centers, n, spread, k1, k2, pso1, pso2, switch,
                  pso2_spread, vmax_fraction, with_pso2, wanted, cell):
    """A round's two swarms: PSO-1's n particles, uniform inside the limits (spread < 0) or
    drawn within +-spread of each joint's range around centers[0], k1 iterations (fewer once
    its best is within `switch`); with_pso2, PSO-2's n / 2 around PSO-1's best half within
    +-pso2_spread, k2 iterations; both with the cell's penalty in their fitness. Returns both
    swarms' personal bests ranked best first (PSO-2's empty without it; in a cell, a swarm with
    no iteration exactly for its first `wanted`), their iterations and the evaluations spent."""
    dof = model.shape[1]
    X = np.empty((n, dof))
    if spread < 0.0:
        random_joints(X, model, state)
    else:
        around(X, centers, spread, model, state)
    ranked1, it1, evaluations = _swarm(X, k1, pso1, switch, vmax_fraction, model, goal, orient,
                                       state, wanted, cell)
    ranked2, it2 = np.empty((0, dof)), 0
    if with_pso2:
        X2 = np.empty((max(2, n // 2), dof))
        around(X2, ranked1, pso2_spread, model, state)
        ranked2, it2, spent = _swarm(X2, k2, pso2, -1.0, vmax_fraction, model, goal, orient,
                                     state, wanted, cell)
        evaluations += spent
    return ranked1, ranked2, it1, it2, evaluations


@njit(**JIT)
def dpso_round(model, goal, orient, tol, state, centers, n, spread, k1, k2, pso1, pso2, params,
               best_q, info, cell):
    """One PSO-1 -> PSO-2 -> polish round; returns True once an answer reached the aim.

    The swarm has n particles, uniform inside the limits (spread < 0) or drawn within +-spread of each joint's
    range around centers[0] (the warm start's seed). PSO-2 (orientation targets, k2 > 0) starts
    around PSO-1's best half, within +-PSO2_SPREAD. Candidates are the best personal bests,
    taken in turn from each swarm, PSO-2's first.
    """
    ranked1, ranked2, it1, it2, evaluations = ranked_swarms(
        model, goal, orient, state, centers, n, spread, k1, k2, pso1, pso2,
        params[POSITION_SWITCH], params[PSO2_SPREAD], params[VMAX_FRACTION], orient and k2 > 0,
        int(params[CANDIDATES]), cell)
    info[PSO1_IT] += it1
    info[PSO2_IT] += it2
    info[EVALUATIONS] += evaluations
    candidates = interleaved(ranked2, ranked1, int(params[CANDIDATES]))
    for j in range(candidates.shape[0]):
        if _polish(candidates[j], model, goal, orient, tol, params, best_q, info, cell):
            return True
    return False


@njit(**JIT)
def interleaved(first, second, wanted):
    """Up to `wanted` rows taken in turn from two ranked swarms, `first`'s row before
    `second`'s at each rank (a fresh array: the candidates a round polishes, in order)."""
    out = np.empty((min(wanted, first.shape[0] + second.shape[0]), first.shape[1]))
    count, i = 0, 0
    while count < out.shape[0]:
        for ranked in (first, second):
            if count < out.shape[0] and i < ranked.shape[0]:
                out[count] = ranked[i]
                count += 1
        i += 1
    return out
