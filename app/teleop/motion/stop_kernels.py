"""Compiled (numba) stops of the output stage: the plan of a stop from a commanded state, where it
comes to rest, whether it stays inside the position limits, and its state at any time.

Why compiled, and why not Ruckig: every state carries where a controlled stop begun now would
end (the ghost, `stop_joints`), so a stop is planned every control step, between IK solves that
leave the caches cold; there each Ruckig call cost 15-20 us (measured inside the session). The
stops are a small family, planned here in closed form:
- each joint on its own (an e-stop; a controlled stop that synchronised would pass a limit):
  its time-optimal change to rest (`output_kernels.change_phases`, checked against Ruckig);
- phase-synchronised, where the joints' velocities and accelerations are in proportion (one
  joint moving alone, a move along a joint line): one time-optimal stop along that line, at the
  limits of the joint it binds first, so the arm stops on the line it moves along. As Ruckig
  does, only where that stop is no longer than the time-synchronised one, so a synchronised
  stop never lasts longer than its slowest joint's own;
- else time-synchronised: every joint at rest at the moment the slowest one can be. A faster
  joint stretches its stop to that duration with a lower peak deceleration (`_stretched`).
A synchronised stop that would carry a joint past a limit gives way to each joint's own.
A plan is a (dof, PLAN_COLS) array: each joint's start, four (length, jerk) phases, and end.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

from app.dh_kernels import JIT
from app.teleop.motion.output_kernels import (
    ACC,
    JERK,
    MODEL_LOWER,
    MODEL_UPPER,
    VMAX,
    along,
    brake,
    change_phases,
    jerk_phase,
    rising,
)

# a plan's columns per joint: its start, four (length, jerk) phases from it, and where it ends
P0, V0, A0, PHASES, END = 0, 1, 2, 3, 11
PLAN_COLS = 12
# relative: velocities and accelerations this close to one line are phase-synchronised
COLLINEAR = 1e-9
# relative: a stop along the line lasting no longer than this over the slowest joint's own
SAME_DURATION = 1e-9


@njit(**JIT)
def _stretched(v0: float, a0: float, amax: float, jmax: float, duration: float
               ) -> tuple[float, float, float, float, float, float, float, float]:
    """One joint's change from (v0, a0) to rest lasting `duration` (at least its time-optimal
    stop's): the acceleration brought within amax (the brake), then, in the image where the
    change rises (UP, as `change_phases` picks it), a ramp to a peak p, a hold at p and a ramp to
    zero, all at the jerk limit j. Its speed gained, (2 p^2 - a0^2) / 2j + p h = c, and its
    length, (2 p - a0) / j + h = T, give p^2 - p (j T + a0) + j c + a0^2 / 2 = 0: the smaller
    root (the other leaves no hold), which falls as T grows. Where it would fall below a0 > 0,
    the acceleration instead ramps down to p, holds and ramps to zero: a0^2 / 2j + p h = c
    with h = T - a0 / j. Either way p is at most the time-optimal peak, so within amax."""
    braking, brake_jerk, v0, a0 = brake(v0, a0, amax, jmax)
    left = max(duration - braking, 0.0)
    change = -v0
    sign = rising(change, a0, 0.0, jmax)
    a0m, cm = sign * a0, sign * change
    b = jmax * left + a0m
    c = max(jmax * cm + 0.5 * a0m * a0m, 0.0)
    denominator = b + math.sqrt(max(b * b - 4.0 * c, 0.0))
    peak = min(2.0 * c / denominator if denominator > 0.0 else 0.0, amax)
    if peak >= a0m:
        # the hold from the speed equation, so that the joint ends at rest exactly
        hold = max((cm - (2.0 * peak * peak - a0m * a0m) / (2.0 * jmax)) / peak, 0.0) \
            if peak > 0.0 else 0.0
        return (braking, brake_jerk, (peak - a0m) / jmax, sign * jmax, hold, 0.0, peak / jmax,
                -sign * jmax)
    hold = max(left - a0m / jmax, 0.0)
    peak = max((cm - 0.5 * a0m * a0m / jmax) / hold, 0.0) if hold > 0.0 else 0.0
    return (braking, brake_jerk, (a0m - peak) / jmax, -sign * jmax, hold, 0.0, peak / jmax,
            -sign * jmax)


@njit(**JIT)
def _store(plan: np.ndarray, i: int, q: float, v: float, a: float,
           phases: tuple[float, float, float, float, float, float, float, float]) -> float:
    """Joint i's row of the plan; returns the length of its phases."""
    plan[i, P0], plan[i, V0], plan[i, A0] = q, v, a
    length = 0.0
    for k in range(8):
        plan[i, PHASES + k] = phases[k]
        if k % 2 == 0:
            length += phases[k]
    plan[i, END] = along(q, v, a, phases, length)[0]
    return length


