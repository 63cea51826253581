"""One interface for every motion limit (mink's `mink/limits/` is the model: one base, one class
per limit), and the candidate step they act on.

A `Step` is what a policy proposes: a target and, once solved, its IK answer. Each `Limit` takes
the step proposed so far and returns the step it allows: the same one, a shorter one along the
commanded path (solved again through `ctx.solver`, within the control step's one deadline), or
the same one refused. `apply` runs limits in order and stops at the first refusal. A limit that
changed the step leaves a `Note` on it; the step's status comes from its notes.

Where the next limits go, without changing this interface (the session lists the limits of
each rate step in order):
- collision clearance (issue 18): a speed scale from the minimum distance to obstacles, applied
  like the singularity slow-down's to the stick before the command shaping (`motion.shaping`:
  a step shortened after the ramp changes the target's speed at once, and a jerk-limited arm
  falls behind it), with a status of its own.
The jerk-limited output stage (issue 17, `motion.output`) sits after every limit, between the
step's goal and the arm; the limits read it through `ctx.motion`: the branch guard judges the
time the arm's trajectory really needs to reach an answer, the lag rule how far an answer leads
the commanded state.
"""

from __future__ import annotations

from abc import ABC, abstractmethod
from dataclasses import dataclass, replace

import numpy as np

from app import ik
from app.pose import Target
from app.robot import Robot
from app.teleop.motion.outcome import MOVING, Status
from app.teleop.motion.output import OutputStage
from app.teleop.motion.solver import StepSolver

# The status a step's notes give: the first of these it carries (else "moving").
PRECEDENCE = ("singularity", "joint_speed_limit", "workspace_limit")


@dataclass(frozen=True)
class Note:
    """What a limit did to a step: the status it gives it, and what the operator is told."""

    status: str
    text: str = ""

    def message(self, answer: ik.IKResult) -> str:
        """The message, said of the answer the step ends with (after every later limit)."""
        return self.text


@dataclass(frozen=True)
class Step:
    """A candidate step of the target, and its IK answer (None only before the solve)."""

    target: Target
    answer: ik.IKResult | None = None
    priority: str = "pose"  # what the solve of a shortened step must still meet
    notes: tuple[Note, ...] = ()
    refusal: Status | None = None  # why the step may not be taken at all

    @property
    def solved(self) -> ik.IKResult:
        if self.answer is None:
            raise ValueError("this step has no IK answer yet: solve it before limiting it")
        return self.answer

    def noted(self, note: Note, **changes: object) -> Step:
        return replace(self, notes=(*self.notes, note), **changes)

    def refused(self, status: Status) -> Step:
        return replace(self, refusal=status)

    def status(self) -> Status:
        """The status of this step taken: its notes' first by PRECEDENCE, else "moving"."""
        for name in PRECEDENCE:
            for note in self.notes:
                if note.status == name:
                    return Status(name, note.message(self.solved))
        return MOVING


@dataclass(frozen=True)
class StepContext:
    """What every limit of one control step may read.

    Args:
        robot: the arm (its joint speed limits, its singularity measure).
        joints: the measured joints at the start of the step (rad).
        target: the target before this step (shortened steps lie between it and the proposal).
        goal: the joints the arm was stepping towards before this step (rad).
        dt: the step's length (s).
        solver: the step's solver (its one deadline).
        motion: the output stage (the commanded state and the trajectory the arm follows).
    """

    robot: Robot
    joints: np.ndarray
    target: Target
    goal: np.ndarray
    dt: float
    solver: StepSolver
    motion: OutputStage

    def arrival(self, answer: ik.IKResult) -> float:
        """Seconds the jerk-limited trajectory from the commanded state needs to reach the
        answer (and rest there)."""
        return self.motion.time_to(answer.joints)

    def lead(self, answer: ik.IKResult) -> float:
        """Seconds at the joint speed limits the answer is ahead of the commanded state (where
        the output stage has the arm now): how far the target has run ahead of the arm."""
        ahead = np.abs(answer.joints - self.motion.state.position) / self.robot.max_velocity
        return float(ahead.max())

    def travel(self, answer: ik.IKResult) -> float:
        """Seconds the answer adds to the arm's trajectory, beyond reaching the previous goal."""
        return max(self.arrival(answer) - self.motion.time_to(self.goal), 0.0)

    def steps_away(self, answer: ik.IKResult) -> float:
        """The step's joint speeds over their limits: how many control steps of `dt` at the
        joint speed limits the answer is from the previous goal."""
        speed = np.abs(answer.joints - self.goal) / self.robot.max_velocity
        return float(np.max(speed)) / max(self.dt, 1e-3)

    def toward(self, step: Step, fraction: float) -> tuple[Target, ik.IKResult | None]:
        """`fraction` of the way from the previous target to the step's, solved on the arm's
        branch with the step's priority (None: no such answer there)."""
        return self.solver.local(self.target.toward(step.target, fraction), self.joints,
                                 step.priority)


class Limit(ABC):
    """One motion limit."""

    @abstractmethod
    def apply(self, step: Step, ctx: StepContext) -> Step:
        """The step this limit allows of `step` (never a refused one)."""


def apply(limits: tuple[Limit, ...], step: Step, ctx: StepContext) -> Step:
    """The step every limit allows, in order; a refusal ends it."""
    for limit in limits:
        step = limit.apply(step, ctx)
        if step.refusal is not None:
            break
    return step
