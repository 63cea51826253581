"""The jerk-limited output stage: between the session's goal and the arm, the joint state the arm
is commanded each step, within every joint's velocity, acceleration and jerk limits.

Each step computes the time-optimal trajectory from the commanded state (position, velocity,
acceleration) and commands its state `dt` later: to a goal at rest, the move there (Ruckig, the
field's online trajectory generator); to a moving goal, the goal's velocity plus TRACKING_GAIN
times the distance to it, each joint on its own (the velocity change Ruckig's velocity interface
computes; aiming at the goal's position with its velocity would back away first when the goal is
close), so the lag once up to speed is small. A moving goal is rate mode's every step, so that
step is one compiled call (`step_kernel.follow_step`, checked against Ruckig in the tests), which
plans the controlled stop from the new state too.
Samples arrive irregularly, so no fixed cycle: `calculate` + `at_time(dt)` is also cheaper than
`update` with a per-step delta_time (`python -m app bench motion` measures both).

Operating limits: motion and the controlled stop use OPERATING_FRACTION of each joint's
max_acceleration and max_jerk (and its full max_velocity); the e-stop uses ESTOP_FRACTION of the
maximum, so an e-stop really stops sooner, and no step ever asks more than the model's maximum.

Stops (planned in closed form, `stop_kernels`): a controlled stop (IEC 60204-1 category 2)
brings every joint to rest at the same moment at the operating limits, then holds: along the
straight joint line where the phases can be synchronised (the joints' velocities and
accelerations in proportion: rare in rate mode), else time-synchronised, each joint on its own
curve. An e-stop brakes each joint on its own at (nearly) the maximum. Position limits
(Ruckig's community edition does not enforce them): each joint's velocity is capped so that a
jerk-limited stop from it ends before its limit, and a tracking step is only taken when the
controlled stop from where it ends stays inside every limit; otherwise the stage brakes along
that stop instead. Starting at rest inside the limits, every commanded state can therefore
always stop inside them, and so can an e-stop (braking harder, each joint stops in a shorter
distance).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from ruckig import InputParameter, Result, Ruckig, RuckigError, Synchronization, Trajectory

from app.robot import Robot
from app.teleop.motion.output_kernels import ACC, JERK, clipped, far, velocity_bounds
from app.teleop.motion.step_kernel import FOLLOW_ROWS, NEXT_A, NEXT_P, NEXT_V, PLANNED, follow_step
from app.teleop.motion.stop_kernels import END, PLAN_COLS, plan_state, stop_plan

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


class StopPlan:
    """A stop planned from a commanded state (`stop_kernels`' plan: each joint's phases from
    it), how long it lasts (s) and whether it stays inside every position limit."""

    def __init__(self, plan: np.ndarray, duration: float, inside: bool) -> None:
        self._plan, self.duration, self.inside = plan, duration, inside

    @property
    def end(self) -> np.ndarray:
        """The joints where it comes to rest (a new array)."""
        return self._plan[:, END].copy()

    def at_time(self, t: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Positions, velocities and accelerations t seconds into the stop (at rest after)."""
        out = np.empty((3, self._plan.shape[0]))
        plan_state(self._plan, max(t, 0.0), out)
        return out[0], out[1], out[2]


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
        self._estop_limits = self._kernel_limits.copy()  # an e-stop brakes harder
        self._estop_limits[ACC] = ESTOP_FRACTION * robot.max_acceleration
        self._estop_limits[JERK] = ESTOP_FRACTION * robot.max_jerk
        self._kernel_out = np.empty((2, self.dof))  # the kernels' answers, written in place
        self._zeros = np.zeros(self.dof)
        self._otg = Ruckig(self.dof)
        # Ruckig's inputs, their fixed parts set once (the step only sets what changes).
        self._track_input = InputParameter(self.dof)
        # Each joint tracks its own goal: synchronising them would slow every joint to the
        # slowest one's time and let a moving goal run ahead.
        self._track_input.synchronization = Synchronization.No
        self._track_input.max_acceleration = self._a.tolist()
        self._track_input.max_jerk = self._j.tolist()
        self._state = JointState.at_rest(robot.check_joints(joints, "joints"))
        self._stop: StopPlan | None = None  # the stop under way, followed from its start
        self._stop_elapsed = 0.0
        self._emergency = False
        # where a controlled stop now would end (None: not computed yet for this state)
        self._rest: np.ndarray | None = self._state.position
        # the controlled stop from a state, as last computed (a step's check computes it too)
        self._planned: tuple[JointState, StopPlan] | None = None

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
            self._rest = self.stop_trajectory().end
        return self._rest.copy()

    def stop_trajectory(self) -> StopPlan:
        """The controlled stop a stop begun now would follow (phase-synchronised where the
        joints move along one line, so along it; else time-synchronised, a curve): computed
        once per commanded state."""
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
            if trajectory is None:
                return self._brake(dt)
            candidate = _state_at(trajectory, dt)
            if self._far(candidate):  # no stop from it can reach a limit: no stop to check
                self._stop, self._state, self._rest = None, candidate, None
                return candidate
            stop = self._stop_from(candidate, emergency=False)
        else:  # the step and its stop in one compiled call
            candidate, stop = self._follow(goal, goal_velocity, goal_acceleration, dt)
        if not stop.inside:
            return self._brake(dt)
        self._stop, self._state = None, candidate
        self._rest, self._planned = stop.end, (candidate, stop)
        return candidate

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
        rest = np.clip(stop.end, self.robot.lower, self.robot.upper)
        if self._stop_elapsed >= stop.duration:
            self._state = JointState.at_rest(rest)
        else:
            self._state = JointState(*stop.at_time(self._stop_elapsed))
        self._rest = rest
        return self._state

    # ----- Ruckig's inputs -------------------------------------------------------------------
    def _goal(self, goal: np.ndarray) -> np.ndarray:
        """`goal` within the limits the stops aim inside (a new array)."""
        arr = np.ascontiguousarray(goal, dtype=float)
        inside = np.empty(self.dof)
        if arr.shape != (self.dof,) or not clipped(arr, self._kernel_limits, inside):
            raise MotionError(f"the goal must be {self.dof} finite numbers")
        return inside

    def _move_input(self, goal: np.ndarray) -> InputParameter:
        """Ruckig's input towards `goal` at rest: the time-optimal move there, the velocity
        limits capped where the arm is now so that it can stop from them before a limit."""
        inp, out = self._track_input, self._kernel_out
        velocity_bounds(self._state.position, self._kernel_limits, out)
        inp.target_position, inp.target_velocity = goal.tolist(), [0.0] * self.dof
        inp.max_velocity, inp.min_velocity = out[0].tolist(), out[1].tolist()
        state = self._state
        inp.current_position = state.position.tolist()
        inp.current_velocity = state.velocity.tolist()
        inp.current_acceleration = state.acceleration.tolist()
        return inp

    def _follow(self, goal: np.ndarray, goal_velocity: np.ndarray,
                goal_acceleration: np.ndarray | None, dt: float) -> tuple[JointState, StopPlan]:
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
        aim. Then each joint's time-optimal change to them, and the controlled stop from the
        new state."""
        speeding = self._zeros if goal_acceleration is None else goal_acceleration
        arrays = [np.ascontiguousarray(a, dtype=float) for a in (goal, goal_velocity, speeding)]
        for name, array in zip(_INPUTS, arrays, strict=True):
            if array.shape != (self.dof,):
                raise MotionError(f"{name} must be {self.dof} finite numbers")
        out, plan = np.empty((FOLLOW_ROWS, self.dof)), np.empty((self.dof, PLAN_COLS))
        state = self._state
        answer, duration, inside = follow_step(
            *arrays, state.position, state.velocity, state.acceleration, self._kernel_limits, dt,
            TRACKING_GAIN, out, plan)
        if answer != PLANNED:
            raise MotionError(f"{_INPUTS[answer]} must be {self.dof} finite numbers")
        return JointState(out[NEXT_P], out[NEXT_V], out[NEXT_A]), StopPlan(plan, duration, inside)

    def _stop_from(self, state: JointState, emergency: bool) -> StopPlan:
        """The stop from `state`, in one compiled call (`stop_kernels.stop_plan`): every joint
        at rest together at the operating limits, or each on its own at ESTOP_FRACTION of the
        maximum (`emergency`). Where the synchronised stop (slower for every joint but the
        slowest) would carry a joint past a limit, each joint stops on its own at the
        operating limits (the stop the velocity caps are sized for: still a valid stop, just
        not along the path)."""
        plan = np.empty((self.dof, PLAN_COLS))
        limits = self._estop_limits if emergency else self._kernel_limits
        duration, inside = stop_plan(state.position, state.velocity, state.acceleration, limits,
                                     not emergency, plan)
        return StopPlan(plan, duration, inside)

    def _calculate(self, inp: InputParameter) -> Trajectory | None:
        """Ruckig's trajectory for `inp`, or None where it finds none (it raises on some)."""
        trajectory = Trajectory(self.dof)
        try:
            result = self._otg.calculate(inp, trajectory)
        except (RuckigError, ValueError):  # ValueError: a result code the binding does not name
            return None
        return trajectory if result in (Result.Working, Result.Finished) else None

    def _far(self, start: JointState) -> bool:
        """The controlled stop from `start` cannot reach a position limit: each joint's own
        stop first brings its acceleration to zero (|a| / j, gaining at most a^2 / 2j of
        speed), then brakes (in at most v / a + a / j), so within the slowest joint's time at
        |v| + a^2 / 2j it cannot pass a limit; a synchronised stop that would is replaced by
        those (`stop_kernels.stop_plan`)."""
        return far(start.position, start.velocity, start.acceleration, self._kernel_limits)


def _state_at(trajectory: Trajectory, t: float) -> JointState:
    p, v, a = trajectory.at_time(max(t, 0.0))
    return JointState(np.array(p), np.array(v), np.array(a))
