"""The arm in its cell, teleop side: the session driven directly (no network), every distance
checked again by coal on capsules from the Python FK (app.bench.cell.reference_pairs)."""

import json

import numpy as np
import pytest

from app.bench.cell import reference_pairs
from app.cell import CellClearance, CellError, load_cell, parse_cell
from app.pose import Target
from app.teleop.faults import Seams
from app.teleop.mapping import Sample
from app.teleop.motion.forecast import Forecast
from app.teleop.motion.limits import ClearanceLimit, ClearPath, Step, StepContext, StopCheck
from app.teleop.motion.limits.clearance import MAX_APPROACH, Band
from app.teleop.motion.output import JointState, OutputStage
from app.teleop.motion.solver import StepSolver
from app.teleop.persistence import SavedState
from app.teleop.records import TeleopConfig
from app.teleop.session import TeleopSession

STOP, SLOW = TeleopConfig().stop_distance, TeleopConfig().slow_distance
# The station's 4 ms of IK a step is wall-clock time: a step the machine preempts (CI, other
# test workers) has less of it left, its refining solves are skipped, and the braking at the
# wall comes out differently (with a random 0-6 ms pause before 30 % of the solves, 3 of 10
# runs ended `moving` or braked unevenly; the distances held). What is tested is the avoidance's
# policy: 200 ms a step, which a solve that converges never spends (as test_teleop_priority's).
UNHURRIED = TeleopConfig(solve_budget=0.2, min_solve_budget=0.2)
DT = 0.05
DOWN, UP, ALONG = (0, 0, 0, 1), (0, 0, 0, -1), (1, 0, 0, 0)  # the pad's z and x axes


def slab(top: float, thickness: float = 0.1) -> str:
    """A cell: one horizontal slab under the arm at home, its top face at z = top."""
    return json.dumps({"obstacles": [{"name": "slab", "kind": "box",
                                      "center": [1.3, 0.75, top - thickness / 2],
                                      "size": [2, 2, thickness]}]})


class Driver:
    """A session in a cell with an operator, the deadman armed; `send` steps it once."""

    def __init__(self, robot, cell_text: str, mode: str = "rate") -> None:
        self.clearance = CellClearance(robot, parse_cell(cell_text))
        self.session = TeleopSession(robot, UNHURRIED, SavedState(None, robot.home, mode),
                                     clearance=self.clearance)
        self.session.claim("op", 0.0)
        self.seq, self.t = 0, 0.0
        self.send(buttons=())

    def send(self, axes=(0, 0, 0, 0), buttons=(4,)):
        self.seq += 1
        self.t += DT
        pressed = tuple(i in buttons for i in range(17))
        self.session.samples("op", [Sample(self.seq, tuple(map(float, axes)), pressed)], self.t)
        return self.session.state()


def coal_closest(clearance, q) -> tuple[float, str, str]:
    return reference_pairs(clearance, q)[0]


def test_a_stick_driven_into_a_wall_stops_at_the_stop_distance(robot):
    d = Driver(robot, slab(-5.6))
    states = [d.send(DOWN) for _ in range(80)]
    for s in states:  # every state: its clearance is the pair coal finds, never under stop - 1 mm
        distance, link, other = coal_closest(d.clearance, s.joints)
        assert distance >= STOP - 1e-3
        assert s.clearance.distance == pytest.approx(distance, abs=1e-6)
        assert (s.clearance.link, s.clearance.other) == (link, other)
    last = states[-1]
    assert coal_closest(d.clearance, last.joints)[0] == pytest.approx(STOP, abs=1e-3)
    assert last.status == "collision"
    assert last.message == "elbow 0.02 m from slab: approach slowed"
    # Braked smoothly: the approach per step shrinks inside the band, it never jumps to a stop.
    gaps = np.array([s.clearance.distance for s in states])
    inside = np.flatnonzero(gaps < SLOW)
    approach = -np.diff(gaps[inside[0] - 1:])
    assert np.all(approach[1:] <= approach[:-1] + 1e-4)
    # ...by the jerk-limited arm: the states' velocities change within the joints' limits.
    velocities = np.array([s.velocities for s in states])
    times = np.array([s.time for s in states])
    acceleration = np.diff(velocities, axis=0) / np.diff(times)[:, None]
    jerk = np.diff(acceleration, axis=0) / np.diff(times)[1:, None]
    assert np.all(np.abs(acceleration) <= robot.max_acceleration)
    assert np.all(np.abs(jerk) <= robot.max_jerk)


