"""The reachable workspace's bounding shape, measured from the robot model itself.

A vertical cylinder around the base z axis (radius = the largest horizontal reach) between the
lowest and highest reachable z, found from FK of many random configurations, so it holds for any
arm loaded from a file. It is only the coarse first clamp: whether a target inside it is really
reachable is decided by IK.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from app.robot import Robot

SAMPLES = 20000
ABSOLUTE_SCALE = 0.7  # absolute mode's square of stick positions, inside the cylinder


@dataclass(frozen=True)
class Workspace:
    radius: float
    z_min: float
    z_max: float

    @classmethod
    def of(cls, robot: Robot) -> Workspace:
        Q = robot.random_joints(np.random.default_rng(0), SAMPLES)
        p = robot.fk_batch(Q)[:, :3, 3]
        return cls(float(np.max(np.hypot(p[:, 0], p[:, 1]))), float(p[:, 2].min()),
                   float(p[:, 2].max()))

    def clamp(self, position: np.ndarray) -> tuple[np.ndarray, bool]:
        """The point pulled onto the cylinder if outside, and whether it was."""
        p = np.array(position, dtype=float)
        r = float(np.hypot(p[0], p[1]))
        clamped = False
        if r > self.radius:
            p[:2] *= self.radius / r
            clamped = True
        if not self.z_min <= p[2] <= self.z_max:
            p[2] = min(max(p[2], self.z_min), self.z_max)
            clamped = True
        return p, clamped

    def absolute_point(self, xy: tuple[float, float], z: float) -> np.ndarray:
        """Absolute mode: a stick position in [-1, 1]^2 scaled into the workspace at height z."""
        s = ABSOLUTE_SCALE * self.radius
        return np.array([xy[0] * s, xy[1] * s, z])

    def as_dict(self) -> dict:
        return {"radius": self.radius, "z_min": self.z_min, "z_max": self.z_max}
