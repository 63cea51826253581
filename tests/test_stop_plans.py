"""The output stage's compiled stops (`stop_kernels`) against Ruckig and against sampling: each
joint's own stop is Ruckig's unsynchronised velocity-interface stop; a synchronised stop lasts as
long as Ruckig's time-synchronised one, brings every joint to rest at that moment, moves along
the joints' line where they move along one, and keeps every joint within its limits (by divided
differences of sampled positions, not the plan's own phases); `inside` is what sampling sees."""

from __future__ import annotations

import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st
from ruckig import ControlInterface, InputParameter, Result, Ruckig, Synchronization, Trajectory

from app.teleop.motion.output_kernels import ACC, JERK, LIMIT_ROWS, MODEL_LOWER, MODEL_UPPER, VMAX
from app.teleop.motion.stop_kernels import P0, PLAN_COLS, plan_state, stop_plan
from tests.test_output_stage import divided_differences

DOF = 6
SAMPLES = 400


def limits_for(amax: np.ndarray, jmax: np.ndarray, vmax: np.ndarray, lower: float = -1e9,
               upper: float = 1e9) -> np.ndarray:
    limits = np.zeros((LIMIT_ROWS, DOF))
    limits[ACC], limits[JERK], limits[VMAX] = amax, jmax, vmax
    limits[MODEL_LOWER], limits[MODEL_UPPER] = lower, upper
    return limits


def ruckig_stop(q, v, a, amax, jmax, sync: Synchronization) -> Trajectory:
    """Ruckig's velocity-interface stop of len(q) joints (the reference)."""
    dof = len(q)
    inp = InputParameter(dof)
    inp.control_interface, inp.synchronization = ControlInterface.Velocity, sync
    inp.current_position, inp.current_velocity = list(q), list(v)
    inp.current_acceleration, inp.target_velocity = list(a), [0.0] * dof
    inp.max_velocity, inp.max_acceleration, inp.max_jerk = [1e3] * dof, list(amax), list(jmax)
    trajectory = Trajectory(dof)
    assert Ruckig(dof).calculate(inp, trajectory) in (Result.Working, Result.Finished)
    return trajectory


def sampled(plan: np.ndarray, duration: float, n: int = SAMPLES) -> tuple[np.ndarray, np.ndarray]:
    """Times from 0 to past the end, and the positions, velocities, accelerations there."""
    times = np.linspace(0.0, 1.2 * duration + 1e-3, n)
    states = np.empty((n, 3, DOF))
    for k, t in enumerate(times):
        plan_state(plan, float(t), states[k])
    return times, states


def grid(low: float, high: float) -> st.SearchStrategy[float]:
    """Numbers from low to high in steps of 1e-4 (zero among them; Ruckig fails on subnormals)."""
    return st.integers(round(low * 1e4), round(high * 1e4)).map(lambda k: k / 1e4)


@st.composite
def joint_states(draw: st.DrawFn, along_a_line: bool = False) -> tuple[np.ndarray, ...]:
    """Limits and a moving state: some joints at rest, accelerations up to the limit, or (along
    a line) every joint's velocity and acceleration a share of one."""
    vectors = st.lists(grid(-1, 1), min_size=DOF, max_size=DOF).map(np.array)
    amax = np.array(draw(st.lists(grid(0.2, 8), min_size=DOF, max_size=DOF)))
    jmax = np.array(draw(st.lists(grid(1, 100), min_size=DOF, max_size=DOF)))
    q = draw(vectors)
    if along_a_line:
        share = draw(vectors)
        v = share * draw(grid(-3, 3))
        scale = np.min(amax / np.maximum(np.abs(share), 1e-3))
        a = share * draw(grid(-1, 1)) * scale
    else:
        v, a = 3 * draw(vectors), draw(vectors) * amax
    vmax = np.abs(v) + a * a / (2 * jmax) + draw(grid(0, 1))
    return q, v, a, amax, jmax, vmax


def planned_as_ruckig(state: tuple[np.ndarray, ...], synchronised: bool,
                      sync: Synchronization) -> tuple[np.ndarray, float]:
    """The plan of a stop with no limit near, checked to last as long as Ruckig's with `sync`."""
    q, v, a, amax, jmax, vmax = state
    plan = np.empty((DOF, PLAN_COLS))
    duration, inside = stop_plan(q, v, a, limits_for(amax, jmax, vmax), synchronised, plan)
    reference = ruckig_stop(q, v, a, amax, jmax, sync)
    assert inside and abs(duration - reference.duration) <= 1e-9 * (1 + reference.duration)
    return plan, duration


@settings(max_examples=80, deadline=None)
@given(state=joint_states())
def test_each_joints_own_stop_is_ruckigs(state) -> None:
    q, v, a, amax, jmax, _ = state
    plan, duration = planned_as_ruckig(state, False, Synchronization.No)
    reference = ruckig_stop(q, v, a, amax, jmax, Synchronization.No)
    out = np.empty((3, DOF))
    for t in np.linspace(0.0, duration, 9):
        plan_state(plan, float(t), out)
        for mine, theirs in zip(out, reference.at_time(float(t)), strict=True):
            assert np.allclose(mine, theirs, rtol=0, atol=1e-9 * (1 + np.max(np.abs(v))))


