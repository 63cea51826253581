"""Each motion limit alone (app/teleop/motion/limits): given one candidate step, the step it
allows. Expectations come from the oracle's FK and SVD and from the rules written out here, never
from the limit's own arithmetic."""

import math

import numpy as np
import pytest
from oracle import oracle_errors, oracle_fk, oracle_singular_values

from app.ik import IKResult
from app.pose import Target
from app.teleop.faults import Seams
from app.teleop.mapping import Command
from app.teleop.motion.limits import (
    BranchGuard,
    JointSpeedSlowDown,
    LagRule,
    Limit,
    Note,
    Step,
    StepContext,
    WorkspaceClamp,
    apply,
)
from app.teleop.motion.limits.singularity import SingularitySlowDown, scaled
from app.teleop.motion.outcome import Status
from app.teleop.motion.output import OPERATING_FRACTION, OutputStage
from app.teleop.motion.shaping import CommandShaper
from app.teleop.motion.solver import StepSolver
from app.teleop.records import TeleopConfig
from app.teleop.workspace import Workspace

DT = 1 / 60
TOLERANCES = (1e-4, 1e-3)
CONFIG = TeleopConfig()


def answer(robot, joints, branch="local"):
    """An IK answer at `joints`, as a solver would return it (both errors within tolerance)."""
    return IKResult(robot, np.asarray(joints, dtype=float), True, 0.0, 0.0, {}, 0, 0.0, "dpso",
                    branch)


def context(robot, joints, target=None, dt=DT, budget=5.0, solver=None):
    """A step context; the generous budget keeps the deadline out of the way."""
    joints = np.asarray(joints, dtype=float)
    target = target or Target.of_pose(oracle_fk(robot, joints))
    solver = solver or StepSolver(robot, TOLERANCES, budget, 1, Seams())
    return StepContext(robot, joints, target, joints, dt, solver, OutputStage(robot, joints))


class NoSolves:
    """A step solver whose deadline has passed: a limit must not solve with it."""

    def out_of_time(self):
        return True

    def local(self, *_args):
        raise AssertionError("solved past the step's deadline")


# ----- the workspace clamp -----------------------------------------------------------------------
WORKSPACE = Workspace(radius=2.0, z_min=-3.0, z_max=1.0)


@pytest.mark.parametrize(("position", "expected"), [
    ((3.0, 4.0, 0.0), (1.2, 1.6, 0.0)),  # radius 5 -> 2 along the same direction
    ((0.5, -0.5, 2.5), (0.5, -0.5, 1.0)),  # above the top
    ((0.0, -4.0, -7.0), (0.0, -2.0, -3.0)),  # outside and below
])
def test_workspace_clamp_pulls_the_target_onto_the_cylinder(robot, position, expected):
    rotation = np.eye(3)
    step = WorkspaceClamp(WORKSPACE).apply(Step(Target(np.array(position), rotation)),
                                           context(robot, robot.home))
    np.testing.assert_allclose(step.target.position, expected, atol=1e-12)
    np.testing.assert_array_equal(step.target.rotation, rotation)
    assert [n.status for n in step.notes] == ["workspace_limit"]
    assert step.refusal is None


def test_workspace_clamp_leaves_a_target_inside_alone(robot):
    inside = Target(np.array([1.0, -1.0, 0.5]), np.eye(3))
    step = WorkspaceClamp(WORKSPACE).apply(Step(inside), context(robot, robot.home))
    np.testing.assert_array_equal(step.target.position, inside.position)
    assert step.notes == () and step.status().name == "moving"


def test_workspace_clamp_refuses_a_solved_step(robot):
    solved = Step(Target(np.zeros(3)), answer(robot, robot.home))
    with pytest.raises(ValueError, match="before it is solved"):
        WorkspaceClamp(WORKSPACE).apply(solved, context(robot, robot.home))


# ----- the branch guard and the lag rule ---------------------------------------------------------
def far_joints(robot, seconds):
    """The home joints with the fastest-to-move joint `seconds` away at its speed limit."""
    q = np.array(robot.home, dtype=float)
    q[1] += seconds * robot.max_velocity[1]
    return q


def test_branch_guard_passes_a_local_answer_however_far(robot):
    ctx = context(robot, robot.home)
    step = Step(ctx.target, answer(robot, far_joints(robot, 2.0), "local"))
    assert BranchGuard(0.25).apply(step, ctx) is step


def joints_in_time(robot, seconds):
    """The home joints with the shoulder `seconds` away along a jerk-limited move from rest to
    rest: d = J t^3 / 32 while neither the acceleration nor the speed limit is reached (J the
    operating jerk limit; t <= 0.4 s here)."""
    q = np.array(robot.home, dtype=float)
    jerk = OPERATING_FRACTION * robot.max_jerk[1]
    assert jerk * seconds / 4 <= OPERATING_FRACTION * robot.max_acceleration[1]
    q[1] += jerk * seconds ** 3 / 32
    return q


