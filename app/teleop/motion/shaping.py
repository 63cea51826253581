"""Rate mode's command shaping: the stick's Cartesian velocity, ramped so the joints can follow.

A stick deflected from rest asks for full speed at once; a jerk-limited arm cannot get there in
one step, so an unshaped target runs ahead of the arm by the distance lost while it accelerates
(centimetres) and, when the stick is let go, stops dead while the arm brakes past it and comes
back. Shaped, the commanded twist itself ramps up and down at rates the joints can follow, so the
target moves along a path the arm tracks closely (the output stage gets the target's velocity
as its feed-forward) and never needs to come back.

The twist aimed at is the stick's, scaled down (along its direction) where it would need a joint
faster than SPEED_HEADROOM of its speed limit: as the arm moves into a region where the joints
must turn faster for the same twist, the aim falls with it and the ramp follows it smoothly (the
joint speed slow-down then seldom has to cut a step short). The rates come from the joints: the
change of twist asked (the stick's twist minus the shaped one) maps through the Jacobian to a
change of joint velocities, and the ramp takes as long as its most loaded joint needs to make its
share of that change at SHAPING_FRACTION of its operating acceleration and jerk (`motion.output`'s
limits). Every axis of the twist follows the same normalised profile (Ruckig's velocity interface,
phase-synchronised: along the stick's direction), so every joint's velocity changes along it too
and stays within its acceleration and jerk limits as the twist ramps (the Jacobian's own change
along the path is the output stage's to absorb). A heavy mast that carries a vertical motion ramps
it in its own time (the paper's arm: about 1.5 s to 0.25 m/s); a horizontal one, on the lighter
arm joints, ramps faster.
"""

from __future__ import annotations

import math

import numpy as np
from ruckig import (
    ControlInterface,
    InputParameter,
    Result,
    Ruckig,
    RuckigError,
    Synchronization,
    Trajectory,
)

from app.robot import Robot
from app.teleop.mapping import Command
from app.teleop.motion.limits.singularity import SingularitySlowDown
from app.teleop.motion.output import OPERATING_FRACTION, braking

# of the operating acceleration and jerk: the ramp leaves the output stage this much headroom to
# make up what the Jacobian's change along the path adds
SHAPING_FRACTION = 0.8
# of the joint speed limits: the twist aimed at needs no joint faster, so the output stage (which
# may use the full limits) can always make up a lag
SPEED_HEADROOM = 0.9
# of the shaped acceleration: the most the Jacobian's change along the path may ask of a joint
# at the twist aimed at (the rest is the ramp's)
DRIFT_SHARE = 0.5
_FLOOR = 1e-9  # m/s or rad/s: the least change an axis is given limits for (Ruckig needs > 0)


