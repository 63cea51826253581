"""IK that respects the cell (SolveOptions.clearance): answers reach the target (the oracle FK) and
keep every checked pair at least the stop distance apart (coal, app/bench/cell.py's adapter);
a target reachable only through an obstacle is not reached and the detail names the pair."""

from __future__ import annotations

import numpy as np
import pytest
from oracle import oracle_errors

from app import ik
from app.bench.cell import reference_pairs
from app.cell import Box, Cell, CellClearance, load_cell
from app.ik import Keepout, SolveError, SolveOptions
from app.pose import Target
from app.robot import Robot
from app.wire.rest import SolveRequest

STOP = 0.02
COAL_SLACK = 1e-6  # m: coal and the kernels agree to ~1e-6
PAPER = (0.005, 0.008)


@pytest.fixture(scope="module")
def vessel(robot):
    return CellClearance(robot, load_cell("vessel"))


def _coal_clearance(clearance: CellClearance, q: np.ndarray) -> float:
    return reference_pairs(clearance, q)[0][0]


def _reaches(robot, result, target: Target) -> bool:
    pos, ori = oracle_errors(robot, result.joints, target.position, target.rotation)
    return pos <= PAPER[0] and ori <= PAPER[1]


def _blocked_targets(robot, vessel, count: int) -> list[tuple[int, Target]]:
    """(random_seed, target): poses of joints clear of the cell whose plain answer with that
    seed is in collision (coal), so the cell's search has something to do."""
    rng = np.random.default_rng(180)
    out = []
    while len(out) < count:
        q = robot.random_joints(rng, 1)[0]
        if vessel.distance(q) < STOP:
            continue
        target = Target.of_pose(robot.fk(q))
        seed = len(out)
        plain = ik.solve(robot, target, "dpso", SolveOptions(random_seed=seed))
        if plain.reached and _coal_clearance(vessel, plain.joints) < STOP - COAL_SLACK:
            out.append((seed, target))
    return out


def test_answers_in_the_cell_reach_the_target_clear_of_it(robot, vessel):
    keepout = Keepout(vessel, STOP)
    for seed, target in _blocked_targets(robot, vessel, 8):
        result = ik.solve(robot, target, "dpso", SolveOptions(random_seed=seed, clearance=keepout))
        assert result.reached and result.detail is None, result
        assert _reaches(robot, result, target)
        assert _coal_clearance(vessel, result.joints) >= STOP - COAL_SLACK


def test_a_warm_start_in_collision_widens_to_a_clear_answer(robot, vessel):
    """The seed itself reaches the target but collides: the local answer is refused."""
    keepout = Keepout(vessel, STOP)
    for seed, target in _blocked_targets(robot, vessel, 4):
        colliding = ik.solve(robot, target, "dpso", SolveOptions(random_seed=seed)).joints
        result = ik.solve(robot, target, "dpso", SolveOptions(
            random_seed=seed, seed_joints=colliding, clearance=keepout))
        assert result.reached and result.branch == "global"
        assert _reaches(robot, result, target)
        assert _coal_clearance(vessel, result.joints) >= STOP - COAL_SLACK


@pytest.mark.parametrize("method,priority", [("dpso", "pose"), ("dpso", "position"),
                                             ("pso", "pose"), ("jacobian", "pose")])
def test_a_target_only_reachable_through_a_wall_is_not_reached_and_names_the_pair(
        robot, method, priority):
    """A wall around the tool's target point: every answer that reaches it puts the tool in
    the wall; the answer says so, whichever method found it."""
    q = np.array([5.0, 0.3, 0.8, 0.5, 0.6, 0.2])
    target = Target.of_pose(robot.fk(q))
    wall = Cell("walled", (Box("wall", tuple(target.position), (0.4, 0.05, 0.4)),))
    clearance = CellClearance(robot, wall)
    result = ik.solve(robot, target, method, SolveOptions(
        random_seed=1, time_budget=0.05, priority=priority, clearance=Keepout(clearance, STOP)))
    assert not result.reached
    closest = clearance.closest(result.joints)
    assert closest.distance < STOP and _coal_clearance(clearance, result.joints) < STOP
    assert result.detail is not None and result.as_dict()["detail"] == result.detail
    assert result.detail.startswith(f"{closest.link} ") and " wall " in result.detail
    assert closest.link in {c.link for c in clearance.capsules}


def test_without_the_cell_the_answer_is_the_plain_one(robot, vessel):
    """No clearance: the same answer as before the cell existed, collisions and all."""
    (seed, target), = _blocked_targets(robot, vessel, 1)
    plain = ik.solve(robot, target, "dpso", SolveOptions(random_seed=seed))
    off = ik.solve(robot, target, "dpso", SolveOptions(random_seed=seed, clearance=None))
    assert np.array_equal(plain.joints, off.joints) and off.reached and off.detail is None
    assert _coal_clearance(vessel, off.joints) < STOP
    on = ik.solve(robot, target, "dpso", SolveOptions(random_seed=seed,
                                                      clearance=Keepout(vessel, STOP)))
    assert not np.array_equal(on.joints, off.joints)