def test_branch_guard_refuses_another_branch_beyond_its_jump(robot):
    """The jump is judged along the arm's jerk-limited trajectory, from rest here."""
    ctx = context(robot, robot.home)
    near = Step(ctx.target, answer(robot, joints_in_time(robot, 0.2), "global"))
    assert BranchGuard(0.25).apply(near, ctx).refusal is None
    far = Step(ctx.target, answer(robot, joints_in_time(robot, 0.4), "global"))
    refused = BranchGuard(0.25).apply(far, ctx)
    assert refused.refusal.name == "unreachable"
    assert "another branch (0.4 s further along the arm's trajectory)" in refused.refusal.message


@pytest.mark.parametrize(("steps", "dt", "allowed"), [
    (1.05, DT, True), (1.15, DT, False),
    (1.05, 0.0, True), (1.15, 0.0, False),  # a zero-length step counts as 1 ms
])
def test_lag_rule_allows_what_the_arm_reaches_within_its_steps(robot, steps, dt, allowed):
    ctx = context(robot, robot.home, dt=dt)
    step = Step(ctx.target, answer(robot, far_joints(robot, steps * max(dt, 1e-3))))
    judged = LagRule(1.1).apply(step, ctx)
    assert (judged.refusal is None) is allowed
    if not allowed:
        assert judged.refusal.name == "unreachable" and "cannot follow" in judged.refusal.message


# ----- the joint speed slow-down -----------------------------------------------------------------
def test_joint_speed_slow_down_leaves_a_step_within_the_limits(robot):
    ctx = context(robot, robot.home, solver=NoSolves())
    step = Step(ctx.target, answer(robot, far_joints(robot, 0.9 * DT)))
    assert JointSpeedSlowDown().apply(step, ctx) is step


def test_joint_speed_slow_down_shortens_the_step_along_the_commanded_path(robot):
    q0 = np.array(robot.home, dtype=float)
    ctx = context(robot, q0)
    T0 = oracle_fk(robot, q0)
    proposed = Target(T0[:3, 3] + [0.05, 0.0, 0.0], T0[:3, :3].copy())  # 3 m/s: too fast
    first = ctx.solver.solve(proposed, q0)
    assert first.reached and np.max(np.abs(first.joints - q0) / robot.max_velocity) > DT
    step = JointSpeedSlowDown().apply(Step(proposed, first), ctx)
    assert [n.status for n in step.notes] == ["joint_speed_limit"]
    # On the segment from the previous target to the proposed one, short of it.
    moved = step.target.position - T0[:3, 3]
    assert 0 < moved[0] < 0.05 and np.allclose(moved[1:], 0.0, atol=1e-12)
    np.testing.assert_allclose(step.target.rotation, T0[:3, :3], atol=1e-12)
    # Its answer is on the target, and within one step at the joint speed limits.
    assert max(oracle_errors(robot, step.answer.joints, step.target.position,
                             step.target.rotation)) <= TOLERANCES[1]
    assert np.all(np.abs(step.answer.joints - q0) <= robot.max_velocity * DT + 1e-12)


def test_joint_speed_slow_down_past_the_deadline_says_so_and_keeps_the_step(robot):
    ctx = context(robot, robot.home, solver=NoSolves())
    step = Step(ctx.target, answer(robot, far_joints(robot, 3 * DT)))
    slowed = JointSpeedSlowDown().apply(step, ctx)
    assert slowed.answer is step.answer and slowed.target is step.target
    assert slowed.status().name == "joint_speed_limit"


# ----- the singularity slow-down -----------------------------------------------------------------
def band_scale(now):
    """TeleopConfig's band written out: linear from 1 at `slow` to `floor` at `stop`."""
    c = CONFIG
    if now <= c.singularity_stop:
        return c.singularity_floor
    return c.singularity_floor + (1 - c.singularity_floor) * (now - c.singularity_stop) / (
        c.singularity_slow - c.singularity_stop)


def singularity_limit():
    c = CONFIG
    return SingularitySlowDown(c.singularity_slow, c.singularity_stop, c.singularity_floor)


@pytest.mark.parametrize(("now", "after", "expected"), [
    (0.05, 0.04, band_scale(0.05)),
    (0.01, 0.005, CONFIG.singularity_floor),  # below `stop`: held at the floor
    (0.09, 0.07, 1.0),  # the step starts outside the band
    (0.05, 0.06, 1.0),  # away from the singularity
])
def test_singularity_scale_follows_the_band(now, after, expected):
    assert singularity_limit().scale(now, after) == pytest.approx(expected, rel=1e-12)


def near_singular(robot, gap):
    """Joints on this arm's th3 = 0 plane with th4 + th5 = gap (the surface is gap = 0)."""
    return np.array([5.0, 0.0, 0.0, 0.4, gap - 0.4, 0.0])


