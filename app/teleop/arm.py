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
        self.robot = robot
        self._joints = robot.check_joints(joints, "joints")

    def measured(self) -> np.ndarray:
        return self._joints.copy()

    def step(self, goal: np.ndarray, dt: float) -> bool:
        limit = self.robot.max_velocity * max(dt, 1e-3)
        delta = np.asarray(goal, dtype=float) - self._joints
        limited = bool(np.any(np.abs(delta) > limit + 1e-12))
        self._joints = np.clip(self._joints + np.clip(delta, -limit, limit), self.robot.lower,
                               self.robot.upper)
        return limited
