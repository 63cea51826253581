"""The output stage's step towards a moving goal (rate mode's every step) as one compiled call:
the next commanded state and the controlled stop planned from it.

Why one call: every state carries the stop's rest (the ghost) and every step is only taken when
that stop stays inside the limits, so the stop is planned every step anyway; planned here, in
the same call as the step, it costs no second entry into compiled code from cold caches.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

from app.dh_kernels import JIT
from app.teleop.motion.output_kernels import ACC, JERK, clipped, follow_targets, velocity_change
from app.teleop.motion.stop_kernels import stop_plan

# follow_step's scratch rows (a (FOLLOW_ROWS, dof) array): the goal within the limits, the
# velocity and acceleration aimed at, then the next state's positions, velocities, accelerations
GOAL, AIM, ARRIVE, NEXT_P, NEXT_V, NEXT_A = range(6)
FOLLOW_ROWS = 6
# follow_step's answers: which input is unusable, or the next state with its stop planned
BAD_GOAL, BAD_VELOCITY, BAD_ACCELERATION, PLANNED = range(4)


@njit(**JIT)
def follow_step(goal: np.ndarray, velocity: np.ndarray, speeding: np.ndarray, q: np.ndarray,
                v0: np.ndarray, a0: np.ndarray, limits: np.ndarray, dt: float, gain: float,
                out: np.ndarray, plan: np.ndarray) -> tuple[int, float, bool]:
    """The stage's step towards a goal moving at `velocity` and speeding up at `speeding`, into
    `out` (FOLLOW_ROWS x dof): the goal clipped inside the limits, the targets aimed at
    (`follow_targets`), and the state dt on along each joint's velocity change to them; and
    the controlled stop from that state into `plan` (`stop_plan`). Returns BAD_GOAL,
    BAD_VELOCITY or BAD_ACCELERATION for an input that is not finite, else PLANNED; the stop's
    duration; whether it stays inside the limits."""
    if not clipped(goal, limits, out[GOAL]):
        return BAD_GOAL, 0.0, False
    for i in range(q.shape[0]):
        if not math.isfinite(velocity[i]):
            return BAD_VELOCITY, 0.0, False
        if not math.isfinite(speeding[i]):
            return BAD_ACCELERATION, 0.0, False
    follow_targets(out[GOAL], velocity, speeding, q, v0, a0, limits, dt, gain, out[AIM:ARRIVE + 1])
    for i in range(q.shape[0]):
        out[NEXT_P, i], out[NEXT_V, i], out[NEXT_A, i] = velocity_change(
            q[i], v0[i], a0[i], out[AIM, i], out[ARRIVE, i], limits[ACC, i], limits[JERK, i], dt)
    duration, inside = stop_plan(out[NEXT_P], out[NEXT_V], out[NEXT_A], limits, True, plan)
    return PLANNED, duration, inside
