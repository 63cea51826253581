"""Each mode's policy: what one control step asks of the arm, as an `Outcome`.

A policy reads the step (`StepContext`) and the status memory and changes neither: the session
applies its outcome. Rate mode moves the target by the stick's velocity, on the arm's branch,
under the limits; absolute mode puts the target where the sticks point and lets the arm travel
there at its joint speed limits (it may change branch); home sends the arm to its home joints.
Where the asked orientation is out of reach both keep the position first (status
`orientation_limited`).
"""

from __future__ import annotations

import math
from abc import ABC, abstractmethod
from dataclasses import replace

import numpy as np

from app.pose import Target, matrix_to_rpy, rotation_exp, rpy_to_matrix
from app.robot import Robot
from app.teleop.mapping import Command
from app.teleop.motion.hysteresis import StatusMemory
from app.teleop.motion.limits import Limit, Step, StepContext, WorkspaceClamp, apply
from app.teleop.motion.outcome import Outcome, Status
from app.teleop.workspace import Workspace

# Absolute mode's right stick, [-1, 1] on each axis: yaw turns half a turn either way, and pitch
# stops short of a quarter turn, where roll-pitch-yaw angles are singular (roll and yaw become
# one turn): at full deflection it reaches PITCH_REACH of pi/2.
PITCH_REACH = 0.99
YAW_RANGE = math.pi  # rad at full deflection
BRANCH_GAIN = 0.05  # rad: absolute mode moves to another branch for this much closer orientation
HOMING = Status("homing", "homing at the joint speed limits")
OUTSIDE = Status("unreachable", "target outside the reachable workspace: held at the last "
                                "reachable pose")
ORIENTATION_STOPPED = Status("orientation_limited", "orientation stopped at the closest one the "
                                                    "arm reaches here: the position still "
                                                    "follows the stick")
POINT_OUTSIDE = Status("unreachable", "point outside the reachable workspace: held at the last one")


class TargetPolicy(ABC):
    """A mode that moves the target: the proposal, clamped into the workspace, then solved."""

    def __init__(self, workspace: Workspace) -> None:
        self.clamp = WorkspaceClamp(workspace)

    @abstractmethod
    def propose(self, cmd: Command, target: Target, dt: float) -> Target:
        """The target `cmd` asks for, from `target`, before any limit."""

    @abstractmethod
    def move(self, proposed: Step, ctx: StepContext, memory: StatusMemory) -> Outcome:
        """The outcome of a step towards a new (clamped) target."""

    def proposal(self, cmd: Command, target: Target, dt: float) -> Step:
        return self.clamp.clamped(Step(self.propose(cmd, target, dt)))

    def step(self, cmd: Command, ctx: StepContext, memory: StatusMemory) -> Outcome:
        proposed = self.proposal(cmd, ctx.target, ctx.dt)
        if np.array_equal(proposed.target.position, ctx.target.position) \
                and np.array_equal(proposed.target.rotation, ctx.target.rotation):
            return Outcome(ctx.goal, ctx.target, memory.standing())
        return self.move(proposed, ctx, memory)


class RatePolicy(TargetPolicy):
    """The pose step on the arm's branch, slowed near singularities and to the joint speed
    limits; when the step's orientation is out of reach, the position step with the orientation
    stopped at the closest reachable one; else the target is held. While orientation-limited the
    position priority solves first: it answers a reachable pose as the pose solve does, and an
    unreachable one without spending the pose solve's budget."""

    def __init__(self, workspace: Workspace, pose_limits: tuple[Limit, ...],
                 position_limits: tuple[Limit, ...]) -> None:
        """`pose_limits` judge the pose step, `position_limits` the position-priority step."""
        super().__init__(workspace)
        self.pose_limits, self.position_limits = pose_limits, position_limits

    def propose(self, cmd: Command, target: Target, dt: float) -> Target:
        return Target(target.position + cmd.linear * dt,
                      rotation_exp(cmd.angular * dt) @ target.rotation)

    def move(self, proposed: Step, ctx: StepContext, memory: StatusMemory) -> Outcome:
        limiting = memory.orientation.active
        solver, joints = ctx.solver, ctx.joints
        result = solver.solve(proposed.target, joints, "position" if limiting else "pose")
        pose = None
        if result.reached:
            pose = apply(self.pose_limits, replace(proposed, answer=result), ctx)
            if pose.refusal is None:
                return Outcome(pose.solved.joints, pose.target, pose.status())
        limited = result if limiting else solver.solve(proposed.target, joints, "position")
        position = None
        if limited.position_reached:
            closest = Target(proposed.target.position, limited.pose[:3, :3].copy())
            position = apply(self.position_limits, Step(closest, limited, "position"), ctx)
            if position.refusal is None:
                return Outcome(position.solved.joints, position.target, ORIENTATION_STOPPED)
        # Held: why the pose answer was refused, else why the position answer was, else neither.
        refusal = next((s.refusal for s in (pose, position) if s is not None), None)
        return Outcome(ctx.goal, ctx.target, refusal or OUTSIDE, refused=True)


class AbsolutePolicy(TargetPolicy):
    """The point always (position priority, on the arm's branch while the point is reachable
    from it), the asked orientation as closely as the arm allows there: when another branch turns
    the tool BRANCH_GAIN closer (a cold solve), the arm goes there, at its joint speed limits, as
    it goes anywhere the stick points."""

    def propose(self, cmd: Command, target: Target, dt: float) -> Target:
        if cmd.absolute_xy is None or cmd.absolute_rpy is None:
            raise ValueError("absolute mode needs an absolute command (the sticks' positions)")
        position = self.clamp.workspace.absolute_point(cmd.absolute_xy, target.position[2])
        roll = matrix_to_rpy(target.rotation)[0]
        pitch, yaw = cmd.absolute_rpy
        return Target(position, rpy_to_matrix([roll, pitch * math.pi / 2 * PITCH_REACH,
                                                yaw * YAW_RANGE]))

    def move(self, proposed: Step, ctx: StepContext, memory: StatusMemory) -> Outcome:
        solver = ctx.solver
        result = solver.solve(proposed.target, ctx.joints, "position")
        if not result.reached and not solver.out_of_time():  # else the next step looks wider
            wider = solver.solve(proposed.target, None, "position")
            if wider.position_reached and (not result.position_reached or wider.orientation_error
                                           < result.orientation_error - BRANCH_GAIN):
                result = wider
        if not result.position_reached:
            return Outcome(ctx.goal, ctx.target, POINT_OUTSIDE, refused=True)
        if result.reached:
            return Outcome(result.joints, proposed.target,
                           replace(proposed, answer=result).status())
        left = result.orientation_error
        return Outcome(result.joints, proposed.target, Status("orientation_limited", (
            f"orientation {math.degrees(left):.0f} deg ({left:.3f} rad) from the asked one: the "
            "closest the arm reaches at this point")))


class HomePolicy:
    """The home joints, at the joint speed limits (the session says "at home" on arrival)."""

    def __init__(self, robot: Robot) -> None:
        self.robot = robot

    def step(self) -> Outcome:
        goal = np.array(self.robot.home)
        return Outcome(goal, Target.of_pose(self.robot.fk(goal)), HOMING)
