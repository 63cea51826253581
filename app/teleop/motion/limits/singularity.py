"""The singularity slow-down (rate mode, MoveIt Servo's idea; the band is TeleopConfig's).

It scales the stick's twist before rate mode's command shaping (`motion.shaping`) rather than a
solved step after it: the ramp then follows the scale at rates the joints can follow, on the
way in and, when the step turns away from the surface and the scale jumps back to 1, on the way
out (a step cut after the ramp would change the target's speed at once, and a jerk-limited arm
would fall behind it).
"""

from __future__ import annotations

import numpy as np

from app.robot import Robot
from app.teleop.motion.outcome import Status


class SingularitySlowDown:
    """While a step would bring the Jacobian's smallest singular value further down, below
    `slow` the twist is scaled linearly down to `floor` of itself at `stop`, and held there, so
    the arm creeps through the singular surface instead of lunging. A step away from the
    singularity is never scaled."""

    def __init__(self, slow: float, stop: float, floor: float) -> None:
        """The band as `app.config` checked it: 0 <= stop < slow, 0 < floor <= 1."""
        self.slow, self.stop, self.floor = slow, stop, floor

    def scale(self, now: float, after: float) -> float:
        """The speed scale of a step from smallest singular value `now` to `after` (1: none)."""
        if after >= self.slow or now >= self.slow or after >= now:
            return 1.0
        band = (now - self.stop) / (self.slow - self.stop)
        return self.floor + (1.0 - self.floor) * min(max(band, 0.0), 1.0)

    def twist_scale(self, robot: Robot, joints: np.ndarray, joint_step: np.ndarray) -> float:
        """The scale of a twist that moves `joints` by `joint_step` in one step (its first-order
        joint motion): no singular value computed outside the band's reach."""
        now = robot.singularity(joints).min_singular_value
        if now >= self.slow:
            return 1.0
        after = np.clip(joints + joint_step, robot.lower, robot.upper)
        return self.scale(now, robot.singularity(after).min_singular_value)


def scaled(min_singular_value: float, scale: float) -> Status:
    """The status of a step slowed to `scale` near a singularity."""
    return Status("singularity", f"near a singularity (smallest singular value "
                                 f"{min_singular_value:.3f}): speed scaled to {100 * scale:.0f} %")