def test_moving_away_or_along_is_not_slowed(robot):
    """At the wall, a stick along it or away from it moves the target as the shaped stick asks
    (the command ramps up from rest as the joints can follow: the shaper's own output is the
    speed commanded), every step at >= 95 % of it, and no state comes closer than allowed."""
    d = Driver(robot, slab(-5.6))
    shaped: list[np.ndarray] = []
    shape = d.session._shaper.step

    def recorded(*args):
        command = shape(*args)
        shaped.append(command.linear.copy())
        return command

    d.session._shaper.step = recorded
    for _ in range(80):
        at_wall = d.send(DOWN)
    assert at_wall.clearance.distance == pytest.approx(STOP, abs=1e-3)
    for axes, axis in ((ALONG, 0), (UP, 2)):
        for _ in range(40):  # the stick let go, the deadman held: the arm settles at the wall
            settled = d.send()
        assert np.abs(settled.velocities).max() < 1e-3
        for _ in range(10):
            before = d.session.target.position.copy()
            state = d.send(axes)
            asked = shaped[-1] * DT
            moved = state.target.position - before
            assert asked[axis] > 0 and moved[axis] >= 0.95 * asked[axis]
            assert coal_closest(d.clearance, state.joints)[0] >= STOP - 1e-3
    assert state.status == "moving" and state.clearance.distance > STOP + 0.01


def test_a_fast_step_does_not_pass_through_a_thin_wall(robot):
    """A step that would take the arm from above a 1 cm sheet to below it in one go (both ends
    clear of it) is shortened to where its path stays clear (the solver has time enough)."""
    clearance = CellClearance(robot, parse_cell(slab(-5.6, thickness=0.01)))
    q0 = np.array(robot.home)
    q1 = q0 + np.array([1.2, 0, 0, 0, 0, 0])  # the mast 1.2 m further down
    assert coal_closest(clearance, q0)[0] > SLOW and coal_closest(clearance, q1)[0] > SLOW
    path = [q0 + t * (q1 - q0) for t in np.linspace(0, 1, 200)]
    assert min(coal_closest(clearance, q)[0] for q in path) < 0  # the straight step passes it
    solver = StepSolver(robot, (1e-4, 1e-3), 5.0, 0, Seams())
    target0, target1 = Target.of_pose(robot.fk(q0)), Target.of_pose(robot.fk(q1))
    answer = solver.solve(target1, q1)
    ctx = StepContext(robot, q0, target0, q0, DT, solver, OutputStage(robot, q0))
    limited = ClearanceLimit(clearance, SLOW, STOP).apply(Step(target1, answer), ctx)
    assert limited.refusal is None and limited.status().name == "collision"
    q = limited.solved.joints
    assert 0 < q[0] - q0[0] < 1.2  # shortened, still downward
    assert min(coal_closest(clearance, q0 + t * (q - q0))[0]
               for t in np.linspace(0, 1, 200)) >= STOP - 1e-3


def test_absolute_mode_holds_a_target_behind_a_thin_wall_at_the_last_clear_pose(robot):
    sheet = ('{"obstacles": [{"name": "sheet", "kind": "box", "center": [1.6, 0.75, -5.0], '
             '"size": [0.01, 1.0, 1.0]}]}')
    d = Driver(robot, sheet, mode="absolute")
    scale = 0.7 * d.session.workspace.radius  # the stick's square in the workspace
    for _ in range(40):
        clear = d.send((1.2 / scale, -0.75 / scale, 0, 0))
    np.testing.assert_allclose(clear.pose[:3, 3], [1.2, 0.75, -5.0], atol=1e-3)
    for _ in range(40):  # the stick points past the sheet: held where it was
        held = d.send((2.0 / scale, -0.75 / scale, 0, 0))
        assert coal_closest(d.clearance, held.joints)[0] >= STOP - 1e-3
    assert held.status == "collision" and held.message.endswith(
        "sheet: target held at the last clear pose")
    np.testing.assert_allclose(held.target.position, clear.target.position)
    np.testing.assert_allclose(held.joints, clear.joints, atol=1e-9)


def test_without_a_cell_states_carry_no_clearance(robot):
    session = TeleopSession(robot, TeleopConfig(), SavedState(None, robot.home))
    assert session.state().clearance is None


