"""The arm's link capsules in a cell, and the clearance between every checked pair.

Capsules: each joint's link as the scene draws it, a segment along z_{i-1} by d_i and one along
x_i by a_i, swept by the joint's `radius`; a segment that can have no length (d or a is 0 and
not moved by a prismatic joint) is left out, so the paper's arm has four: mast, upper_arm,
elbow (the forearm), tool. Pairs checked: every capsule against every obstacle, and every two
capsules that are not neighbours along the chain (neighbours share a joint, so they always
touch): for the paper's arm mast-elbow, mast-tool, upper_arm-tool.
"""

from __future__ import annotations

import math
from typing import NamedTuple

import numpy as np

from app.cell import kernels as ck
from app.cell.model import Box, Cell, Cylinder, Plane, Sphere
from app.robot import Joint, Robot, RobotError

SWEEP_STEPS = 200
AABB_SLACK = 1e-9  # m: rounding never lets a bounding box cut into its obstacle


class Capsule(NamedTuple):
    """One link capsule: its link (joint) name, which DH segment, its radius (m)."""

    link: str
    joint: int
    part: str  # "d" (along z_{i-1}) or "a" (along x_i)
    radius: float


class Closest(NamedTuple):
    """The closest checked pair: distance (m, <= 0 when they touch or overlap), the link, the
    other (an obstacle or a link), their closest points and the unit normal from the link
    towards the other (the direction in which the link approaches it)."""

    distance: float
    link: str
    other: str
    link_point: np.ndarray
    other_point: np.ndarray
    normal: np.ndarray


class Sweep(NamedTuple):
    """A swept check: the fraction of the straight joint path proven to keep every pair at least
    the margin apart (1.0: all of it), and the pair that bounded the check's last step: where it
    stopped short, the pair within the margin."""

    clear_fraction: float
    limit: Closest


def link_capsules(robot: Robot) -> tuple[Capsule, ...]:
    """The robot's capsules in chain order (the module's docstring says which)."""
    caps = []
    for j, joint in enumerate(robot.joints):
        if joint.d != 0.0 or joint.kind == "prismatic":
            caps.append(Capsule(joint.name, j, "d", joint.radius))
        if joint.a != 0.0:
            caps.append(Capsule(joint.name, j, "a", joint.radius))
    return tuple(caps)


def _obstacle_row(obstacle: Box | Sphere | Cylinder | Plane) -> np.ndarray:
    """The kernels' row: kind, centre, rotation, parameters and the bounds that let a pair be
    skipped (a capsule, a sphere and an axis-aligned box, each holding the obstacle)."""
    row = np.zeros(ck.OBSTACLE_COLUMNS)
    if isinstance(obstacle, Plane):
        row[ck.KIND] = ck.PLANE
        row[ck.CENTRE:ck.CENTRE + 3] = obstacle.point
        row[ck.PARAMS:ck.PARAMS + 3] = obstacle.normal
        return row
    R = obstacle.rotation
    centre = np.array(obstacle.center)
    row[ck.CENTRE:ck.CENTRE + 3] = centre
    row[ck.ROTATION:ck.ROTATION + 9] = R.ravel()
    if isinstance(obstacle, Sphere):
        row[ck.KIND] = ck.SPHERE
        row[ck.PARAMS] = obstacle.radius
        axis, half, bound = np.zeros(3), 0.0, obstacle.radius
        extent = np.full(3, obstacle.radius)
    elif isinstance(obstacle, Cylinder):
        row[ck.KIND] = ck.CYLINDER
        row[ck.PARAMS:ck.PARAMS + 2] = obstacle.radius, obstacle.length / 2
        axis, half, bound = R[:, 2], obstacle.length / 2, obstacle.radius
        extent = half * np.abs(axis) + bound * np.sqrt(np.clip(1 - axis**2, 0.0, 1.0))
    else:
        row[ck.KIND] = ck.BOX
        halves = np.array(obstacle.size) / 2
        row[ck.PARAMS:ck.PARAMS + 3] = halves
        longest = int(np.argmax(halves))
        axis, half = R[:, longest], halves[longest]
        bound = float(np.linalg.norm(np.delete(halves, longest)))
        extent = np.abs(R) @ halves
    row[ck.BOUND_A:ck.BOUND_A + 3] = centre - half * axis
    row[ck.BOUND_B:ck.BOUND_B + 3] = centre + half * axis
    row[ck.BOUND_RADIUS] = bound
    row[ck.SPHERE_RADIUS] = np.hypot(half, bound)
    row[ck.LOW:ck.LOW + 3] = centre - extent - AABB_SLACK
    row[ck.HIGH:ck.HIGH + 3] = centre + extent + AABB_SLACK
    return row


