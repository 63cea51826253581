"""The jerk-limited output stage: every commanded step within the joints' velocity, acceleration
and jerk limits (by divided differences of the commanded positions, not Ruckig's own figures), no
position limit passed, stops at rest, and the stopping figures equal a simulated stop."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from app.robot import Robot, paper_robot
from app.teleop.motion.output import (
    OPERATING_FRACTION,
    MotionError,
    OutputStage,
    braking,
    stopping_figures,
)
from app.teleop.motion.output_kernels import braking_speed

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