def test_the_teleop_bench_counts_no_violation_on_random_stick_paths(robot):
    from app.bench.cell_teleop import teleop_figures

    figures = teleop_figures(robot, CellClearance(robot, load_cell("vessel")), paths=3, seed=7)
    for mode in ("rate", "absolute"):
        assert figures[mode]["steps"] == 3 * figures["steps_per_path"]
        assert figures[mode]["violations"] == 0
        assert figures[mode]["least_distance_m"] >= STOP - 1e-3
    assert set(figures["cost_us"]) == {"avoidance limit per rate step", "closest pair per state"}


@pytest.mark.parametrize("key", ["2026:5000:rate:3792", "2027:5000:rate:1376"])
def test_working_along_the_stop_distance_never_creeps_past_it(robot, key):
    """The two paths of the 10,000-path run that ended 1.2 and 1.7 mm inside the stop distance:
    each step there was allowed 0.1 mm nearer than the state before it (the tolerance a
    corrected step may miss by), so the arm crept in 0.1-0.3 mm a step while it held
    `collision`. Replayed, no state comes within stop_distance - 1 mm (coal on every state)."""
    from app.bench.cell_teleop import replay

    trace = replay(robot, CellClearance(robot, load_cell("vessel")), key)
    assert "collision" in {s["status"] for s in trace}  # it did work at the stop distance
    assert min(s["distance"] for s in trace) >= STOP - 1e-3


@pytest.mark.parametrize("dt", [1 / 120, 1 / 60, 0.05])
def test_the_band_brakes_each_pair_to_the_stop_distance_and_never_past_it(dt):
    band = Band(SLOW, STOP)
    gaps = [0.5]
    for _ in range(400):  # a pair pushed straight in: as close as allowed each step
        gaps.append(band.floor(gaps[-1], dt))
    assert STOP < gaps[-1] < STOP + 1e-4  # it nears the stop distance, never reaches past it
    approach = -np.diff([g for g in gaps if g < SLOW])
    assert np.all(approach[1:] <= approach[:-1] + 1e-15)  # inside the band: braking throughout
    assert band.floor(SLOW, dt) == pytest.approx(SLOW - min(MAX_APPROACH * dt, (SLOW - STOP) / 2))
    assert band.floor(STOP, dt) == STOP and band.floor(0.01, dt) == 0.01  # no approach at all
    assert band.keeps(0.05, 0.2, dt) and band.keeps(0.01, 0.012, dt)  # away: always
    assert not band.keeps(0.03, 0.019, dt) and not band.keeps(0.01, 0.009, dt)


def test_homing_through_a_wall_is_held_at_the_last_clear_pose(robot):
    sheet = json.dumps({"obstacles": [{"name": "sheet", "kind": "box", "center": [1.6, 0.75, -5.0],
                                       "size": [0.01, 1.0, 1.0]}]})
    free = TeleopSession(robot, UNHURRIED, SavedState(None, robot.home, "absolute"))
    free.claim("op", 0.0)
    scale = 0.7 * free.workspace.radius
    for k in range(40):  # without the cell, put the arm behind where the sheet will be
        pressed = tuple(i == 4 and k > 0 for i in range(17))
        free.samples("op", [Sample(k, (2.0 / scale, -0.75 / scale, 0, 0), pressed)], k * DT)
    behind = free.joints
    assert robot.fk(behind)[0, 3] > 1.7
    session = TeleopSession(robot, UNHURRIED, SavedState(None, tuple(behind)),
                            clearance=CellClearance(robot, parse_cell(sheet)))
    session.claim("op", 0.0)
    session.command("op", "home")
    for k in range(20):
        pressed = tuple(i == 4 and k > 0 for i in range(17))
        session.samples("op", [Sample(k, (0, 0, 0, 0), pressed)], k * DT)
    held = session.state()
    assert held.status == "collision" and held.message.endswith(
        "sheet: target held at the last clear pose")
    np.testing.assert_allclose(held.joints, behind, atol=1e-9)


def test_an_obstacle_named_like_a_link_is_refused(robot):
    cell = parse_cell(json.dumps({"obstacles": [{"name": "elbow", "kind": "sphere",
                                                 "center": [0, 0, -20], "radius": 1}]}))
    with pytest.raises(CellError, match="obstacle 'elbow' has the name of one of the arm's links"):
        CellClearance(robot, cell)