@njit(**JIT)
def _own(q: np.ndarray, v: np.ndarray, a: np.ndarray, limits: np.ndarray, plan: np.ndarray
         ) -> float:
    """Each joint's time-optimal stop on its own; returns the plan's duration."""
    duration = 0.0
    for i in range(q.shape[0]):
        phases = change_phases(v[i], a[i], 0.0, 0.0, limits[ACC, i], limits[JERK, i])
        duration = max(duration, _store(plan, i, q[i], v[i], a[i], phases))
    return duration


@njit(**JIT)
def _line(v: np.ndarray, a: np.ndarray, d: np.ndarray) -> int:
    """The lead joint, the one with the largest velocity (or, every velocity zero, the largest
    acceleration), with d[i] each joint's share of its motion, where every joint's velocity
    and acceleration are d[i] times the lead's (within COLLINEAR); -1 where they are not, or
    nothing moves."""
    n = v.shape[0]
    x = v if np.any(v != 0.0) else a
    lead = int(np.argmax(np.abs(x)))
    if x[lead] == 0.0:
        return -1
    size_v, size_a = np.max(np.abs(v)), np.max(np.abs(a))
    for i in range(n):
        d[i] = x[i] / x[lead]
        if abs(v[i] - d[i] * v[lead]) > COLLINEAR * size_v or \
                abs(a[i] - d[i] * a[lead]) > COLLINEAR * size_a:
            return -1
    return lead


@njit(**JIT)
def _phase_synchronised(q: np.ndarray, v: np.ndarray, a: np.ndarray, limits: np.ndarray,
                        plan: np.ndarray) -> float:
    """One time-optimal stop of the lead joint (`_line`), every joint following it in its share
    d[i], at the limits of the joint that binds first (|d[i]| times the lead's acceleration and
    jerk within joint i's); returns its duration, or -1 where the joints do not move along one
    line."""
    n = q.shape[0]
    d = np.empty(n)
    lead = _line(v, a, d)
    if lead < 0:
        return -1.0
    amax, jmax = math.inf, math.inf
    for i in range(n):
        if d[i] != 0.0:
            amax = min(amax, limits[ACC, i] / abs(d[i]))
            jmax = min(jmax, limits[JERK, i] / abs(d[i]))
    # the lead at most this fast along its stop (what it gains while its acceleration is
    # brought to zero at jmax)
    peak = abs(v[lead]) + 0.5 * a[lead] * a[lead] / jmax
    for i in range(n):  # a joint following at less than its own jerk gains more speed
        if abs(d[i]) * peak > limits[VMAX, i]:
            return -1.0
    line = change_phases(v[lead], a[lead], 0.0, 0.0, amax, jmax)
    duration = 0.0
    for i in range(n):
        phases = (line[0], d[i] * line[1], line[2], d[i] * line[3], line[4], 0.0, line[6],
                  d[i] * line[7])
        duration = max(duration, _store(plan, i, q[i], v[i], a[i], phases))
    return duration


