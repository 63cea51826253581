"""The cell's distance kernels against coal (app/bench/cell.py's adapter), on random shapes and on the
paper's arm in the vessel cell; and the swept check against dense sampling of the motion."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from app.bench.cell import capsule, distance, reference_pairs, shape
from app.cell import Box, Cell, CellClearance, Cylinder, Plane, Sphere, load_cell
from app.cell import kernels as ck
from app.cell.clearance import _obstacle_row
from app.robot import RobotError

AGREE = 1e-6  # m: distances agree this closely where both shapes are apart
coordinate = st.floats(-2.0, 2.0, allow_nan=False)
point = st.tuples(coordinate, coordinate, coordinate)
angles = st.tuples(*[st.floats(-math.pi, math.pi, allow_nan=False)] * 3)
length = st.floats(0.05, 2.0)
link_radius = st.floats(0.01, 0.3)
boxes = st.builds(Box, st.just("box"), point, st.tuples(length, length, length), angles)
spheres = st.builds(Sphere, st.just("sphere"), point, st.floats(0.05, 1.0))
cylinders = st.builds(Cylinder, st.just("cylinder"), point, st.floats(0.05, 1.0), length, angles)
normals = point.filter(lambda v: np.linalg.norm(v) > 0.1).map(
    lambda v: tuple(float(c) for c in np.array(v) / np.linalg.norm(v)))
planes = st.builds(Plane, st.just("plane"), point, normals)


def _ours(a, b, radius, obstacle) -> tuple[float, np.ndarray]:
    out = np.empty(ck.OUT_SIZE)
    d = ck.capsule_obstacle((*a, *b), radius, _obstacle_row(obstacle)[None], 0, out)
    return d, out


def _agree(ours: float, reference: float) -> None:
    """Equal where both are apart; both penetrating (<= 0) where either clearly is."""
    if ours > AGREE and reference > AGREE:
        assert ours == pytest.approx(reference, abs=AGREE)
    elif reference < -AGREE:
        assert ours <= 0.0
    elif ours < -AGREE:
        assert reference <= AGREE


def _check_points(d: float, out: np.ndarray) -> None:
    """The witness points are the distance apart, along the unit normal, when apart."""
    link, other = out[ck.LINK_POINT:ck.LINK_POINT + 3], out[ck.OTHER_POINT:ck.OTHER_POINT + 3]
    normal = out[ck.NORMAL:ck.NORMAL + 3]
    assert np.linalg.norm(normal) == pytest.approx(1.0)
    if d > AGREE:
        assert np.linalg.norm(other - link) == pytest.approx(d, abs=1e-9)
        assert (other - link) @ normal == pytest.approx(d, abs=1e-9)


@settings(max_examples=400, deadline=None)
@given(point, point, link_radius, st.one_of(boxes, spheres, cylinders, planes))
def test_capsule_against_each_kind_agrees_with_coal(a, b, radius, obstacle):
    ours, out = _ours(a, b, radius, obstacle)
    _agree(ours, distance(capsule(a, b, radius), shape(obstacle)))
    _check_points(ours, out)


@settings(max_examples=400, deadline=None)
@given(point, point, link_radius, point, point, link_radius)
def test_capsule_against_capsule_agrees_with_coal(a1, b1, r1, a2, b2, r2):
    out = np.empty(ck.OUT_SIZE)
    ours = ck.segment_capsule((*a1, *b1), r1, (*a2, *b2), r2, out)
    _agree(ours, distance(capsule(a1, b1, r1), capsule(a2, b2, r2)))
    _check_points(ours, out)


@pytest.mark.parametrize(("a", "b", "other"), [
    # parallel segments side by side, overlapping in their length
    ((0, 0, 0), (1, 0, 0), ((0.5, 0.5, 0), (1.5, 0.5, 0))),
    # parallel and end to end
    ((0, 0, 0), (1, 0, 0), ((1.5, 0, 0), (2.5, 0, 0))),
    # a point-like capsule (a sphere) against a segment
    ((0.3, 0.4, 0), (0.3, 0.4, 0), ((0, 0, 0), (1, 0, 0))),
])
def test_degenerate_capsule_pairs_agree_with_coal(a, b, other):
    out = np.empty(ck.OUT_SIZE)
    ours = ck.segment_capsule((*a, *b), 0.1, (*other[0], *other[1]), 0.1, out)
    assert ours == pytest.approx(distance(capsule(a, b, 0.1), capsule(*other, 0.1)), abs=AGREE)


@pytest.mark.parametrize("obstacle", [
    Box("wall", (0.0, 0.0, 0.0), (0.01, 2.0, 2.0)),
    Cylinder("pipe", (0.0, 0.0, 0.0), 0.05, 3.0, (math.pi / 2, 0.0, 0.0)),
])
def test_a_capsule_through_a_thin_solid_penetrates(obstacle):
    ours, _ = _ours((-1.0, 0.1, 0.0), (1.0, 0.1, 0.0), 0.05, obstacle)
    assert ours <= 0.0
    assert distance(capsule((-1.0, 0.1, 0.0), (1.0, 0.1, 0.0), 0.05), shape(obstacle)) <= 0.0


def test_the_arms_clearance_in_the_vessel_cell_agrees_with_coal(robot, rng):
    clearance = CellClearance(robot, load_cell("vessel"))
    apart = 0
    for q in robot.random_joints(rng, 150):
        closest = clearance.closest(q)
        reference = reference_pairs(clearance, q)
        _agree(closest.distance, reference[0][0])
        assert clearance.distance(q) == closest.distance
        if reference[0][0] > AGREE and reference[1][0] - reference[0][0] > AGREE:
            apart += 1
            assert (closest.link, closest.other) == reference[0][1:]
            assert np.linalg.norm(closest.other_point - closest.link_point) == pytest.approx(
                closest.distance, abs=1e-9)
    assert apart > 50  # the comparison covered many configurations that are clear


def test_the_pairs_checked_are_link_obstacle_and_non_adjacent_links(robot):
    cell = Cell("two", (Sphere("s", (3.0, 0.0, 0.0), 0.1), Plane("floor", (0, 0, -11), (0, 0, 1))))
    clearance = CellClearance(robot, cell)
    assert [c.link for c in clearance.capsules] == ["mast", "upper_arm", "elbow", "tool"]
    assert clearance.pairs()[-3:] == [("mast", "elbow"), ("mast", "tool"), ("upper_arm", "tool")]
    assert len(clearance.pairs()) == 4 * 2 + 3


def test_the_capsules_follow_the_dh_frames(robot, rng):
    clearance = CellClearance(robot, load_cell("vessel"))
    q = robot.random_joints(rng, 1)[0]
    ends = clearance.capsule_ends(q)
    frames = robot.frames(q)
    assert ends[0] == pytest.approx(np.array([frames[0][:3, 3], frames[1][:3, 3]]))
    assert ends[-1][1] == pytest.approx(robot.fk(q)[:3, 3])
    assert np.linalg.norm(ends[0][1] - ends[0][0]) == pytest.approx(q[0])


def _dense_distances(clearance: CellClearance, q0, q1, n: int = 600) -> tuple[np.ndarray, np.ndarray]:
    s = np.linspace(0.0, 1.0, n)
    return s, np.array([clearance.distance(q0 + f * (q1 - q0)) for f in s])


def test_a_fast_step_through_a_thin_wall_is_caught(robot):
    """The ends of the step are clear, the wall 1 cm thick is between them: the swept check
    stops before the first sampled configuration that touches it."""
    q0, q1 = np.array(robot.home), np.array(robot.home)
    q0[1], q1[1] = 0.3, -0.6
    tip = robot.fk(np.array(robot.home))[:3, 3]
    tangent = np.cross([0.0, 0.0, 1.0], tip)
    yaw = math.atan2(tangent[1], tangent[0])
    wall = Box("wall", tuple(tip), (0.01, 0.12, 0.12), (0.0, 0.0, yaw))
    clearance = CellClearance(robot, Cell("thin", (wall,)))
    assert clearance.distance(q0) > 0.05 and clearance.distance(q1) > 0.05
    s, d = _dense_distances(clearance, q0, q1)
    assert d.min() < 0.0
    swept = clearance.sweep(q0, q1, 0.0)
    assert swept.clear_fraction < s[np.argmax(d < 0.0)]
    assert swept.limit.other == "wall"


def test_the_swept_check_is_conservative_and_passes_clear_steps(robot, rng):
    clearance = CellClearance(robot, load_cell("vessel"))
    margin, passed = 0.02, 0
    for _ in range(40):
        q0 = robot.random_joints(rng, 1)[0]
        q1 = np.clip(q0 + rng.uniform(-0.3, 0.3, robot.dof), robot.lower, robot.upper)
        swept = clearance.sweep(q0, q1, margin)
        s, d = _dense_distances(clearance, q0, q1, 200)
        proven = s < swept.clear_fraction if swept.clear_fraction < 1.0 else s <= 1.0
        assert np.all(d[proven] >= margin - 1e-9)
        if swept.clear_fraction == 1.0:
            assert swept.limit.distance >= margin
        if d.min() > margin + 0.05:
            assert swept.clear_fraction == 1.0
            passed += 1
    assert passed > 5


def test_joints_of_the_wrong_length_are_refused(robot):
    clearance = CellClearance(robot, load_cell("vessel"))
    with pytest.raises(RobotError, match="joints must have 6 numbers"):
        clearance.closest([5.0, 0.0])
    with pytest.raises(RobotError, match="q1 must have 6 numbers"):
        clearance.sweep(robot.home, [1.0])


def test_an_empty_cell_leaves_only_the_links(robot):
    clearance = CellClearance(robot, Cell("empty", ()))
    closest = clearance.closest(robot.home)
    assert closest.other in {"elbow", "tool"} and closest.distance == pytest.approx(0.53)
    assert clearance.sweep(robot.home, robot.home).clear_fraction == 1.0