def _reach(robot: Robot, caps: tuple[Capsule, ...]) -> np.ndarray:
    """(dof, capsules): how fast each joint can move each capsule's points, per unit of the joint
    (the swept check's bound). 0 when the joint does not move it (a joint after it, or a
    revolute joint's own d segment, which lies on its axis); 1 for a prismatic joint; for a
    revolute one, the farthest the capsule gets from the joint's origin: the links' lengths from
    that joint to the capsule at their longest, plus its radius."""
    def longest(j: Joint, a: bool = True) -> float:
        d = abs(j.d) if j.kind == "revolute" else max(abs(j.d + (-v if j.flip else v))
                                                      for v in (j.lower, j.upper))
        return d + (abs(j.a) if a else 0.0)

    reach = np.zeros((robot.dof, len(caps)))
    for k, cap in enumerate(caps):
        joint = robot.joints[cap.joint]
        extent = longest(joint, cap.part == "a") + cap.radius
        for i in range(cap.joint + 1):
            moved = robot.joints[i]
            if i == cap.joint and moved.kind == "revolute" and cap.part == "d":
                continue
            reach[i, k] = 1.0 if moved.kind == "prismatic" else sum(
                longest(j) for j in robot.joints[i:cap.joint]) + extent
    return reach


class CellClearance:
    """A robot in a cell: the clearance of its capsules, one compiled call per configuration."""

    def __init__(self, robot: Robot, cell: Cell) -> None:
        self.robot = robot
        self.cell = cell
        self.capsules = link_capsules(robot)
        self._caps = np.array([[c.joint, ck.PART_D if c.part == "d" else ck.PART_A, c.radius]
                               for c in self.capsules], dtype=float).reshape(-1, 3)
        self._obstacles = np.array([_obstacle_row(o) for o in cell.obstacles],
                                   dtype=float).reshape(-1, ck.OBSTACLE_COLUMNS)
        self._reach = _reach(robot, self.capsules)
        self._link_names = [c.link for c in self.capsules]
        self._obstacle_names = [o.name for o in cell.obstacles]

    def _joints(self, q: object, field: str = "joints") -> np.ndarray:
        """q as the kernels read it; the wrong length is refused (they would read past it)."""
        arr = np.ascontiguousarray(q, dtype=float)
        if arr.shape != (self.robot.dof,):
            raise RobotError(f"{field} must have {self.robot.dof} numbers, got shape {arr.shape}")
        return arr

    def pairs(self) -> list[tuple[str, str]]:
        """Every pair checked: (link, obstacle) then (link, link)."""
        names = [c.link for c in self.capsules]
        return [*((n, o.name) for n in names for o in self.cell.obstacles),
                *((names[k], names[m]) for k in range(len(names)) for m in range(k + 2, len(names)))]

    def capsule_ends(self, q: np.ndarray) -> np.ndarray:
        """(n, 2, 3): each capsule's segment end points a, b in world coordinates."""
        ends = np.empty((len(self.capsules), 6))
        ck.capsule_ends(self._joints(q), self.robot.model, self._caps, ends)
        return ends.reshape(-1, 2, 3)

    def distance(self, q: np.ndarray) -> float:
        """The closest pair's distance alone (the cheapest call)."""
        return float(ck.clearance(self._joints(q), self.robot.model, self._caps, self._obstacles,
                                  np.empty(ck.OUT_SIZE)))

    def closest(self, q: np.ndarray) -> Closest:
        """The closest checked pair for joints q."""
        out = np.empty(ck.OUT_SIZE)
        ck.clearance(self._joints(q), self.robot.model, self._caps, self._obstacles, out)
        return self._named(out)

    def sweep(self, q0: np.ndarray, q1: np.ndarray, margin: float = 0.0) -> Sweep:
        """Check the straight joint path q0 -> q1, not just its ends (a thin wall between them)."""
        out = np.empty(ck.OUT_SIZE)
        fraction = ck.sweep(self._joints(q0, "q0"), self._joints(q1, "q1"), self.robot.model,
                            self._caps, self._obstacles, self._reach, float(margin), SWEEP_STEPS,
                            out)
        return Sweep(float(fraction), self._named(out))

    def _named(self, out: np.ndarray) -> Closest:
        if math.isinf(out[ck.DISTANCE]):  # no pair to check (no obstacles, no far links)
            return Closest(math.inf, "", "", np.zeros(3), np.zeros(3), np.zeros(3))
        # out is this call's own array: the points are views of it, not copies.
        distance, link, other, other_is_link = out[:ck.LINK_POINT].tolist()
        names = self._link_names if other_is_link > 0.5 else self._obstacle_names
        return Closest(distance, self._link_names[int(link)], names[int(other)],
                       out[ck.LINK_POINT:ck.LINK_POINT + 3], out[ck.OTHER_POINT:ck.OTHER_POINT + 3],
                       out[ck.NORMAL:ck.NORMAL + 3])
