"""Compiled (numba) arithmetic of the output stage's step, around its Ruckig calls.

Why compiled: the stage runs every control step, and its own per-joint sums (the velocity to aim
at, whether a stop could reach a limit) cost ~10 us each in Python floats, against ~2 us for
Ruckig's own calculation; compiled, each is well under a microsecond plus the call. The
formulas, and why they hold, are in `motion.output`'s docstrings of the callers.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

from app.dh_kernels import JIT

# The stage's limits are one (LIMIT_ROWS, dof) array, `limits` (one argument to unbox per call,
# ~0.3 us each): the position limits the stops aim inside, max_velocity, the operating
# acceleration and jerk, and the model's own position limits (no joint may pass them).
LOWER, UPPER, VMAX, ACC, JERK, MODEL_LOWER, MODEL_UPPER = range(7)
LIMIT_ROWS = 7


@njit(**JIT)
def braking_speed(distance: float, acceleration: float, jerk: float) -> float:
    """The highest speed from which `output.braking` stops within `distance` (its inverse; 0
    for a distance <= 0)."""
    d = max(distance, 0.0)
    triangle = (d * d * jerk) ** (1.0 / 3.0)  # d = v sqrt(v / j)
    ratio = acceleration * acceleration / jerk
    if triangle <= ratio:
        return triangle
    # d = v^2 / (2 a) + v a / (2 j)  =>  v^2 + v a^2 / j - 2 a d = 0
    return 0.5 * (-ratio + math.sqrt(ratio * ratio + 8.0 * acceleration * d))


@njit(**JIT)
def _cap_up(q: np.ndarray, limits: np.ndarray, i: int) -> float:
    """The fastest motion of joint i up from q that can still stop before its upper limit."""
    return min(limits[VMAX, i],
               braking_speed(limits[UPPER, i] - q[i], limits[ACC, i], limits[JERK, i]))


@njit(**JIT)
def _cap_down(q: np.ndarray, limits: np.ndarray, i: int) -> float:
    """Likewise down, before its lower limit."""
    return min(limits[VMAX, i],
               braking_speed(q[i] - limits[LOWER, i], limits[ACC, i], limits[JERK, i]))


@njit(**JIT)
def velocity_bounds(q: np.ndarray, limits: np.ndarray, out: np.ndarray) -> None:
    """out[0], out[1]: the highest and lowest velocity of each joint at q from which it can
    still stop inside its position limits (OutputStage's caps)."""
    for i in range(q.shape[0]):
        out[0, i] = _cap_up(q, limits, i)
        out[1, i] = -_cap_down(q, limits, i)


@njit(**JIT)
def follow_targets(goal: np.ndarray, velocity: np.ndarray, speeding: np.ndarray,
                   q: np.ndarray, v0: np.ndarray, a0: np.ndarray, limits: np.ndarray, dt: float,
                   gain: float, out: np.ndarray) -> None:
    """out[0], out[1]: per joint, the velocity to aim at and the acceleration to arrive with
    towards a goal moving at `velocity` (OutputStage._follow_targets says why)."""
    for i in range(q.shape[0]):
        ai, ji = limits[ACC, i], limits[JERK, i]
        high, low = _cap_up(q, limits, i), _cap_down(q, limits, i)
        v = min(max(velocity[i], -min(low, _cap_down(goal, limits, i))),
                min(high, _cap_up(goal, limits, i)))
        aim = min(max(v + gain * (goal[i] - q[i] - v * dt), -low), high)
        jdt = ji * dt
        rise = math.sqrt(jdt * jdt + 2.0 * ji * max(high - aim, 0.0)) - jdt
        fall = math.sqrt(jdt * jdt + 2.0 * ji * max(aim + low, 0.0)) - jdt
        acc = min(max(speeding[i], -ai, -fall), ai, rise)
        start = a0[i]
        turn = float((acc > start) - (acc < start))
        change = aim - v0[i]
        if turn * change < (acc * acc - start * start) / (2.0 * ji):
            reached = math.copysign(math.sqrt(max(start * start + 2.0 * ji * turn * change, 0.0)),
                                    acc)
            acc = min(max(reached, min(start, acc)), max(start, acc))
        out[0, i] = aim
        out[1, i] = acc


@njit(**JIT)
def clipped(q: np.ndarray, limits: np.ndarray, out: np.ndarray) -> bool:
    """out: q within the position limits; False (out unfinished) where q is not finite."""
    for i in range(q.shape[0]):
        if not math.isfinite(q[i]):
            return False
        out[i] = min(max(q[i], limits[LOWER, i]), limits[UPPER, i])
    return True


@njit(**JIT)
def may_reach(q: np.ndarray, v: np.ndarray, acc: np.ndarray, duration: float,
              limits: np.ndarray, near: np.ndarray) -> bool:
    """near[i]: joint i could reach a model limit within `duration` (at |v| + a^2 / 2j, the
    fastest it moves along a stop: OutputStage._inside); whether any could."""
    any_near = False
    for i in range(q.shape[0]):
        reach = (abs(v[i]) + acc[i] * acc[i] / (2.0 * limits[JERK, i])) * duration
        near[i] = min(q[i] - limits[MODEL_LOWER, i], limits[MODEL_UPPER, i] - q[i]) < reach
        any_near = any_near or near[i]
    return any_near


@njit(**JIT)
def far(q: np.ndarray, v: np.ndarray, acc: np.ndarray, limits: np.ndarray) -> bool:
    """No controlled stop from (q, v, acc) can reach a position limit (OutputStage._far)."""
    n = q.shape[0]
    peaks = np.empty(n)
    longest = 0.0
    for i in range(n):
        a, j = limits[ACC, i], limits[JERK, i]
        peaks[i] = abs(v[i]) + acc[i] * acc[i] / (2.0 * j)
        longest = max(longest, abs(acc[i]) / j + peaks[i] / a + a / j)
    for i in range(n):  # noqa: SIM110 (numba compiles no generator for all())
        if not min(q[i] - limits[LOWER, i], limits[UPPER, i] - q[i]) > peaks[i] * longest:
            return False
    return True