def test_a_seeded_solve_in_the_cell_is_reproducible_in_threads_too(robot, vessel):
    keepout = Keepout(vessel, STOP)
    blocked = _blocked_targets(robot, vessel, 6)
    targets = [t for _, t in blocked]
    options = [SolveOptions(random_seed=s, clearance=keepout) for s, _ in blocked]
    first = [ik.solve(robot, t, "dpso", o).joints for t, o in zip(targets, options, strict=True)]
    again = ik.solve_many(robot, targets, "dpso", options, workers=2)
    for a, b in zip(first, again, strict=True):
        assert np.array_equal(a, b.joints)


def test_a_bad_keepout_is_refused(vessel):
    for bad in (-0.01, float("nan"), 2.0, True):
        with pytest.raises(SolveError, match="stop_distance"):
            Keepout(vessel, bad)
    with pytest.raises(SolveError, match="CellClearance"):
        Keepout(object(), STOP)
    with pytest.raises(SolveError, match="clearance must be a Keepout"):
        SolveOptions(clearance=vessel)


def test_the_request_field_turns_the_cell_off_for_one_call():
    assert SolveRequest.model_validate({"position": [1, 1, -5]}).clearance is True
    assert SolveRequest.model_validate({"position": [1, 1, -5], "clearance": False}).clearance \
        is False
    with pytest.raises(ValueError, match="clearance"):
        SolveRequest.model_validate({"position": [1, 1, -5], "clearance": "no"})


def test_position_priority_in_the_cell_holds_the_position_clear_of_it(robot, vessel):
    """Position priority (teleop's absolute mode) on targets whose plain answer collides."""
    keepout = Keepout(vessel, STOP)
    rng = np.random.default_rng(181)
    checked = 0
    while checked < 6:
        q = robot.random_joints(rng, 1)[0]
        if vessel.distance(q) < STOP:
            continue
        target = Target.of_pose(robot.fk(q))
        plain = ik.solve(robot, target, "dpso", SolveOptions(random_seed=checked,
                                                             priority="position"))
        if _coal_clearance(vessel, plain.joints) >= STOP - COAL_SLACK:
            continue
        for seed_joints in (None, plain.joints):
            result = ik.solve(robot, target, "dpso", SolveOptions(
                random_seed=checked, priority="position", seed_joints=seed_joints,
                clearance=keepout))
            assert result.position_reached and result.detail is None, result
            pos, _ = oracle_errors(robot, result.joints, target.position)
            assert pos <= PAPER[0]
            assert _coal_clearance(vessel, result.joints) >= STOP - COAL_SLACK
        checked += 1


def test_a_cell_built_for_another_arm_is_refused(robot, vessel):
    short = Robot("short", robot.joints[:3])
    keepout = Keepout(CellClearance(short, load_cell("vessel")), STOP)
    target = Target(robot.fk(np.array(robot.home))[:3, 3].copy())
    with pytest.raises(SolveError, match="'short'"):
        ik.solve(robot, target, "dpso", SolveOptions(clearance=keepout))


def test_a_plain_cold_solve_ranks_16_particles_and_a_cell_or_a_seed_keeps_eq_13s_48(robot,
                                                                                    vessel):
    """DpsoSettings.rank_particles: a cold solve without a cell ranks 16 random particles in
    its first rounds; in a cell (clear candidates are looked for among them) and around a warm
    start's seed the rounds keep eq. 13's 48. Counted from the work reported: a round that
    only ranks spends one FK a particle, then each polish its steps plus one."""
    rng = np.random.default_rng(7)
    plain_drawn, cell_drawn = [], []
    for seed in range(20):
        q = robot.random_joints(rng, 1)[0]
        if vessel.distance(q) < 2 * STOP:
            continue
        target = Target.of_pose(robot.fk(q))
        for clearance, drawn in ((None, plain_drawn), (Keepout(vessel, STOP), cell_drawn)):
            result = ik.solve(robot, target, "dpso",
                              SolveOptions(random_seed=seed, clearance=clearance))
            if result.iterations["rounds"] == 1:  # one round that only ranked, then polished
                drawn.append(result.evaluations - result.iterations["polish"])
    assert plain_drawn and cell_drawn
    assert all(16 < d <= 16 + 8 for d in plain_drawn), plain_drawn  # 1-8 polishes a round
    assert all(48 < d <= 48 + 8 for d in cell_drawn), cell_drawn
    # a warm start whose local solve fails widens around its seed with 48 particles a round
    far = Target(np.array([40.0, 0.0, -5.0]))  # out of reach: the local solve cannot get there
    widened = ik.solve(robot, far, "dpso", SolveOptions(random_seed=1, time_budget=0.002,
                                                        seed_joints=robot.home))
    ranked = widened.evaluations - widened.iterations["polish"] - widened.iterations["local"]
    assert widened.iterations["rounds"] >= 1 and ranked >= 48 * widened.iterations["rounds"]
