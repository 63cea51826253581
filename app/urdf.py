"""The arm as URDF, generated from its DH model, for the robotics tools that start from one
(RViz, Foxglove, MoveIt, PyRoki, viser's ViserUrdf): `GET /robot.urdf`, `python -m app urdf`.

DH row i is Rz(theta) Tz(d) Tx(a) Rx(alpha) with the joint's motion on theta (revolute) or d
(prismatic). Rz and Tz commute, so the row is [the motion about / along z] followed by the
constant M_i = Rz(theta) Tz(d) Tx(a) Rx(alpha), whose URDF form is xyz (a cos theta,
a sin theta, d), rpy (alpha, 0, theta) (URDF's rpy is fixed-axis X-Y-Z, i.e. Rz Ry Rx). So
joint i's origin is M_{i-1} (the identity for the first), its axis is z, negated for a flipped
joint (the mast: q = d1 moves the arm to z = -d1), and the fixed joint to `tool0` carries the
last M. Joint names and order are the API's (`GET /robot`); limits and velocities are the
model's (m, rad, m/s, rad/s), and so are the efforts (N, N m). Each link's <inertial> is its
`mass` spread along its body (the segments it draws) as solid cylinders of its capsule's radius
(a body of no length: a sphere); base_link and tool0 are frames, of mass 0 (so simulators add
none). The acceleration and jerk limits have no place in URDF (its <limit> holds
position, velocity and effort only; MoveIt reads them from its joint_limits.yaml): `GET /robot`
serves them. FK of this URDF equals the model's (tests/test_urdf.py).
"""

from __future__ import annotations

import math
import xml.etree.ElementTree as ET

import numpy as np

from app.robot import Joint, Robot

BASE_LINK, TOOL_LINK = "base_link", "tool0"
LINK_RADIUS, MAST_RADIUS = 0.07, 0.11
MIN_RADIUS = 0.01  # m: a link of radius 0 is still given this much girth for its inertia
STEEL, MAST = ("steel", "0.59 0.63 0.69 1"), ("mast", "0.78 0.78 0.8 1")


def link_name(j: Joint) -> str:
    """The URDF link joint j moves (the name Foxglove's /tf frames use too)."""
    return f"{j.name}_link"


def _numbers(values: object) -> str:
    """Floats in repr form: writing the text loses no precision."""
    return " ".join(repr(float(v)) for v in np.ravel(values))


def _origin(parent: ET.Element, xyz: object, rpy: object) -> None:
    ET.SubElement(parent, "origin", xyz=_numbers(xyz), rpy=_numbers(rpy))


def _dh_constant(j: Joint) -> tuple[list[float], list[float]]:
    """xyz, rpy of a DH row's constant part Rz(theta) Tz(d) Tx(a) Rx(alpha)."""
    return ([j.a * math.cos(j.theta), j.a * math.sin(j.theta), j.d], [j.alpha, 0.0, j.theta])


def _rod(link: ET.Element, start: np.ndarray, end: np.ndarray, radius: float,
         material: tuple[str, str]) -> None:
    """A cylinder from `start` to `end` in the link's frame (URDF cylinders stand along z)."""
    span = end - start
    length = float(np.linalg.norm(span))
    d = span / length
    pitch, yaw = math.acos(max(-1.0, min(1.0, d[2]))), math.atan2(d[1], d[0])
    visual = ET.SubElement(link, "visual")
    _origin(visual, (start + end) / 2, (0.0, pitch, yaw))
    ET.SubElement(ET.SubElement(visual, "geometry"), "cylinder", radius=repr(radius),
                  length=repr(length))
    ET.SubElement(ET.SubElement(visual, "material", name=material[0]), "color", rgba=material[1])


def _segments(j: Joint) -> list[tuple[np.ndarray, np.ndarray, bool]]:
    """The straight pieces of joint j's link body in its frame, those of some length, each
    with whether it is a prismatic joint's telescopic tube. The link's frame is the previous
    DH frame moved by q: its body runs along z by d, then along the turned x by a (to the next
    DH frame's origin); a prismatic joint's tube stands above the point it moves."""
    elbow = np.array([0.0, 0.0, j.d])
    tip = elbow + j.a * np.array([math.cos(j.theta), math.sin(j.theta), 0.0])
    pieces = [(np.zeros(3), elbow, False), (elbow, tip, False)]
    if j.kind == "prismatic":
        pieces.insert(0, (np.zeros(3), np.array([0.0, 0.0, j.lower if j.flip else -j.lower]),
                          True))
    return [(a, b, tube) for a, b, tube in pieces if np.linalg.norm(b - a) > 1e-9]