def test_absolute_mode_judges_the_trajectory_the_arm_follows_not_the_straight_line(robot):
    """The mast moving down at full speed towards a slab, a goal a little above: the straight
    joint line to it runs away from the slab, but the arm must first brake, and braking carries
    it into the slab. The path rule sees that; stepping the output stage there confirms it."""
    clearance = CellClearance(robot, parse_cell(slab(-5.2)))
    q0 = np.array(robot.home)
    goal = q0 - np.array([0.05, 0, 0, 0, 0, 0])  # the mast 5 cm up
    assert min(coal_closest(clearance, q0 + t * (goal - q0))[0]
               for t in np.linspace(0, 1, 20)) > SLOW
    down = JointState(q0, np.array([robot.max_velocity[0], 0, 0, 0, 0, 0]), np.zeros(6))
    pair = ClearPath(clearance, STOP).blocked(down, goal)
    assert pair is not None and pair.other == "slab"
    stage = Forecast(robot).start_at(down)
    followed = [stage.track(goal, None, DT).position for _ in range(60)]
    assert min(coal_closest(clearance, q)[0] for q in followed) < STOP - 1e-3
    np.testing.assert_allclose(followed[-1], goal, atol=1e-6)  # it gets there in the end
    assert ClearPath(clearance, STOP).blocked(JointState.at_rest(q0), goal) is None  # from rest


def test_avoidance_out_of_step_time_refuses_rather_than_lets_the_arm_close_in(robot, monkeypatch):
    """A step whose deadline has passed (a flood of samples, a loaded machine) gets no more
    corrections: the avoidance refuses what it has not proved clear, the arm brakes, and no
    state comes closer than the stop distance (coal); far from the wall the stick still drives."""
    from app.teleop.motion.solver import StepSolver as Solver

    monkeypatch.setattr(Solver, "out_of_time", lambda self: True)
    d = Driver(robot, slab(-5.6))
    d.session.command("op", "speed", "fast")
    d.send(buttons=())  # a speed change needs a fresh deadman press
    start = np.array(d.session.joints)
    states = [d.send(DOWN) for _ in range(80)]
    for s in states:
        assert coal_closest(d.clearance, s.joints)[0] >= STOP - 1e-3
    assert "collision" in {s.status for s in states}
    assert states[-1].joints[0] > start[0] + 0.1  # the mast went down before the wall


# Found by a random search in the vessel cell: a move whose time-optimal trajectory keeps clear,
# while a controlled stop from its 10th step, braking along the straight joint line, does not.
CURVED_FROM = [9.187640529751873, -1.0146889446407457, -2.9542016361393286, -2.2626122263926964,
               -0.9954720136269766, 3.5276841457740833]
CURVED_TO = [8.899743092587784, -1.6847010887437703, -3.3322647944462, -2.1665790107391345,
             -1.4063420590425353, 4.6756032295433805]


def _stop_states(robot, state: JointState) -> list[np.ndarray]:
    """The joints along the controlled stop from `state`, as the output stage brakes it."""
    stage = Forecast(robot).start_at(state)
    out = [state.position]
    while not stage.state.resting:
        out.append(stage.stop(DT / 2).position)
    return out


def test_absolute_moves_keep_a_clear_stop_from_every_state(robot):
    """A deadman release, a stale link or a refused step stops the arm from wherever it is on
    its way to an absolute goal, along the straight joint line, off the curved trajectory the
    path rule checked. Each step is therefore taken only when the stop from the state after it
    is clear (`StopCheck.after`, which the session asks of every step), else the arm brakes
    along the stop checked a step earlier: every stop from every state keeps the stop distance,
    by coal."""
    clearance = CellClearance(robot, load_cell("vessel"))
    check = StopCheck(clearance, Band(SLOW, STOP))
    q0, goal = np.array(CURVED_FROM), np.array(CURVED_TO)
    assert ClearPath(clearance, STOP).blocked(JointState.at_rest(q0), goal) is None
    # The hazard: stopped on the way (the path rule alone), the arm ends in something.
    free = OutputStage(robot, q0)
    stops = [_stop_states(robot, free.track(goal, None, DT)) for _ in range(12)]
    assert min(coal_closest(clearance, q)[0] for stop in stops for q in stop) < STOP - 0.05
    # With the rule.
    stage, braked, least = OutputStage(robot, q0), 0, np.inf
    for _ in range(120):
        if check.after(stage, goal, None, None, DT) is None:
            state = stage.track(goal, None, DT)
        else:
            braked += 1
            state = stage.stop(DT)
        least = min(least, *(reference_pairs(clearance, q, 0.25)[0][0]
                             for q in _stop_states(robot, state)))
        if state.resting and braked:
            break
    assert braked > 0
    assert least >= STOP - 1e-3
