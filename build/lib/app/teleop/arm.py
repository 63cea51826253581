"""The arm behind the session: where its joints are, and the seam where a real controller plugs in.

The session reads `measured()` and commands one bounded step at a time; it never assumes the arm
got where it was told. `SimulatedArm` integrates towards the commanded goal at the joint speed
limits (what the station drives today); a real controller would report its encoders from
`measured()` and forward `step()` to its own servo interface.
"""

from __future__ import annotations

from typing import Protocol

import numpy as np

from app.robot import Robot


class Arm(Protocol):
    def measured(self) -> np.ndarray:
        """The joints as the arm reports them now."""
        ...

    def step(self, goal: np.ndarray, dt: float) -> bool:
        """Move towards `goal` for `dt` seconds within the speed limits; True when limited."""
        ...


class SimulatedArm:
    """An ideal arm: each step moves every joint at most max_velocity * dt, inside its limits."""

    def __init__(self, robot: Robot, joints: np.ndarray) -> None:
        self._lower, self._upper = robot.lower, robot.upper
        self._max_velocity = robot.max_velocity
        self._joints = robot.check_joints(joints, "joints")

    def measured(self) -> np.ndarray:
        return self._joints.copy()

    def step(self, goal: np.ndarray, dt: float) -> bool:
        limit = self._max_velocity * max(dt, 1e-3)
        delta = goal - self._joints
        limited = bool((np.abs(delta) > limit + 1e-12).any())
        moved = self._joints + np.minimum(np.maximum(delta, -limit), limit)
        self._joints = np.minimum(np.maximum(moved, self._lower), self._upper)
        return limited
