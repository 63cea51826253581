"""The whole position-priority solve as one compiled, nogil call (app/ik/priority.py says what
it does and why): the warm start's local solves, the pose rounds and the priority rounds with
their stopping rules, the deadline and the cancel flag. Python builds the arguments once and
reads the settled answer; the rounds run exactly as they did from Python, so a fixed random_seed gives
the same answer.
"""

from __future__ import annotations

import numpy as np
from numba import njit

from app.dh_kernels import JIT, errors
from app.ik import dpso_kernels as dk
from app.ik import priority_kernels as pk
from app.ik.clock import monotonic
from app.ik.dpso_solve_kernel import _clear, settle
from app.ik.lm import INSIDE, TOL_O, TOL_P, local_least_squares

# report: what the solve hands back (the joints are in q).
PSO1_IT, PSO2_IT, POLISH_IT, LOCAL_IT, ROUNDS, EVALUATIONS, LOCAL, POSITION_ERROR, \
    ORIENTATION_ERROR = range(9)
REPORT_SIZE = 9
# settings: one array (PrioritySettings.packed builds it): these scalars, then the sections.
LOCAL_POSE_ITERATIONS, POSE_FIRST, EXTRA_ROUNDS, NEAR_MISS, NEAR_MISS_ROUNDS, MAX_ROUNDS, \
    MIN_ROUNDS, AGREEMENT, POSE_ROUNDS, ROUNDS_IN_SCHEDULE, SPREADS = range(11)
PSO1_AT = 11  # PSO-1's coefficients (dpso_kernels' W..SIGMA), then PSO-2's
PSO2_AT = PSO1_AT + dk.SIGMA + 1
PARAMS_AT = PSO2_AT + dk.SIGMA + 1  # priority_round's params
SEARCH_AT = PARAMS_AT + pk.VMAX_FRACTION + 1  # constrained_solve's, for the swarm's candidates
LOCAL_AT = SEARCH_AT + pk.NEWTON_SWITCH + 1  # constrained_solve's, for the warm start
LOCAL_POSE_AT = LOCAL_AT + pk.NEWTON_SWITCH + 1  # lm.local_least_squares', the brief pose solve
POSE_PARAMS_AT = LOCAL_POSE_AT + INSIDE + 1  # the pose round's (dpso's params)
SCHEDULE_AT = POSE_PARAMS_AT + dk.GIVE_UP_ABOVE + 1  # the pose rounds' schedule (rounds x 2),
# then the priority rounds' (rounds x 2), then the warm spreads


@njit(**JIT)
def _report(report, pso1, pso2, polish, local, rounds, evaluations, is_local, q, seed, model,
            goal):
    """The work spent, and q settled (`settle`) with its errors."""
    report[PSO1_IT], report[PSO2_IT], report[POLISH_IT] = pso1, pso2, polish
    report[LOCAL_IT], report[ROUNDS], report[EVALUATIONS] = local, rounds, evaluations
    report[LOCAL] = 1.0 if is_local else 0.0
    report[POSITION_ERROR], report[ORIENTATION_ERROR] = settle(q, seed, model, goal, True)