class CommandShaper:
    """The shaped twist of rate mode (m/s, rad/s, base frame), stepped towards the stick's.

    Not thread-safe: the session owns it.
    """

    def __init__(self, robot: Robot, singularity: SingularitySlowDown | None = None,
                 fraction: float = OPERATING_FRACTION) -> None:
        """`singularity`: the slow-down that scales the stick's twist near a singular surface."""
        self.robot = robot
        self.singularity = singularity
        scale = SHAPING_FRACTION * fraction
        self._a, self._j = scale * robot.max_acceleration, scale * robot.max_jerk
        self._speed = SPEED_HEADROOM * robot.max_velocity
        self._otg = Ruckig(6)
        self._input = InputParameter(6)
        self._input.control_interface = ControlInterface.Velocity
        self._input.synchronization = Synchronization.Phase
        self._input.current_position = [0.0] * 6
        self._trajectory = Trajectory(6)
        self._velocity, self._acceleration = np.zeros(6), np.zeros(6)
        self._inverse: np.ndarray | None = None  # the Jacobian's inverse at the last step
        self.slowed = False  # the last step aimed below the stick for the joints' speeds
        self.singular_scale = 1.0  # and the singularity slow-down's scale of it

    @property
    def twist(self) -> np.ndarray:
        """The shaped twist now (vx, vy, vz, wx, wy, wz)."""
        return self._velocity.copy()

    def reset(self) -> None:
        """At rest: the target stopped (a hold, a refused step) and ramps up again from zero."""
        self._velocity, self._acceleration = np.zeros(6), np.zeros(6)
        self._inverse = None
        self.slowed, self.singular_scale = False, 1.0

    def _load(self, inverse: np.ndarray, twist: np.ndarray) -> float:
        """The most loaded joint's speed for `twist` over its headroom."""
        return float((np.abs(inverse @ twist) / self._speed).max())

    def _inverse_ahead(self, inverse: np.ndarray, joints: np.ndarray) -> np.ndarray:
        """The Jacobian's inverse where the joints, going on at the shaped twist's speeds, would
        be once the ramp has brought that twist to rest: an aim that falls there falls in time
        for the ramp to follow it."""
        q_dot = inverse @ self._velocity
        share = np.abs(q_dot)
        loaded = share > 0
        rates = (np.min((1 - DRIFT_SHARE) * self._a[loaded] / share[loaded]),
                 np.min(self._j[loaded] / share[loaded]))
        horizon = float(braking(np.ones(1), *rates)[0][0])
        ahead = np.clip(joints + q_dot * horizon, self.robot.lower, self.robot.upper)
        return np.linalg.pinv(self.robot.jacobian(ahead), rcond=1e-6)

    def step(self, cmd: Command, joints: np.ndarray, dt: float) -> Command:
        """The twist `dt` seconds on towards the one `cmd` asks, ramping at the rates the
        joints allow at `joints`."""
        inverse = np.linalg.pinv(self.robot.jacobian(joints), rcond=1e-6)
        wanted = np.concatenate([cmd.linear, cmd.angular])
        self.singular_scale = 1.0
        if self.singularity is not None and wanted.any():
            self.singular_scale = self.singularity.twist_scale(self.robot, joints,
                                                               inverse @ wanted * dt)
            wanted = wanted * self.singular_scale
        over = self._load(inverse, wanted)
        if self._velocity.any():  # and where the arm will be by the time the ramp could stop
            over = max(over, self._load(self._inverse_ahead(inverse, joints), wanted))
        drift = np.zeros(self.robot.dof)
        if self._inverse is not None and self._velocity.any():
            # the joints' acceleration from the Jacobian's change alone at the twist now (it
            # grows with the square of the twist): the ramp has what it leaves
            drift = np.abs((inverse - self._inverse) @ self._velocity) / max(dt, 1e-3)
            over = max(over, math.sqrt(float((drift / (DRIFT_SHARE * self._a)).max())))
        self._inverse = inverse
        self.slowed = over > 1
        if over > 1:  # the stick asks more than the joints' speeds: aim at what they allow
            wanted = wanted / over
        if np.array_equal(wanted, self._velocity) and not self._acceleration.any():
            return Command(linear=wanted[:3].copy(), angular=wanted[3:].copy())
        inp = self._input
        change = wanted - self._velocity
        share = np.abs(inverse @ change)
        loaded = share > 0
        # per second and per second squared: how fast the whole change may be made
        room = np.maximum(self._a - drift, (1 - DRIFT_SHARE) * self._a)
        rates = (np.min(room[loaded] / share[loaded]), np.min(self._j[loaded] / share[loaded])) \
            if loaded.any() else (1.0, 1.0)
        size = np.maximum(np.abs(change), _FLOOR)
        # never below the acceleration the twist already has (Ruckig refuses a start beyond its
        # limits; an axis whose change is small may still be turning from an earlier one)
        inp.max_acceleration = np.maximum(rates[0] * size, np.abs(self._acceleration)).tolist()
        inp.max_jerk = (rates[1] * size).tolist()
        inp.current_velocity = self._velocity.tolist()
        inp.current_acceleration = self._acceleration.tolist()
        inp.target_velocity = wanted.tolist()
        try:
            result = self._otg.calculate(inp, self._trajectory)
        except (RuckigError, ValueError):  # ValueError: a result code the binding does not name
            result = Result.Error
        if result in (Result.Working, Result.Finished) and self._trajectory.duration <= dt:
            self._velocity, self._acceleration = wanted, np.zeros(6)
        elif result in (Result.Working, Result.Finished):
            _, v, a = self._trajectory.at_time(max(dt, 0.0))
            self._velocity, self._acceleration = np.array(v), np.array(a)
        else:  # no ramp found (cannot happen from a valid state): stop the target
            self.reset()
        return Command(linear=self._velocity[:3].copy(), angular=self._velocity[3:].copy())
