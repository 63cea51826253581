"""The arm behind the session: where its joints are, and the seam where a real controller plugs in.

The session commands a joint state each control step (`output.JointState`: positions with their
velocities and accelerations, already within every joint's velocity, acceleration and jerk limits
by the output stage) and reads back what the arm measured; it never assumes the arm got where it
was told. What a real controller must provide (`Arm`):
- `follow(command, dt)`: take the commanded state as its position set-point for the next `dt`
  seconds (velocity and acceleration as feed-forward where its servo interface has them); it
  must not block for longer than a control step. One that does holds back neither the e-stop
  nor the watchdog (safety R9, R11): it is called outside the latch's lock, and a step that
  runs past `step_timeout` latches, naming the arm backend;
- `measured()` / `velocities()`: its encoders now, and the joint velocities it measures;
- `following_error()`: the joint whose |commanded - measured| is over the controller's
  threshold, if any (the session latches the e-stop on it: a drive that cannot follow is
  stalled, blocked or faulty).

`SimulatedArm` is a servo: each joint follows the commanded position through a first-order lag
(time constant SERVO_TIME_CONSTANT) with the commanded velocity fed forward, as industrial drives
do, never faster than its max_velocity, inside its hard stops, with optional seeded encoder
noise on what it reports. Commanded
positions alone (no velocity) it trails by v * tau at a constant speed v; with the output stage's
velocities it trails only where the velocity changes faster than its set-points say.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Protocol

import numpy as np

from app.robot import Robot
from app.teleop.motion.output import JointState

SERVO_TIME_CONSTANT = 0.01  # s: a ~16 Hz position loop, a stiff industrial servo
# m or rad: five times the lag of the fastest joint at full speed (2 rad/s * 10 ms)
FOLLOWING_ERROR_LIMIT = 0.1
# m or rad: a drive's in-position window (about an encoder count): once its command rests and
# it is this close, it holds the command exactly (a first-order lag alone never gets there)
IN_POSITION = 1e-6


@dataclass(frozen=True)
class FollowingError:
    """A joint (0-based) that trails its command by more than the threshold."""

    joint: int
    error: float  # m or rad, commanded - measured
    unit: str

    @property
    def message(self) -> str:
        return f"following error on joint {self.joint + 1}: {abs(self.error):.2f} {self.unit}"


class Arm(Protocol):
    def measured(self) -> np.ndarray:
        """The joints as the arm's encoders report them now."""
        ...

    def velocities(self) -> np.ndarray:
        """The joint velocities the arm measures now (per second)."""
        ...

    def follow(self, command: JointState, dt: float) -> None:
        """Take `command` as the set-point for the next `dt` seconds."""
        ...

    def following_error(self) -> FollowingError | None:
        """The worst joint over the following-error threshold, or None."""
        ...


class SimulatedArm:
    """A servo arm: first-order lag behind the commanded positions, hard stops at the limits,
    optional encoder noise (standard deviation `noise`, m or rad, from `seed`)."""

    def __init__(self, robot: Robot, joints: np.ndarray,
                 time_constant: float = SERVO_TIME_CONSTANT, noise: float = 0.0, seed: int = 0,
                 threshold: float = FOLLOWING_ERROR_LIMIT) -> None:
        if not time_constant > 0 or not noise >= 0 or not threshold > 0:
            raise ValueError("the servo's time constant and threshold must be positive, its "
                             "noise not negative")
        self._lower, self._upper = robot.lower, robot.upper
        self._max_velocity = robot.max_velocity
        self._units = ["m" if j.kind == "prismatic" else "rad" for j in robot.joints]
        self._tau, self._noise, self._threshold = time_constant, noise, threshold
        self._rng = np.random.default_rng(seed)
        self._joints = robot.check_joints(joints, "joints")
        self._velocity = np.zeros_like(self._joints)
        self._command = self._joints.copy()
        self._feed = np.zeros_like(self._joints)  # the previous command's velocity

    def measured(self) -> np.ndarray:
        if not self._noise:
            return self._joints.copy()
        return self._joints + self._rng.normal(scale=self._noise, size=self._joints.shape)

    def velocities(self) -> np.ndarray:
        return self._velocity.copy()

    def follow(self, command: JointState, dt: float) -> None:
        """x' = f + (c - x) / tau, with c ramping linearly from the previous command's position
        to this one's over dt and the feed-forward f from the previous command's velocity to
        this one's: solved exactly (the error e = c - x obeys e' = r - f - e / tau, r the
        ramp's slope), so a given command path gives the same arm whatever the steps."""
        dt = max(dt, 1e-6)
        tau = self._tau
        ramp = (command.position - self._command) / dt
        alpha = ramp - self._feed  # e' + e / tau = alpha - s t
        s = (command.velocity - self._feed) / dt
        decay = math.exp(-dt / tau)
        error = (self._command - self._joints) * decay + (tau * alpha + s * tau * tau) \
            * (1 - decay) - s * tau * dt
        # the drive's own speed limit: catching up never moves a joint faster than max_velocity
        reach = self._max_velocity * dt
        x = self._joints + np.minimum(np.maximum(command.position - error - self._joints, -reach),
                                      reach)
        x = np.minimum(np.maximum(x, self._lower), self._upper)
        velocity = np.minimum(np.maximum(command.velocity + (command.position - x) / tau,
                                         -self._max_velocity), self._max_velocity)
        if not command.velocity.any() and np.array_equal(command.position, self._command) \
                and np.all(np.abs(command.position - x) <= IN_POSITION):
            x, velocity = command.position.copy(), np.zeros_like(x)  # in position: holding
        self._velocity = np.where((x <= self._lower) | (x >= self._upper), 0.0, velocity)
        self._joints, self._command = x, command.position.copy()
        self._feed = command.velocity.copy()

    def following_error(self) -> FollowingError | None:
        error = self._command - self._joints
        worst = int(np.argmax(np.abs(error)))
        if abs(error[worst]) <= self._threshold:
            return None
        return FollowingError(worst, float(error[worst]), self._units[worst])
