"""Compiled (numba) arithmetic of the output stage's step: each joint's time-optimal velocity
change, the velocity and acceleration a moving goal is followed at (`step_kernel` composes the
step from them), and the sums around the stage's Ruckig calls.

Why compiled: the stage runs every control step, between IK solves that leave the caches cold;
there every Python call and every Ruckig call into the stage cost 5-20 us (measured inside the
session), against well under a microsecond for the sums themselves. A moving goal is therefore
tracked in one compiled call: its own time-optimal jerk-limited velocity change per joint, the
profile Ruckig's velocity interface computes without synchronisation (tests check the two agree
to rounding). The formulas, and why they hold, are in `motion.output`'s docstrings of the
callers.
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
    towards a goal moving at `velocity` (OutputStage._follow says why)."""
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


_ROUNDING = 1e-12  # relative: velocity_change's peak equation, rounded, at its boundary


@njit(**JIT)
def jerk_phase(p: float, v: float, a: float, jerk: float, t: float
               ) -> tuple[float, float, float]:
    """The state t after (p, v, a) at constant jerk."""
    return (p + v * t + a * t * t / 2.0 + jerk * t * t * t / 6.0, v + a * t + jerk * t * t / 2.0,
            a + jerk * t)


@njit(**JIT)
def brake(v0: float, a0: float, amax: float, jmax: float) -> tuple[float, float, float, float]:
    """Ruckig's brake: an acceleration beyond amax first brought to it at the jerk limit. Its
    length and jerk (0, 0 where |a0| <= amax), and the velocity and acceleration after it."""
    if abs(a0) <= amax:
        return 0.0, 0.0, v0, a0
    length, jerk = (abs(a0) - amax) / jmax, -math.copysign(jmax, a0)
    _, v, a = jerk_phase(0.0, v0, a0, jerk, length)
    return length, jerk, v, a


@njit(**JIT)
def rising(change: float, a0: float, af: float, jmax: float) -> float:
    """+1 where a change of speed `change` from acceleration a0 to af needs the acceleration
    to rise to a peak (UP: more than the direct ramp from a0 to af gives), else -1 (DOWN)."""
    return 1.0 if change >= 0.5 * (a0 + af) * abs(af - a0) / jmax else -1.0


@njit(**JIT)
def change_phases(v0: float, a0: float, vf: float, af: float, amax: float, jmax: float
                  ) -> tuple[float, float, float, float, float, float, float, float]:
    """One joint's time-optimal change from (v0, a0) to velocity vf and acceleration af with
    |a| <= amax and |jerk| <= jmax, as four constant-jerk phases (length, jerk): the brake,
    then the rise, hold and fall of the acceleration. An acceleration beyond amax is first
    brought to it at the jerk limit (Ruckig's brake). The change is one of two mirror images:
    UP, the acceleration rising to a peak ap >= a0, af (held there at amax if the peak would
    pass it) and falling to af, or DOWN, its mirror; UP when the speed asked is above what the
    direct ramp from a0 to af gives. Along UP the ramps gain (2 ap^2 - a0^2 - af^2) / 2j of
    speed, so the peak is +-sqrt of that equation's solution: the smaller one that is still
    >= a0 and af (the shorter change)."""
    braking, brake_jerk, v0, a0 = brake(v0, a0, amax, jmax)
    change = vf - v0
    sign = rising(change, a0, af, jmax)
    a0m, afm, changem = sign * a0, sign * af, sign * change  # the UP image
    squared = 0.5 * (2.0 * jmax * changem + a0m * a0m + afm * afm)
    root = math.sqrt(max(squared, 0.0))
    # -root is the peak where it is >= a0 and af, that is where squared <= lowest^2 (lowest <=
    # 0). At equality the change is the direct ramp (the peak at a0 or af), which a speed asked
    # of it exactly needs, and which follow_targets often asks: the comparison allows for the
    # rounding of `squared`, which must not send it the long way round (+root). The change
    # vf - v0 is rounded at the scale of the speeds themselves, not of their difference.
    lowest = max(a0m, afm)
    slack = _ROUNDING * (a0m * a0m + afm * afm
                         + 2.0 * jmax * (abs(changem) + abs(v0) + abs(vf)))
    short = lowest <= 0.0 and squared <= lowest * lowest + slack
    peak = max(-root if short else root, lowest)
    hold = 0.0
    if peak > amax:
        peak = amax
        hold = max((changem - (2.0 * amax * amax - a0m * a0m - afm * afm) / (2.0 * jmax))
                   / amax, 0.0)
    return (braking, brake_jerk, max(peak - a0m, 0.0) / jmax, sign * jmax, hold, 0.0,
            max(peak - afm, 0.0) / jmax, -sign * jmax)


@njit(**JIT)
def along(p: float, v: float, a: float, phases: tuple[float, float, float, float, float, float,
                                                          float, float], t: float
          ) -> tuple[float, float, float]:
    """The state t after (p, v, a) along `phases` (four (length, jerk) pairs), extrapolated
    at the last acceleration once they are over."""
    for k in range(4):
        length, jerk = phases[2 * k], phases[2 * k + 1]
        step = min(max(t, 0.0), length)
        p, v, a = jerk_phase(p, v, a, jerk, step)
        t -= length
    if t > 0.0:
        p, v, a = jerk_phase(p, v, a, 0.0, t)
    return p, v, a


@njit(**JIT)
def velocity_change(p: float, v0: float, a0: float, vf: float, af: float, amax: float,
                    jmax: float, t: float) -> tuple[float, float, float]:
    """One joint's state t after (p, v0, a0) along the time-optimal change to velocity vf and
    acceleration af (`change_phases`), extrapolated at af once it is over."""
    return along(p, v0, a0, change_phases(v0, a0, vf, af, amax, jmax), t)