def test_singularity_slow_down_scales_the_stick_towards_the_surface(robot):
    """Rate mode's shaper aims at the band's scale of a twist that takes the joints towards the
    surface (the slow-down scales the stick before the ramp, so the ramp follows it), and the
    status names the scale."""
    q0 = near_singular(robot, 0.1)
    now = oracle_singular_values(robot, q0)[-1]
    assert CONFIG.singularity_stop < now < CONFIG.singularity_slow
    joint_step = near_singular(robot, 0.099) - q0  # th5 decreasing: towards the surface
    assert oracle_singular_values(robot, q0 + joint_step)[-1] < now
    slow_down = singularity_limit()
    assert slow_down.twist_scale(robot, q0, joint_step) == pytest.approx(band_scale(now), rel=1e-6)
    twist = robot.jacobian(q0) @ (joint_step / DT)
    shaper = CommandShaper(robot, slow_down)
    stick = Command(linear=twist[:3], angular=twist[3:])
    for _ in range(600):  # the joints held at q0: the ramp settles on its aim
        shaped = shaper.step(stick, q0, DT)
    assert shaper.singular_scale == pytest.approx(band_scale(now), rel=1e-6)
    aimed = np.concatenate([shaped.linear, shaped.angular])
    # along the stick, at the scale (or less, where a joint's speed headroom asks for less)
    np.testing.assert_allclose(aimed / np.linalg.norm(aimed), twist / np.linalg.norm(twist),
                               atol=1e-9)
    assert np.linalg.norm(aimed) <= band_scale(now) * np.linalg.norm(twist) * (1 + 1e-9)
    status = scaled(now, band_scale(now))
    assert status.name == "singularity"
    assert f"speed scaled to {100 * band_scale(now):.0f} %" in status.message


def test_singularity_slow_down_never_scales_a_step_away_from_the_surface(robot):
    q0 = near_singular(robot, 0.05)
    away = near_singular(robot, 0.06) - q0
    assert oracle_singular_values(robot, q0 + away)[-1] > oracle_singular_values(robot, q0)[-1]
    assert singularity_limit().twist_scale(robot, q0, away) == 1.0


# ----- the interface -----------------------------------------------------------------------------
class Refuses(Limit):
    def apply(self, step, ctx):
        return step.refused(CANNOT)


class MustNotRun(Limit):
    def apply(self, step, ctx):
        raise AssertionError("a limit ran after a refusal")


CANNOT = Status("unreachable", "no")


def test_a_refusal_ends_the_limits(robot):
    ctx = context(robot, robot.home, solver=NoSolves())
    step = apply((Refuses(), MustNotRun()), Step(ctx.target, answer(robot, robot.home)), ctx)
    assert step.refusal == CANNOT


@pytest.mark.parametrize(("notes", "status"), [
    (("workspace_limit", "joint_speed_limit", "singularity"), "singularity"),
    (("workspace_limit", "joint_speed_limit"), "joint_speed_limit"),
    (("workspace_limit",), "workspace_limit"),
    ((), "moving"),
])
def test_a_steps_status_comes_from_its_notes_in_precedence(robot, notes, status):
    step = Step(Target(np.zeros(3)), answer(robot, robot.home),
                notes=tuple(Note(n, n.upper()) for n in notes))
    said = step.status()
    assert said.name == status and said.message == ("" if status == "moving" else status.upper())


# ----- the step's one deadline -------------------------------------------------------------------
def test_the_steps_solves_share_one_deadline_and_sum_their_time(robot):
    solver = StepSolver(robot, TOLERANCES, 0.0, 1, Seams())
    assert solver.out_of_time()
    T = oracle_fk(robot, np.array(robot.home))
    a = solver.solve(Target(T[:3, 3] + [0.01, 0, 0], T[:3, :3].copy()), np.array(robot.home))
    b = solver.solve(Target(T[:3, 3] + [0, 0.01, 0], T[:3, :3].copy()), np.array(robot.home))
    assert solver.solve_time_ms == pytest.approx(a.solve_time_ms + b.solve_time_ms, rel=1e-12)
    assert not StepSolver(robot, TOLERANCES, 60.0, 1, Seams()).out_of_time()


def test_a_local_solve_with_position_priority_takes_the_orientation_reached(robot):
    q0 = np.array(robot.home, dtype=float)
    solver = StepSolver(robot, TOLERANCES, 0.05, 1, Seams())
    T = oracle_fk(robot, q0)
    turned = T[:3, :3] @ np.array([[1, 0, 0], [0, math.cos(3), -math.sin(3)],
                                   [0, math.sin(3), math.cos(3)]])
    target, result = solver.local(Target(T[:3, 3] + [0.001, 0, 0], turned), q0, "position")
    assert result is not None and result.branch == "local"
    np.testing.assert_allclose(target.rotation, oracle_fk(robot, result.joints)[:3, :3],
                               atol=1e-9)
    assert oracle_errors(robot, result.joints, target.position)[0] <= TOLERANCES[0]
