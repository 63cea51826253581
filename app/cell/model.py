"""The cell's obstacles as validated values: box, sphere, cylinder, plane.

Rotations are `rpy` in the station's one convention (app/pose.py: intrinsic X-Y-Z, the same as
every target's), applied about the obstacle's centre; a cylinder's axis is its local z. A plane
is a half-space: the side its normal points to is free, the other side is solid (a floor, a
wall that goes on).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from app.errors import DpsoError
from app.pose import rpy_to_matrix

KINDS = ("box", "sphere", "cylinder", "plane")


class CellError(DpsoError, ValueError):
    """A cell file or obstacle is invalid; the message names the line and the field."""


def _vector(value: tuple[float, ...]) -> list[float]:
    return [float(v) for v in value]


@dataclass(frozen=True)
class Obstacle:
    """What every obstacle has: a unique name, and a pose (centre, rpy) for the solids."""

    name: str
    center: tuple[float, float, float]

    @property
    def kind(self) -> str:
        return type(self).__name__.lower()

    @property
    def rotation(self) -> np.ndarray:
        """World from the obstacle's own axes."""
        return np.eye(3)

    def as_dict(self) -> dict:
        return {"name": self.name, "kind": self.kind, "center": _vector(self.center)}


@dataclass(frozen=True)
class Box(Obstacle):
    size: tuple[float, float, float]
    rpy: tuple[float, float, float] = (0.0, 0.0, 0.0)

    @property
    def rotation(self) -> np.ndarray:
        return rpy_to_matrix(np.array(self.rpy))

    def as_dict(self) -> dict:
        return {**super().as_dict(), "size": _vector(self.size), "rpy": _vector(self.rpy)}


@dataclass(frozen=True)
class Sphere(Obstacle):
    radius: float

    def as_dict(self) -> dict:
        return {**super().as_dict(), "radius": self.radius}


@dataclass(frozen=True)
class Cylinder(Obstacle):
    radius: float
    length: float
    rpy: tuple[float, float, float] = (0.0, 0.0, 0.0)

    @property
    def rotation(self) -> np.ndarray:
        return rpy_to_matrix(np.array(self.rpy))

    def as_dict(self) -> dict:
        return {**super().as_dict(), "radius": self.radius, "length": self.length,
                "rpy": _vector(self.rpy)}


@dataclass(frozen=True)
class Plane:
    """A half-space: `point` on its boundary, unit `normal` towards the free side."""

    name: str
    point: tuple[float, float, float]
    normal: tuple[float, float, float]

    kind = "plane"

    def as_dict(self) -> dict:
        return {"name": self.name, "kind": self.kind, "point": _vector(self.point),
                "normal": _vector(self.normal)}


@dataclass(frozen=True)
class Cell:
    """A named list of obstacles (their names unique)."""

    name: str
    obstacles: tuple[Box | Sphere | Cylinder | Plane, ...]

    def as_dict(self) -> dict:
        return {"name": self.name, "obstacles": [o.as_dict() for o in self.obstacles]}