@njit(**JIT)
def _time_synchronised(q: np.ndarray, v: np.ndarray, a: np.ndarray, limits: np.ndarray,
                       duration: float, plan: np.ndarray) -> None:
    """Every joint at rest after `duration`, the slowest one's time-optimal stop
    (`_stretched`)."""
    for i in range(q.shape[0]):
        phases = _stretched(v[i], a[i], limits[ACC, i], limits[JERK, i], duration)
        _store(plan, i, q[i], v[i], a[i], phases)


@njit(**JIT)
def _turns(v0: float, a0: float, jerk: float, length: float, out: np.ndarray) -> int:
    """The times in (0, length) where v0 + a0 s + jerk s^2 / 2 = 0 (where the position turns),
    into out; how many."""
    found = 0
    if jerk == 0.0:
        if a0 != 0.0 and 0.0 < -v0 / a0 < length:
            out[0], found = -v0 / a0, 1
        return found
    disc = a0 * a0 - 2.0 * jerk * v0
    if disc < 0.0:
        return 0
    root = math.sqrt(disc)
    for s in ((-a0 + root) / jerk, (-a0 - root) / jerk):
        if 0.0 < s < length:
            out[found] = s
            found += 1
    return found


@njit(**JIT)
def within(plan: np.ndarray, limits: np.ndarray) -> bool:
    """Every joint stays inside its model limits along the plan: checked where it starts,
    where each phase starts and where the position turns inside a phase, exactly."""
    turns = np.empty(2)
    for i in range(plan.shape[0]):
        low, high = limits[MODEL_LOWER, i], limits[MODEL_UPPER, i]
        p, v, a = plan[i, P0], plan[i, V0], plan[i, A0]
        if not low <= plan[i, END] <= high:
            return False
        for k in range(4):
            length, jerk = plan[i, PHASES + 2 * k], plan[i, PHASES + 2 * k + 1]
            if length <= 0.0:
                continue
            if not low <= p <= high:
                return False
            for r in range(_turns(v, a, jerk, length, turns)):
                if not low <= jerk_phase(p, v, a, jerk, turns[r])[0] <= high:
                    return False
            p, v, a = jerk_phase(p, v, a, jerk, length)
    return True


@njit(**JIT)
def stop_plan(q: np.ndarray, v: np.ndarray, a: np.ndarray, limits: np.ndarray,
              synchronised: bool, plan: np.ndarray) -> tuple[float, bool]:
    """The stop from (q, v, a) at `limits`' acceleration and jerk, into `plan`: synchronised
    (phase where the joints move along one line, else time) where that stays inside the
    limits, else (or not `synchronised`) each joint on its own. Returns its duration and
    whether it stays inside the limits."""
    duration = _own(q, v, a, limits, plan)
    if not synchronised:
        return duration, within(plan, limits)
    synced = _phase_synchronised(q, v, a, limits, plan)
    if not 0.0 <= synced <= duration * (1.0 + SAME_DURATION):
        _time_synchronised(q, v, a, limits, duration, plan)
        synced = duration
    if within(plan, limits):
        return synced, True
    duration = _own(q, v, a, limits, plan)
    return duration, within(plan, limits)


@njit(**JIT)
def plan_state(plan: np.ndarray, t: float, out: np.ndarray) -> None:
    """out[0], out[1], out[2]: the positions, velocities and accelerations t into the plan."""
    for i in range(plan.shape[0]):
        phases = (plan[i, PHASES], plan[i, PHASES + 1], plan[i, PHASES + 2],
                  plan[i, PHASES + 3], plan[i, PHASES + 4], plan[i, PHASES + 5],
                  plan[i, PHASES + 6], plan[i, PHASES + 7])
        out[0, i], out[1, i], out[2, i] = along(plan[i, P0], plan[i, V0], plan[i, A0], phases,
                                                t)