def link_inertia(j: Joint) -> tuple[np.ndarray, np.ndarray]:
    """The centre of mass (m) and the inertia tensor about it (kg m^2) of joint j's link in its
    frame: its mass along its segments in proportion to their length, each a solid cylinder of
    the capsule's radius, or a solid sphere for a body of no length."""
    r, pieces = max(j.radius, MIN_RADIUS), _segments(j)
    if not pieces:
        return np.zeros(3), 0.4 * j.mass * r * r * np.eye(3)
    lengths = np.array([np.linalg.norm(b - a) for a, b, _ in pieces])
    masses = j.mass * lengths / lengths.sum()
    centres = np.array([(a + b) / 2 for a, b, _ in pieces])
    com = masses @ centres / j.mass
    inertia = np.zeros((3, 3))
    for (a, b, _), length, m, c in zip(pieces, lengths, masses, centres, strict=True):
        u = (b - a) / length
        axial = np.outer(u, u)
        inertia += m * (3 * r * r + length * length) / 12 * (np.eye(3) - axial) \
            + m * r * r / 2 * axial
        offset = c - com
        inertia += m * (offset @ offset * np.eye(3) - np.outer(offset, offset))
    return com, inertia


def _inertial(link: ET.Element, mass: float, com: np.ndarray, inertia: np.ndarray) -> None:
    inertial = ET.SubElement(link, "inertial")
    _origin(inertial, com, (0.0, 0.0, 0.0))
    ET.SubElement(inertial, "mass", value=repr(float(mass)))
    ET.SubElement(inertial, "inertia", **{f"i{'xyz'[p]}{'xyz'[q]}": repr(float(inertia[p, q]))
                                          for p, q in ((0, 0), (0, 1), (0, 2), (1, 1), (1, 2),
                                                       (2, 2))})


def _frame(root: ET.Element, name: str) -> None:
    """A link that is only a frame: of mass 0, so a simulator invents none for it."""
    _inertial(ET.SubElement(root, "link", name=name), 0.0, np.zeros(3), np.zeros((3, 3)))


def robot_urdf(robot: Robot) -> str:
    """The URDF text of `robot`: base_link -> one link per joint -> tool0."""
    root = ET.Element("robot", name=robot.name)
    root.append(ET.Comment(" generated from the DH model by dpso-teleop (app/urdf.py) "))
    _frame(root, BASE_LINK)
    parent, xyz, rpy = BASE_LINK, [0.0, 0.0, 0.0], [0.0, 0.0, 0.0]
    for j in robot.joints:
        link = ET.SubElement(root, "link", name=link_name(j))
        for start, end, tube in _segments(j):
            _rod(link, start, end, *((MAST_RADIUS, MAST) if tube else (LINK_RADIUS, STEEL)))
        _inertial(link, j.mass, *link_inertia(j))
        joint = ET.SubElement(root, "joint", name=j.name, type=j.kind)
        ET.SubElement(joint, "parent", link=parent)
        ET.SubElement(joint, "child", link=link_name(j))
        _origin(joint, xyz, rpy)
        ET.SubElement(joint, "axis", xyz=_numbers((0.0, 0.0, -1.0 if j.flip else 1.0)))
        ET.SubElement(joint, "limit", lower=repr(j.lower), upper=repr(j.upper),
                      effort=repr(j.effort), velocity=repr(j.max_velocity))
        parent = link_name(j)
        xyz, rpy = _dh_constant(j)
    _frame(root, TOOL_LINK)
    tool = ET.SubElement(root, "joint", name=f"{TOOL_LINK}_joint", type="fixed")
    ET.SubElement(tool, "parent", link=parent)
    ET.SubElement(tool, "child", link=TOOL_LINK)
    _origin(tool, xyz, rpy)
    ET.indent(root)
    return '<?xml version="1.0"?>\n' + ET.tostring(root, encoding="unicode")