def assert_a_valid_stop(plan: np.ndarray, duration: float, v: np.ndarray, amax: np.ndarray,
                        jmax: np.ndarray, vmax: np.ndarray) -> np.ndarray:
    """Every joint within its limits all along (from the sampled positions alone), at rest from
    `duration` on; returns the sampled positions."""
    times, states = sampled(plan, duration)
    q = states[:, 0]
    travel = plan.copy()
    travel[:, P0] = 0.0  # the differences of the travel alone (a short stop's q0 drowns them)
    _, travels = sampled(travel, duration)
    speed, acceleration, jerk = (np.max(np.abs(d), axis=0)
                                 for d in divided_differences(times, travels[:, 0]))
    scale = 1 + 1e-6
    assert np.all(speed <= vmax * scale) and np.all(acceleration <= amax * scale)
    assert np.all(jerk <= jmax * scale)
    after = times >= duration
    assert np.allclose(states[after, 1:], 0.0, atol=1e-9 * (1 + np.max(np.abs(v))))
    assert np.allclose(q[after], q[-1], rtol=0, atol=1e-12)
    return q


@settings(max_examples=80, deadline=None)
@given(state=joint_states())
def test_a_synchronised_stop_brings_every_joint_to_rest_together(state) -> None:
    _, v, a, amax, jmax, vmax = state
    plan, duration = planned_as_ruckig(state, True, Synchronization.Time)
    assert_a_valid_stop(plan, duration, v, amax, jmax, vmax)
    times, states = sampled(plan, duration, 200)
    moving = (v != 0) | (a != 0)
    before_the_end = times < duration * (1 - 1e-3)
    # every joint that moves is still moving until the end: none rests early
    assert np.all(np.any(np.abs(states[before_the_end][-3:, 1:, moving]) > 0, axis=1))


def line_stop_seconds(v: np.ndarray, a: np.ndarray, share: np.ndarray, lead: int,
                      amax: np.ndarray, jmax: np.ndarray) -> tuple[float, float]:
    """The duration of Ruckig's time-optimal stop of the lead joint alone at the limits of the
    joint that binds first when every joint follows it in its share, and the lead's highest
    speed on the way."""
    moving = share != 0
    line_a = np.min(amax[moving] / np.abs(share[moving]))
    line_j = np.min(jmax[moving] / np.abs(share[moving]))
    trajectory = ruckig_stop([0.0], [v[lead]], [a[lead]], [line_a], [line_j],
                             Synchronization.Time)
    peak = abs(v[lead]) + a[lead] ** 2 / (2 * line_j)  # the speed it may gain on the way
    return trajectory.duration, peak


@settings(max_examples=80, deadline=None)
@given(state=joint_states(along_a_line=True))
def test_joints_moving_along_a_line_stop_along_it(state) -> None:
    """Along the line wherever that stop is no slower than the time-synchronised one and no
    joint would pass its speed limit on it (as Ruckig synchronises phases)."""
    q, v, a, amax, jmax, vmax = state
    plan = np.empty((DOF, PLAN_COLS))
    duration, _ = stop_plan(q, v, a, limits_for(amax, jmax, vmax), True, plan)
    positions = assert_a_valid_stop(plan, duration, v, amax, jmax, vmax)
    lead = int(np.argmax(np.abs(v))) if v.any() else int(np.argmax(np.abs(a)))
    if v[lead] == 0 and a[lead] == 0:
        return
    share = v / v[lead] if v.any() else a / a[lead]
    seconds, peak = line_stop_seconds(v, a, share, lead, amax, jmax)
    slowest = ruckig_stop(q, v, a, amax, jmax, Synchronization.No).duration
    if seconds <= slowest * (1 + 1e-9) and np.all(np.abs(share) * peak <= vmax):
        travelled = positions - q
        assert abs(duration - seconds) <= 1e-9 * (1 + seconds)
        assert np.allclose(travelled, travelled[:, lead, None] * share, rtol=0, atol=1e-9)


@settings(max_examples=80, deadline=None)
@given(state=joint_states(), room=st.lists(grid(0, 0.5), min_size=DOF, max_size=DOF),
       synchronised=st.booleans())
def test_inside_is_what_sampling_sees(state, room, synchronised) -> None:
    """Limits near the start (some inside a stop's travel): `inside` is exactly whether the
    sampled positions stay within them."""
    q, v, a, amax, jmax, vmax = state
    lower, upper = q - np.array(room) - 1e-3, q + np.array(room[::-1]) + 1e-3
    plan = np.empty((DOF, PLAN_COLS))
    duration, inside = stop_plan(q, v, a, limits_for(amax, jmax, vmax, lower, upper),
                                 synchronised, plan)
    times, states = sampled(plan, duration, 2000)
    positions = states[:, 0]
    margin = np.minimum(positions - lower, upper - positions).min()
    if inside:
        assert margin >= -1e-12
    else:  # outside: sampling finds the crossing, or a sample as near it as a step's travel
        assert margin < (times[1] - times[0]) * np.max(vmax)
