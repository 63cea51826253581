"""The jerk-limited output stage: between the session's goal and the arm, the joint state the arm
is commanded each step, within every joint's velocity, acceleration and jerk limits.

Each step computes the time-optimal trajectory from the commanded state (position, velocity,
acceleration) and commands its state `dt` later: to a goal at rest, the move there (Ruckig, the
field's online trajectory generator); to a moving goal, the goal's velocity plus TRACKING_GAIN
times the distance to it, each joint on its own (the velocity change Ruckig's velocity interface
computes; aiming at the goal's position with its velocity would back away first when the goal is
close), so the lag once up to speed is small. A moving goal is rate mode's every step, so that
step is one compiled call (`output_kernels.follow_step`, checked against Ruckig in the tests).
Samples arrive irregularly, so no fixed cycle: `calculate` + `at_time(dt)` is also cheaper than
`update` with a per-step delta_time (`python -m app bench motion` measures both).

Operating limits: motion and the controlled stop use OPERATING_FRACTION of each joint's
max_acceleration and max_jerk (and its full max_velocity); the e-stop uses ESTOP_FRACTION of the
maximum, so an e-stop really stops sooner, and no step ever asks more than the model's maximum.

Stops: a controlled stop (IEC 60204-1 category 2) brings every joint to rest at the same moment
at the operating limits, then holds: along the straight joint line where Ruckig can synchronise
the phases (the joints' velocities and accelerations in proportion: rare in rate mode, 4 of 347
moving states measured), else time-synchronised, each joint on its own curve. An e-stop brakes
each joint on its own at (nearly) the maximum. Position limits (Ruckig's community edition does not enforce
them): each joint's velocity is capped so that a jerk-limited stop from it ends before its limit,
and a tracking step is only taken when the controlled stop from where it ends stays inside every
limit; otherwise the stage brakes along that stop instead. Starting at rest inside the limits,
every commanded state can therefore always stop inside them, and so can an e-stop (braking
harder, each joint stops in a shorter distance).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from ruckig import (
    ControlInterface,
    InputParameter,
    Profile,
    Result,
    Ruckig,
    RuckigError,
    Synchronization,
    Trajectory,
)

from app.robot import Robot
from app.teleop.motion.output_kernels import (
    BAD_ACCELERATION,
    BAD_GOAL,
    BAD_VELOCITY,
    FAR,
    FOLLOW_ROWS,
    MODEL_LOWER,
    MODEL_UPPER,
    NEXT_A,
    NEXT_P,
    NEXT_V,
    clipped,
    far,
    follow_step,
    may_reach,
    velocity_bounds,
)

# 1/s: a moving goal is tracked through the velocity interface, at the goal's velocity plus this
# gain times the distance to it (a lag decays as about exp(-gain t)).
TRACKING_GAIN = 3.0
OPERATING_FRACTION = 0.5  # of max_acceleration and max_jerk: the rest is the e-stop's reserve
# of max_acceleration and max_jerk: an e-stop's braking, short of the maximum by what a drive's
# following adds to its command where the jerk switches (the simulated servo: under 1 %), so the
# arm's own motion never exceeds the maximum either
ESTOP_FRACTION = 0.98
LIMIT_MARGIN = 1e-6  # m or rad: stops aim this far inside a position limit (rounding)
_AT_REST = 1e-9  # /s: a speed below this is rest


class MotionError(ValueError):
    """The stage was given a goal it cannot use (wrong length, not finite)."""


# a moving goal's inputs, indexed by follow_step's answers for an input it cannot use
_INPUTS = ("the goal", "the goal's velocity", "the goal's acceleration")


@dataclass(frozen=True)
class JointState:
    """A commanded joint state: positions (m, rad), velocities (/s), accelerations (/s^2)."""

    position: np.ndarray
    velocity: np.ndarray
    acceleration: np.ndarray

    @classmethod
    def at_rest(cls, joints: np.ndarray) -> JointState:
        q = np.array(joints, dtype=float)
        return cls(q, np.zeros_like(q), np.zeros_like(q))

    @property
    def resting(self) -> bool:
        return bool((np.abs(self.velocity) < _AT_REST).all()
                    and (np.abs(self.acceleration) < _AT_REST).all())


def braking(velocity: np.ndarray, acceleration: np.ndarray, jerk: np.ndarray
            ) -> tuple[np.ndarray, np.ndarray]:
    """Time (s) and distance of the jerk-limited stop of each joint from `velocity` (at zero
    acceleration) with these acceleration and jerk limits: the deceleration ramps up at the jerk
    limit, holds at the acceleration limit if it gets there, and ramps down; the velocity falls
    symmetrically, so the distance is half the speed times the time."""
    v = np.abs(np.asarray(velocity, dtype=float))
    reaches_limit = v > acceleration ** 2 / jerk
    time = np.where(reaches_limit, v / acceleration + acceleration / jerk, 2 * np.sqrt(v / jerk))
    return time, 0.5 * v * time


@dataclass(frozen=True)
class StoppingFigures:
    """One joint's stops from its full speed (s, and m or rad): what cell guarding is sized
    from (ISO 13855)."""

    joint: str
    controlled_time: float
    controlled_distance: float
    estop_time: float
    estop_distance: float

    def as_dict(self) -> dict:
        return {"joint": self.joint, "controlled_stop": {"time": self.controlled_time,
                                                          "distance": self.controlled_distance},
                "estop": {"time": self.estop_time, "distance": self.estop_distance}}


def stopping_figures(robot: Robot, fraction: float = OPERATING_FRACTION) -> tuple[StoppingFigures,
                                                                                    ...]:
    """Per joint, the controlled stop (operating limits) and the e-stop (ESTOP_FRACTION of the
    maximum) from full speed, the joint moving alone."""
    v, a, j = robot.max_velocity, robot.max_acceleration, robot.max_jerk
    c_time, c_dist = braking(v, fraction * a, fraction * j)
    e_time, e_dist = braking(v, ESTOP_FRACTION * a, ESTOP_FRACTION * j)
    return tuple(StoppingFigures(joint.name, float(ct), float(cd), float(et), float(ed))
                 for joint, ct, cd, et, ed in zip(robot.joints, c_time, c_dist, e_time, e_dist,
                                                  strict=True))


class OutputStage:
    """The commanded joint state of one arm, stepped towards the session's goal or to a stop.

    Not thread-safe: the control thread owns it, as it owns the session.
    """

    def __init__(self, robot: Robot, joints: np.ndarray,
                 fraction: float = OPERATING_FRACTION) -> None:
        if not 0 < fraction <= 1:
            raise ValueError(f"the operating fraction must be in (0, 1], got {fraction}")
        self.robot = robot
        self.dof = robot.dof
        self._lower = robot.lower + LIMIT_MARGIN
        self._upper = robot.upper - LIMIT_MARGIN
        self._v = robot.max_velocity
        self._a, self._j = fraction * robot.max_acceleration, fraction * robot.max_jerk
        self._kernel_limits = np.array([self._lower, self._upper, self._v, self._a, self._j,
                                        robot.lower, robot.upper])
        self._near = np.zeros(self.dof, dtype=np.bool_)  # may_reach's answer per joint
        self._kernel_out = np.empty((2, self.dof))  # the kernels' answers, written in place
        self._zeros = np.zeros(self.dof)
        self._far_memo: tuple[JointState | None, bool] = (None, False)  # _far's last answer
        self._otg = Ruckig(self.dof)
        # Ruckig's inputs, their fixed parts set once (the step only sets what changes).
        self._track_input = InputParameter(self.dof)
        # Each joint tracks its own goal: synchronising them would slow every joint to the
        # slowest one's time and let a moving goal run ahead.
        self._track_input.synchronization = Synchronization.No
        self._track_input.max_acceleration = self._a.tolist()
        self._track_input.max_jerk = self._j.tolist()
        self._stop_inputs = {emergency: self._stop_input(emergency) for emergency in (False, True)}
        self._state = JointState.at_rest(robot.check_joints(joints, "joints"))
        self._stop: Trajectory | None = None  # the stop under way, followed from its start
        self._stop_elapsed = 0.0
        self._emergency = False
        # where a controlled stop now would end (None: not computed yet for this state)
        self._rest: np.ndarray | None = self._state.position
        # the controlled stop from a state, as last computed (a step's check computes it too)
        self._planned: tuple[JointState, Trajectory] | None = None

    # ----- what the session reads ------------------------------------------------------------
    @property
    def state(self) -> JointState:
        return self._state

    @property
    def emergency(self) -> bool:
        """An e-stop is under way or holding (until `reset`)."""
        return self._emergency

    @property
    def stopping(self) -> bool:
        """A stop is under way and the arm is not at rest yet."""
        return self._stop is not None and not self._state.resting

    def rest_joints(self) -> np.ndarray:
        """The joints where a controlled stop started now would bring the arm to rest (computed
        when first asked after a step that did not need the stop)."""
        if self._rest is None:
            self._rest = _end(self.stop_trajectory())
        return self._rest.copy()

    def stop_trajectory(self) -> Trajectory:
        """The controlled stop a stop begun now would follow (phase-synchronised where Ruckig
        can, so along the straight joint line; else time-synchronised, a curve): computed once
        per commanded state."""
        if self._planned is None or self._planned[0] is not self._state:
            self._planned = (self._state, self._stop_from(self._state, emergency=False))
        return self._planned[1]

    def trajectory_to(self, goal: np.ndarray) -> Trajectory | None:
        """The time-optimal trajectory from the commanded state to `goal`, at rest there (None:
        Ruckig finds none)."""
        return self._calculate(self._move_input(self._goal(goal)))

    def time_to(self, goal: np.ndarray) -> float:
        """Seconds the trajectory from the commanded state needs to reach `goal` and rest there:
        what the branch guard judges."""
        trajectory = self.trajectory_to(goal)
        return math.inf if trajectory is None else float(trajectory.duration)

    # ----- stepping --------------------------------------------------------------------------
    def reset(self, joints: np.ndarray) -> None:
        """Hold at rest at `joints` (the arm's measured joints after a latch is reset)."""
        self._state = JointState.at_rest(self.robot.check_joints(joints, "joints"))
        self._stop, self._emergency = None, False
        self._rest = self._state.position

    def restart(self, state: JointState) -> None:
        """Continue from `state`, another stage's commanded state, with no stop under way: where
        a forecast of the session's stage starts (`motion.forecast`)."""
        self._state, self._stop, self._rest, self._emergency = state, None, None, False

    def track(self, goal: np.ndarray, goal_velocity: np.ndarray | None, dt: float,
              goal_acceleration: np.ndarray | None = None) -> JointState:
        """The next commanded state towards `goal`, where the arm should be `dt` seconds on
        (moving at `goal_velocity`, per second, and speeding up at `goal_acceleration`, per
        second squared); it ends any controlled stop (never an e-stop: `reset` does)."""
        if self._emergency:
            return self.stop(dt, emergency=True)
        if goal_velocity is None:
            trajectory = self._calculate(self._move_input(self._goal(goal)))
            candidate = None if trajectory is None else _state_at(trajectory, dt)
        else:
            candidate = self._follow(goal, goal_velocity, goal_acceleration, dt)
        if candidate is not None:
            if self._far(candidate):  # no stop from it can reach a limit: no stop to check
                self._stop, self._state, self._rest = None, candidate, None
                return candidate
            stop = self._stop_from(candidate, emergency=False)
            if self._inside(stop, candidate):
                self._stop = None
                self._state = candidate
                self._rest, self._planned = _end(stop), (candidate, stop)
                return candidate
        return self._brake(dt)

    def stop(self, dt: float, emergency: bool = False) -> JointState:
        """The next state of a stop `dt` seconds on: controlled (synchronised, at the operating
        limits) or an e-stop (each joint at its maximum); an e-stop overrides a controlled stop,
        and holds until `reset`."""
        if emergency and not self._emergency:
            self._emergency = True
            self._begin_stop(emergency=True)
        elif self._stop is None:
            self._begin_stop(emergency=False)
        return self._follow_stop(dt)

    def _brake(self, dt: float) -> JointState:
        """A tracking step that would leave no safe stop: brake along the controlled stop."""
        if self._stop is None:
            self._begin_stop(emergency=False)
        return self._follow_stop(dt)

    def _begin_stop(self, emergency: bool) -> None:
        self._stop, self._stop_elapsed = self._stop_from(self._state, emergency), 0.0

    def _follow_stop(self, dt: float) -> JointState:
        stop = self._stop
        if stop is None:
            raise RuntimeError("no stop under way")
        self._stop_elapsed += max(dt, 0.0)
        if self._stop_elapsed >= stop.duration:
            self._state = JointState.at_rest(np.clip(_end(stop), self.robot.lower,
                                                     self.robot.upper))
        else:
            self._state = _state_at(stop, self._stop_elapsed)
        self._rest = np.clip(_end(stop), self.robot.lower, self.robot.upper)
        return self._state

    # ----- Ruckig's inputs -------------------------------------------------------------------
    def _goal(self, goal: np.ndarray) -> np.ndarray:
        """`goal` within the limits the stops aim inside (a new array)."""
        arr = np.ascontiguousarray(goal, dtype=float)
        inside = np.empty(self.dof)
        if arr.shape != (self.dof,) or not clipped(arr, self._kernel_limits, inside):
            raise MotionError(f"the goal must be {self.dof} finite numbers")
        return inside

    def _current(self, inp: InputParameter, state: JointState) -> None:
        inp.current_position = state.position.tolist()
        inp.current_velocity = state.velocity.tolist()
        inp.current_acceleration = state.acceleration.tolist()

    def _move_input(self, goal: np.ndarray) -> InputParameter:
        """Ruckig's input towards `goal` at rest: the time-optimal move there, the velocity
        limits capped where the arm is now so that it can stop from them before a limit."""
        inp, out = self._track_input, self._kernel_out
        velocity_bounds(self._state.position, self._kernel_limits, out)
        inp.target_position, inp.target_velocity = goal.tolist(), [0.0] * self.dof
        inp.max_velocity, inp.min_velocity = out[0].tolist(), out[1].tolist()
        self._current(inp, self._state)
        return inp

    def _follow(self, goal: np.ndarray, goal_velocity: np.ndarray,
                goal_acceleration: np.ndarray | None, dt: float) -> JointState:
        """The state dt on towards a goal moving at `goal_velocity`, in one compiled call: per
        joint, the velocity to aim at (the goal's velocity within the caps here and at the
        goal, plus TRACKING_GAIN times the distance it will still be behind after the step at
        that velocity, within the caps: closing the whole distance now would lead the goal by a
        step) and the acceleration to arrive with (the goal's `speeding`, within the operating
        limit and small enough that keeping it for the rest of the step (a change shorter than
        dt ends at it) and then bringing it to zero at the jerk limit (gaining a^2 / 2j of
        speed) stays within the caps, a^2 / 2j + a dt <= the room to the cap: the change bounds
        acceleration and jerk only, and arriving faster would carry the joint past
        max_velocity. Where turning the acceleration straight from a0 to that one at the jerk
        limit (a change of speed of turn (acc^2 - a0^2) / 2j) would overshoot the speed asked,
        the change would first turn it the other way (the joint moving away from the goal): it
        arrives instead at the acceleration that turn reaches just as the speed reaches the
        aim. Then each joint's time-optimal change to them, and whether the new state is
        `_far` (kept for `_far`'s next question)."""
        speeding = self._zeros if goal_acceleration is None else goal_acceleration
        arrays = [np.ascontiguousarray(a, dtype=float) for a in (goal, goal_velocity, speeding)]
        for name, array in zip(_INPUTS, arrays, strict=True):
            if array.shape != (self.dof,):
                raise MotionError(f"{name} must be {self.dof} finite numbers")
        out = np.empty((FOLLOW_ROWS, self.dof))
        state = self._state
        answer = follow_step(*arrays, state.position, state.velocity, state.acceleration,
                             self._kernel_limits, dt, TRACKING_GAIN, out)
        if answer in (BAD_GOAL, BAD_VELOCITY, BAD_ACCELERATION):
            raise MotionError(f"{_INPUTS[answer]} must be {self.dof} finite numbers")
        candidate = JointState(out[NEXT_P], out[NEXT_V], out[NEXT_A])
        self._far_memo = (candidate, answer == FAR)
        return candidate

    def _stop_input(self, emergency: bool) -> InputParameter:
        """A stop's input: every joint to zero velocity, at the operating limits or (an
        e-stop) at ESTOP_FRACTION of the maximum."""
        inp = InputParameter(self.dof)
        inp.control_interface = ControlInterface.Velocity
        inp.target_velocity = [0.0] * self.dof
        inp.max_velocity = self._v.tolist()
        limits = (ESTOP_FRACTION * self.robot.max_acceleration,
                  ESTOP_FRACTION * self.robot.max_jerk) if emergency else \
            (self._a, self._j)
        inp.max_acceleration, inp.max_jerk = limits[0].tolist(), limits[1].tolist()
        return inp

    def _stop_from(self, state: JointState, emergency: bool) -> Trajectory:
        """The stop from `state`: every joint at rest together at the operating limits, or each
        on its own at ESTOP_FRACTION of the maximum (`emergency`). Where Ruckig finds no
        synchronised stop, or the synchronised one (slower for every joint but the slowest)
        would carry a joint past a limit, each joint stops on its own at the operating limits
        (the stop the velocity caps are sized for: still a valid stop, just not along the
        path)."""
        inp = self._stop_inputs[emergency]
        self._current(inp, state)
        syncs = (Synchronization.No,) if emergency else (Synchronization.Phase,
                                                         Synchronization.No)
        for sync in syncs:
            inp.synchronization = sync
            trajectory = self._calculate(inp)
            if trajectory is not None and (sync is Synchronization.No or self._far(state)
                                           or self._inside(trajectory, state)):
                return trajectory
        raise RuntimeError(f"Ruckig found no stop from {state}")

    def _calculate(self, inp: InputParameter) -> Trajectory | None:
        """Ruckig's trajectory for `inp`, or None where it finds none (it raises on some)."""
        trajectory = Trajectory(self.dof)
        try:
            result = self._otg.calculate(inp, trajectory)
        except (RuckigError, ValueError):  # ValueError: a result code the binding does not name
            return None
        return trajectory if result in (Result.Working, Result.Finished) else None

    def _far(self, start: JointState) -> bool:
        """No controlled stop from `start` can reach a position limit: each joint first brings
        its acceleration to zero (|a| / j, gaining at most a^2 / 2j of speed), then brakes (in
        at most v / a + a / j); the synchronised stop lasts as long as the slowest joint's, and
        along it no joint is faster than |v| + a^2 / 2j. (Compiled: this runs every step,
        twice for the same state where the stop's rest is asked too: the last answer is kept.)"""
        if self._far_memo[0] is not start:
            self._far_memo = (start, far(start.position, start.velocity, start.acceleration,
                                         self._kernel_limits))
        return self._far_memo[1]

    def _inside(self, stop: Trajectory, start: JointState) -> bool:
        """The stop stays inside every position limit. Only the joints it could carry to a
        limit are checked exactly: along a stop a joint's speed never exceeds |v| + a^2 / 2j
        (what it gains while its acceleration is brought to zero)."""
        near = self._near
        if not may_reach(start.position, start.velocity, start.acceleration,
                         float(stop.duration), self._kernel_limits, near):
            return True
        profiles, limits = stop.profiles[0], self._kernel_limits
        for i in np.nonzero(near)[0]:
            low, high = _extrema(profiles[i])
            if low < limits[MODEL_LOWER, i] or high > limits[MODEL_UPPER, i]:
                return False
        return True


def _state_at(trajectory: Trajectory, t: float) -> JointState:
    p, v, a = trajectory.at_time(max(t, 0.0))
    return JointState(np.array(p), np.array(v), np.array(a))


def _extrema(profile: Profile) -> tuple[float, float]:
    """A joint's lowest and highest position along its profile, exactly, from its jerk phases
    (Ruckig's own `position_extrema` is not reliable for the velocity interface)."""
    seen = [profile.p[-1]]
    for b in (profile.brake, profile):
        ts, ps, vs, accs, js = b.t, b.p, b.v, b.a, b.j
        for length, p0, v0, a0, jerk in zip(ts, ps, vs, accs, js, strict=False):
            if length <= 0:
                continue
            seen.append(p0)
            for r in _turns(v0, a0, jerk):
                if 0 < r < length:
                    seen.append(p0 + v0 * r + a0 * r * r / 2 + jerk * r ** 3 / 6)
    return min(seen), max(seen)


def _turns(v0: float, a0: float, jerk: float) -> tuple[float, ...]:
    """The times s where v0 + a0 s + jerk s^2 / 2 = 0 (the position turns)."""
    if jerk == 0:
        return (-v0 / a0,) if a0 else ()
    disc = a0 * a0 - 2 * jerk * v0
    if disc < 0:
        return ()
    root = math.sqrt(disc)
    return ((-a0 + root) / jerk, (-a0 - root) / jerk)


def _end(trajectory: Trajectory) -> np.ndarray:
    return np.array(trajectory.at_time(trajectory.duration)[0])
