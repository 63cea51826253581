"""The jerk-limited output stage: every commanded step within the joints' velocity, acceleration
and jerk limits (by divided differences of the commanded positions, not Ruckig's own figures), no
position limit passed, stops at rest, and the stopping figures equal a simulated stop."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from ruckig import ControlInterface, InputParameter, Result, Ruckig, Synchronization, Trajectory

from app.robot import Robot, paper_robot
from app.teleop.motion.output import (
    OPERATING_FRACTION,
    TRACKING_GAIN,
    MotionError,
    OutputStage,
    braking,
    stopping_figures,
)
from app.teleop.motion.output_kernels import (
    LOWER,
    UPPER,
    braking_speed,
    follow_targets,
    velocity_change,
)

ROBOT = paper_robot()
SLACK = 1e-6  # relative, for rounding in the divided differences


def divided_differences(times: np.ndarray, positions: np.ndarray) -> list[np.ndarray]:
    """n! times the n-th divided differences, n = 1..3: each is the n-th derivative of the
    commanded path at some instant in its span, so it is bounded as that derivative is."""
    out, table = [], positions
    for n in (1, 2, 3):
        table = (table[1:] - table[:-1]) / (times[n:] - times[:-n])[:, None]
        out.append(table * [1, 1, 2, 6][n])
    return out


def assert_within_limits(robot: Robot, times: list[float], positions: list[np.ndarray],
                         fraction: float = 1.0) -> None:
    t, q = np.array(times), np.array(positions)
    assert np.all(q >= robot.lower) and np.all(q <= robot.upper), "a position limit was passed"
    bounds = (robot.max_velocity, fraction * robot.max_acceleration, fraction * robot.max_jerk)
    for name, diff, bound in zip(("velocity", "acceleration", "jerk"), divided_differences(t, q),
                                 bounds, strict=True):
        worst = np.max(np.abs(diff) / bound)
        assert worst <= 1 + SLACK, f"{name} at {worst:.4f} x its limit"


def random_goals(rng: np.random.Generator, n: int) -> list[tuple[np.ndarray, np.ndarray | None]]:
    """A wandering goal (as a stick moves it) with jumps, and goals beyond the limits."""
    span = ROBOT.upper - ROBOT.lower
    goal = rng.uniform(ROBOT.lower, ROBOT.upper)
    out = []
    for _ in range(n):
        kind = rng.random()
        if kind < 0.05:
            goal = rng.uniform(ROBOT.lower - 0.2 * span, ROBOT.upper + 0.2 * span)
        else:
            goal = goal + rng.normal(scale=0.01, size=ROBOT.dof) * span
        velocity = rng.normal(size=ROBOT.dof) * ROBOT.max_velocity if rng.random() < 0.5 else None
        out.append((goal.copy(), velocity))
    return out


@settings(max_examples=40, deadline=None)
@given(seed=st.integers(0, 2 ** 32 - 1), steps=st.integers(20, 300),
       stop_at=st.floats(0.0, 1.0), estop=st.booleans(), resume=st.booleans())
def test_every_step_within_limits_and_stops_end_at_rest(seed: int, steps: int, stop_at: float,
                                                        estop: bool, resume: bool) -> None:
    rng = np.random.default_rng(seed)
    stage = OutputStage(ROBOT, ROBOT.home)
    times, positions, t = [0.0], [stage.state.position], 0.0
    stop_step = int(stop_at * steps)
    for i, (goal, velocity) in enumerate(random_goals(rng, steps)):
        dt = float(rng.uniform(0.004, 0.05))
        stopping = stop_step <= i < stop_step + steps // 2 or (estop and i >= stop_step)
        if stopping:
            state = stage.stop(dt, emergency=estop)
        elif resume or i < stop_step:
            state = stage.track(goal, velocity, dt)
        else:
            state = stage.stop(dt)
        t += dt
        times.append(t)
        positions.append(state.position)
    # Without an e-stop no step asks more than the operating limits; with one, the maximum.
    assert_within_limits(ROBOT, times, positions, 1.0 if estop else OPERATING_FRACTION)
    for _ in range(400):  # every stop ends at rest within a few seconds, and holds
        state = stage.stop(0.02, emergency=estop)
    assert state.resting and not stage.stopping
    assert np.array_equal(stage.stop(0.02).position, state.position)


@settings(max_examples=20, deadline=None)
@given(seed=st.integers(0, 2 ** 32 - 1))
def test_a_goal_beyond_a_limit_is_approached_without_passing_it(seed: int) -> None:
    """Full speed towards a limit: the velocity cap brakes in time (a goal past the limit, and
    the goal's velocity still pushing)."""
    rng = np.random.default_rng(seed)
    stage = OutputStage(ROBOT, rng.uniform(ROBOT.lower, ROBOT.upper))
    toward = np.where(rng.random(ROBOT.dof) < 0.5, ROBOT.upper + 1.0, ROBOT.lower - 1.0)
    push = np.sign(toward - stage.state.position) * ROBOT.max_velocity
    times, positions, t = [0.0], [stage.state.position], 0.0
    for _ in range(1200):
        dt = float(rng.uniform(0.004, 0.05))
        t += dt
        times.append(t)
        positions.append(stage.track(toward, push, dt).position)
    assert_within_limits(ROBOT, times, positions, OPERATING_FRACTION)
    near = np.where(toward > ROBOT.upper, ROBOT.upper, ROBOT.lower)
    assert np.allclose(positions[-1], near, atol=1e-3)  # it does get there


def test_braking_speed_inverts_braking() -> None:
    v = np.linspace(0.0, 3.0, 61)
    a, j = np.full_like(v, 2.0), np.full_like(v, 10.0)  # a^2 / j = 0.4: both profiles
    _, distance = braking(v, a, j)
    assert np.allclose([braking_speed(*args) for args in zip(distance, a, j, strict=True)], v)


@pytest.mark.parametrize("emergency", [False, True])
@pytest.mark.parametrize("joint", range(ROBOT.dof))
def test_stopping_figures_equal_a_simulated_stop(joint: int, emergency: bool) -> None:
    """One joint at full speed, then a stop through the stage: its time and distance are the
    figures `GET /robot` serves, within one step."""
    dt, v = 0.01, ROBOT.max_velocity[joint]
    start = np.array(ROBOT.home)
    start[joint] = ROBOT.lower[joint] + 1e-3
    stage = OutputStage(ROBOT, start)
    far = start.copy()
    far[joint] = ROBOT.upper[joint]
    velocity = np.zeros(ROBOT.dof)
    velocity[joint] = v
    while abs(stage.state.velocity[joint] - v) > 1e-9 or abs(stage.state.acceleration[joint]) > 1e-9:
        stage.track(far, velocity, dt)
    begin, steps = stage.state.position[joint], 0
    while True:
        state = stage.stop(dt, emergency=emergency)
        steps += 1
        if state.resting:
            break
    figures = stopping_figures(ROBOT)[joint]
    expected_time = figures.estop_time if emergency else figures.controlled_time
    expected_distance = figures.estop_distance if emergency else figures.controlled_distance
    assert abs(steps * dt - expected_time) <= dt
    assert abs((state.position[joint] - begin) - expected_distance) <= v * dt
    assert figures.estop_time < figures.controlled_time  # the e-stop really stops sooner


def test_the_ghost_is_where_a_stop_now_comes_to_rest() -> None:
    stage = OutputStage(ROBOT, ROBOT.home)
    goal = np.add(ROBOT.home, [1.0, 1.0, -1.0, 0.5, -0.5, 1.0])
    for _ in range(20):
        stage.track(goal, None, 0.02)
    ghost = stage.rest_joints()
    assert not np.allclose(ghost, stage.state.position)
    for _ in range(300):
        state = stage.stop(0.02)
    assert np.allclose(state.position, ghost, atol=1e-9)


def test_time_to_is_the_trajectory_the_arm_follows() -> None:
    """From rest a goal takes longer than at the joint speed limits, and tracking reaches it in
    that time."""
    stage = OutputStage(ROBOT, ROBOT.home)
    goal = np.add(ROBOT.home, [0.0, 0.3, 0.0, 0.0, 0.0, 0.0])
    seconds = stage.time_to(goal)
    assert seconds > 0.3 / ROBOT.max_velocity[1]
    steps = round(seconds / 0.01)
    for _ in range(steps):
        state = stage.track(goal, None, 0.01)
    assert np.allclose(state.position, goal, atol=1e-9) and state.resting


def test_bad_goals_are_refused_clearly() -> None:
    stage = OutputStage(ROBOT, ROBOT.home)
    with pytest.raises(MotionError, match="6 finite numbers"):
        stage.track(np.full(ROBOT.dof, np.nan), None, 0.02)
    with pytest.raises(MotionError, match="velocity"):
        stage.track(np.array(ROBOT.home), np.ones(3), 0.02)
    # towards a moving goal (one compiled call): each input that is not finite is named
    moving, home = np.ones(ROBOT.dof), np.array(ROBOT.home)
    for goal, velocity, speeding, named in (
            (np.full(ROBOT.dof, np.nan), moving, None, "the goal must"),
            (home, np.full(ROBOT.dof, np.inf), None, "the goal's velocity must"),
            (home, moving, np.full(ROBOT.dof, -np.inf), "the goal's acceleration must"),
            (home, moving, np.ones(2), "the goal's acceleration must")):
        before = stage.state
        with pytest.raises(MotionError, match=f"{named} be 6 "):
            stage.track(goal, velocity, 0.02, speeding)
        assert stage.state is before  # refused: nothing commanded


def test_an_estop_holds_until_reset() -> None:
    stage = OutputStage(ROBOT, ROBOT.home)
    goal = np.array(ROBOT.home) + 0.5
    for _ in range(10):
        stage.track(goal, None, 0.02)
    stage.stop(0.02, emergency=True)
    for _ in range(200):
        state = stage.track(goal, None, 0.02)  # tracking does not end an e-stop
    assert state.resting and not np.allclose(state.position, goal)
    stage.reset(state.position)
    assert stage.track(goal, None, 0.02).velocity.any()


def ruckig_velocity_change(p: float, v0: float, a0: float, vf: float, af: float, amax: float,
                           jmax: float, t: float) -> tuple[float, float, float]:
    """The reference: Ruckig's velocity interface for one joint, its state t on."""
    inp = InputParameter(1)
    inp.control_interface = ControlInterface.Velocity
    inp.current_position, inp.current_velocity, inp.current_acceleration = [p], [v0], [a0]
    inp.target_velocity, inp.target_acceleration = [vf], [af]
    inp.max_velocity, inp.max_acceleration, inp.max_jerk = [1.0], [amax], [jmax]
    trajectory = Trajectory(1)
    assert Ruckig(1).calculate(inp, trajectory) in (Result.Working, Result.Finished)
    (q,), (v,), (a,) = trajectory.at_time(t)
    return q, v, a


def grid(low: float, high: float) -> st.SearchStrategy[float]:
    """Numbers from low to high in steps of 1e-4 (zero among them): Ruckig itself fails on
    subnormal inputs such as 1e-199, which no joint state here has."""
    return st.integers(round(low * 1e4), round(high * 1e4)).map(lambda k: k / 1e4)


@settings(max_examples=400, deadline=None)
@given(v0=grid(-3, 3), vf=grid(-3, 3), a0=grid(-2, 2), af=grid(-1, 1), amax=grid(0.2, 8),
       jmax=grid(1, 100), t=grid(0, 2))
def test_a_joints_velocity_change_is_ruckigs_velocity_interface(v0, vf, a0, af, amax, jmax, t):
    """`velocity_change`, the compiled step towards a moving goal, against Ruckig's velocity
    interface (the time-optimal change, extrapolated at the target acceleration once over):
    the target acceleration inside the limit, the start's anywhere up to twice it (Ruckig
    brakes it first)."""
    a0, af = a0 * amax, af * amax
    mine = velocity_change(0.25, v0, a0, vf, af, amax, jmax, t)
    reference = ruckig_velocity_change(0.25, v0, a0, vf, af, amax, jmax, t)
    scale = 1.0 + abs(v0) + abs(vf) + amax * (1.0 + t) + t * t * jmax
    assert np.allclose(mine, reference, rtol=0, atol=1e-9 * scale), (mine, reference)


@settings(max_examples=200, deadline=None)
@given(v0=grid(-3, 3), a0=grid(-1, 1), af=grid(-1, 1), amax=grid(0.2, 8), jmax=grid(1, 100),
       t=grid(0, 0.1))
def test_a_speed_the_direct_ramp_reaches_is_reached_by_that_ramp(v0, a0, af, amax, jmax, t):
    """The speed asked is exactly what ramping the acceleration straight from a0 to af gives
    (what `follow_targets` aims at where the direct turn would overshoot): the change is that
    ramp, the fastest there is, and not the long way round (the acceleration out past both and
    back) that rounding can make of it; Ruckig itself goes the long way on some of these."""
    a0, af = a0 * amax, af * amax
    ramp = abs(af - a0) / jmax
    jerk = math.copysign(jmax, af - a0)
    vf = v0 + 0.5 * (a0 + af) * ramp
    s = min(t, ramp)  # along the ramp, then on at af
    p = 0.25 + v0 * s + a0 * s ** 2 / 2 + jerk * s ** 3 / 6
    v = v0 + a0 * s + jerk * s ** 2 / 2
    rest = t - s
    expected = (p + v * rest + af * rest ** 2 / 2, v + af * rest, a0 + jerk * s if rest == 0 else af)
    mine = velocity_change(0.25, v0, a0, vf, af, amax, jmax, t)
    assert np.allclose(mine, expected, rtol=0, atol=1e-9), (mine, expected)


def test_tracking_a_moving_goal_is_each_joint_on_its_own_ruckig_trajectory() -> None:
    """Every step of the stage towards a moving goal (that does not brake) is the state dt on
    along Ruckig's unsynchronised velocity-interface trajectory from the step before to the
    targets `follow_targets` aims at."""
    rng = np.random.default_rng(5)
    stage = OutputStage(ROBOT, ROBOT.home)
    limits = stage._kernel_limits
    inp = InputParameter(ROBOT.dof)
    inp.control_interface, inp.synchronization = ControlInterface.Velocity, Synchronization.No
    inp.max_velocity = ROBOT.max_velocity.tolist()
    inp.max_acceleration = (OPERATING_FRACTION * ROBOT.max_acceleration).tolist()
    inp.max_jerk = (OPERATING_FRACTION * ROBOT.max_jerk).tolist()
    compared = 0
    for goal, velocity in random_goals(rng, 300):
        velocity = rng.normal(size=ROBOT.dof) * ROBOT.max_velocity if velocity is None else velocity
        speeding = rng.normal(size=ROBOT.dof)
        dt = float(rng.uniform(0.004, 0.05))
        before = stage.state
        targets = np.empty((2, ROBOT.dof))
        follow_targets(np.clip(goal, limits[LOWER], limits[UPPER]), velocity, speeding,
                       before.position, before.velocity, before.acceleration, limits, dt,
                       TRACKING_GAIN, targets)
        after = stage.track(goal, velocity, dt, speeding)
        if stage.stopping:  # it braked: no safe stop from the tracking step
            continue
        inp.current_position = before.position.tolist()
        inp.current_velocity = before.velocity.tolist()
        inp.current_acceleration = before.acceleration.tolist()
        inp.target_velocity, inp.target_acceleration = targets[0].tolist(), targets[1].tolist()
        trajectory = Trajectory(ROBOT.dof)
        Ruckig(ROBOT.dof).calculate(inp, trajectory)
        expected = [np.array(x) for x in trajectory.at_time(dt)]
        for mine, theirs in zip((after.position, after.velocity, after.acceleration), expected,
                                strict=True):
            assert np.allclose(mine, theirs, rtol=0, atol=1e-9)
        compared += 1
    assert compared > 200