@njit(**JIT)
def priority_solve(model, goal, tol, state, seed, n, settings, caps, obstacles, limits, deadline,
                   cancel, q, report):
    """Position priority for a target with an orientation, into q (settled: `settle`) and
    report (REPORT_SIZE). seed: the warm start's joints,
    or empty; the deadline in CLOCK_MONOTONIC seconds (time.perf_counter's), or cancel[0]."""
    cell = (caps, obstacles, limits)
    warm = seed.shape[0] > 0
    dof = model.shape[1]
    agree = settings[SEARCH_AT + pk.AGREE]
    best_q = np.full(dof, np.nan)
    info = np.zeros(pk.INFO_SIZE)
    info[pk.MISSED], info[pk.ERROR], info[pk.CHANGE] = 1.0, np.inf, np.inf
    local = 0
    if warm:
        q[:] = seed
        it, evaluations = 0, 0
        if settings[LOCAL_POSE_ITERATIONS] > 0:
            # The pose's own local solve first, briefly: where the pose is reached next to the
            # seed the answer is exactly priority "pose"'s.
            it, evaluations, pos, ori = local_least_squares(
                q, model, goal, True, tol, settings[LOCAL_POSE_AT:POSE_PARAMS_AT])
            if pos <= tol[TOL_P] and ori <= tol[TOL_O] and _clear(q, model, cell):
                _report(report, 0, 0, 0, it, 0, evaluations, True, q, seed, model, goal)
                return
            q[:] = seed
        it_c, ev_c, pos, ori = pk.constrained_solve(q, model, goal, tol,
                                                    settings[LOCAL_AT:LOCAL_POSE_AT], np.inf)
        it, evaluations = it + it_c, evaluations + ev_c
        clear = _clear(q, model, cell)
        if pos <= tol[TOL_P] and clear:
            _report(report, 0, 0, 0, it, 0, evaluations, True, q, seed, model, goal)
            return
        local = it
        info[pk.EVALUATIONS] = evaluations
        pk.offer(q, pos, ori, tol, seed, agree, best_q, info, not clear)
    pso1, pso2 = settings[PSO1_AT:PSO2_AT], settings[PSO2_AT:PARAMS_AT]
    pose_rounds, rounds_in_schedule = int(settings[POSE_ROUNDS]), int(settings[ROUNDS_IN_SCHEDULE])
    priority_at = SCHEDULE_AT + 2 * pose_rounds
    spreads_at = priority_at + 2 * rounds_in_schedule
    centers = seed.reshape(1, -1) if warm else np.zeros((1, 1))
    pose_q, pose_info = np.empty(dof), np.zeros(dk.INFO_SIZE)
    pose_info[dk.NOT_REACHED], pose_info[dk.ERROR] = 1.0, np.inf
    reached_at, index = -1, 0
    while True:
        if not warm and settings[POSE_FIRST] > 0.0:
            row = SCHEDULE_AT + 2 * min(index, pose_rounds - 1)
            if dk.dpso_round(model, goal, True, tol, state, np.zeros((1, 1)), n, -1.0,
                             int(settings[row]), int(settings[row + 1]), pso1, pso2,
                             settings[POSE_PARAMS_AT:SCHEDULE_AT], pose_q, pose_info, cell):
                q[:] = pose_q  # most reachable poses: answered as priority "pose" answers them
                _report(report, pose_info[dk.PSO1_IT], pose_info[dk.PSO2_IT],
                        pose_info[dk.POLISH_IT] + info[pk.STEPS], 0, index + 1,
                        pose_info[dk.EVALUATIONS] + info[pk.EVALUATIONS], False, q, seed, model,
                        goal)
                return
            if pose_info[dk.NOT_REACHED] == 0.0:  # within tolerance, not exact
                pos, ori = errors(pose_q, model, goal, True)
                pk.offer(pose_q.copy(), pos, ori, tol, np.empty(0), agree, best_q, info, False)
        spread = -1.0
        if warm and index < int(settings[SPREADS]):
            spread = settings[spreads_at + index]
        row = priority_at + 2 * min(index, rounds_in_schedule - 1)
        exact = pk.priority_round(model, goal, tol, state, centers, n, spread, int(settings[row]),
                                  int(settings[row + 1]), pso1, pso2,
                                  settings[PARAMS_AT:SEARCH_AT], settings[SEARCH_AT:LOCAL_AT],
                                  seed, best_q, info, cell)
        rounds = index + 1
        if exact or monotonic() >= deadline or cancel[0] != 0:
            break
        if info[pk.MISSED] == 0.0:
            if warm:
                break
            ori = info[pk.ERROR]
            if ori <= tol[TOL_O]:
                # Within tolerance but not exact: a few more rounds look for an exact answer.
                if reached_at < 0:
                    reached_at = rounds
                if rounds - reached_at >= settings[EXTRA_ROUNDS]:
                    break
            elif ori <= settings[NEAR_MISS] * tol[TOL_O]:
                if rounds >= settings[NEAR_MISS_ROUNDS]:  # a full-pose answer may still exist
                    break
            elif rounds >= settings[MAX_ROUNDS] or (rounds >= settings[MIN_ROUNDS]
                                                    and info[pk.AGREED] >= settings[AGREEMENT]):
                break
        index += 1
    q[:] = best_q
    _report(report, info[pk.PSO1_IT], info[pk.PSO2_IT], info[pk.STEPS], local, index + 1,
            info[pk.EVALUATIONS], False, q, seed, model, goal)
