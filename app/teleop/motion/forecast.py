"""The output stage's motion forecast apart from the session's stage: what the cell's avoidance
judges instead of a straight joint line to the goal.

The arm follows the jerk-limited output stage (`motion.output`), not the goal: it lags a moving
goal, brakes at its acceleration limits (so it can carry past a goal that stops sooner than it
can), and travels to an absolute goal along each joint's own time-optimal profile. A `Forecast`
is a second stage that starts from the session's commanded state and answers, without touching
the session's stage:
- `stop_after`: the joints along the controlled stop from the commanded state one step on,
  to its rest (along the straight joint line where the stop is phase-synchronised, else a
  curve), sampled as `path` is;
- `path`: the joints along the trajectory to a goal at rest, sampled closely enough that the
  straight pieces between them are what the sweep checks.
`FeedForward` is rate mode's feed-forward to the stage, the session's and the forecast's alike.
"""

from __future__ import annotations

import numpy as np
from ruckig import Trajectory

from app.pose import Target, rotation_log
from app.robot import Robot
from app.teleop.motion.output import JointState, OutputStage, StopPlan

PIECE_SECONDS = 0.02  # s of a trajectory between two samples of `path` and of a stop
MAX_PIECES = 64  # samples of the longest trajectory (a long move is sampled more coarsely)


def goal_velocity(robot: Robot, start: Target, end: Target, goal: np.ndarray, dt: float
                  ) -> np.ndarray | None:
    """Rate mode: the joint velocities of the target's motion from `start` to `end` in `dt`
    (its twist through the Jacobian at the goal), the output stage's feed-forward; None for a
    target that stood still (the arm then comes to rest at the goal)."""
    twist = np.concatenate([end.position - start.position,
                            rotation_log(end.rotation @ start.rotation.T)]) / max(dt, 1e-3)
    if not twist.any():
        return None
    return np.linalg.lstsq(robot.jacobian(goal), twist, rcond=1e-6)[0]


class FeedForward:
    """Rate mode's feed-forward to the output stage: the goal's joint velocities of a step and
    their change since the step before. The session advances it (`last`); the avoidance reads
    it to forecast the very step the session will command."""

    def __init__(self, robot: Robot) -> None:
        self.robot = robot
        self.last: np.ndarray | None = None  # the goal's joint velocities at the step before

    def of(self, start: Target, end: Target, goal: np.ndarray, dt: float
           ) -> tuple[np.ndarray | None, np.ndarray | None]:
        """The goal's velocity for a target step from `start` to `end` (None: it stood still)
        and its acceleration (None: no velocity now or at the step before)."""
        velocity = goal_velocity(self.robot, start, end, goal, dt)
        speeding = None if velocity is None or self.last is None else \
            (velocity - self.last) / max(dt, 1e-3)
        return velocity, speeding


class Forecast:
    """A second output stage, set to the session's commanded state for each question (the
    limits are the same: built for the same robot with the same operating fraction)."""

    def __init__(self, robot: Robot) -> None:
        self._stage = OutputStage(robot, robot.home)

    def start_at(self, state: JointState) -> OutputStage:
        """The forecast's stage, at another stage's commanded `state` (no stop under way)."""
        self._stage.restart(state)
        return self._stage

    def stop_after(self, state: JointState, goal: np.ndarray, velocity: np.ndarray | None,
                   dt: float, acceleration: np.ndarray | None = None) -> list[np.ndarray]:
        """The joints along the controlled stop from the state `track` would command from
        `state`: from that state to the stop's rest."""
        stage = self.start_at(state)
        after = stage.track(goal, velocity, dt, acceleration)
        return _sampled(stage.stop_trajectory(), after.position)

    def path(self, state: JointState, goal: np.ndarray) -> list[np.ndarray] | None:
        """The joints along the trajectory from `state` to `goal` at rest, from its start to its
        end (None: the stage finds none)."""
        trajectory = self.start_at(state).trajectory_to(goal)
        return None if trajectory is None else _sampled(trajectory, state.position)


def _sampled(trajectory: Trajectory | StopPlan, start: np.ndarray) -> list[np.ndarray]:
    """The joints along `trajectory` from `start`, PIECE_SECONDS apart (at most MAX_PIECES),
    its end included: close enough that the straight pieces between them are what a sweep
    checks."""
    duration = float(trajectory.duration)
    pieces = int(min(max(np.ceil(duration / PIECE_SECONDS), 1), MAX_PIECES))
    return [start, *(np.array(trajectory.at_time(t)[0])
                     for t in np.linspace(0.0, duration, pieces + 1)[1:])]
