"""What every solver shares: the options it accepts and the result record it returns."""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from functools import cached_property

import numpy as np

from app.pose import Target, pose_dict
from app.robot import Robot

PAPER_TOLERANCE_POSITION = 0.005  # E_p, m
PAPER_TOLERANCE_ORIENTATION = 0.008  # E_o, rad
PAPER_TIME_ALLOWANCE = 0.25  # t_allow, s
MIN_TOLERANCE = 1e-12
MAX_TIME_BUDGET = 10.0


class SolveError(ValueError):
    """A solve was asked with bad arguments; the message names the argument."""


@dataclass(frozen=True)
class SolveOptions:
    """Tolerances (m, rad), time budget (s), random seed and optional warm-start joints."""

    tolerance_position: float = PAPER_TOLERANCE_POSITION
    tolerance_orientation: float = PAPER_TOLERANCE_ORIENTATION
    time_budget: float = PAPER_TIME_ALLOWANCE
    random_seed: int | None = None
    seed_joints: np.ndarray | None = None
    record_history: bool = False

    def __post_init__(self) -> None:
        for name in ("tolerance_position", "tolerance_orientation"):
            value = getattr(self, name)
            if not _finite_number(value) or value < MIN_TOLERANCE:
                raise SolveError(f"{name} must be a finite number >= {MIN_TOLERANCE:g}, got {value!r}")
        if not _finite_number(self.time_budget) or not 0 < self.time_budget <= MAX_TIME_BUDGET:
            raise SolveError(f"time_budget must be in (0, {MAX_TIME_BUDGET:g}] s, "
                             f"got {self.time_budget!r}")
        if self.random_seed is not None and (isinstance(self.random_seed, bool)
                                             or not isinstance(self.random_seed, int)
                                             or self.random_seed < 0):
            raise SolveError(f"random_seed must be a non-negative integer, got {self.random_seed!r}")

    def rng(self) -> np.random.Generator:
        return np.random.default_rng(self.random_seed)


def _finite_number(value: object) -> bool:
    return isinstance(value, int | float) and not isinstance(value, bool) and math.isfinite(value)


@dataclass
class IKResult:
    """The one result record of every method (DESIGN.md's response fields)."""

    joints: np.ndarray
    reached: bool
    position_error: float
    orientation_error: float
    iterations: dict[str, int]
    evaluations: int
    solve_time_ms: float
    method: str
    pose: np.ndarray = field(repr=False, default_factory=lambda: np.eye(4))
    history: list[float] = field(default_factory=list, repr=False)

    def as_dict(self) -> dict:
        return {"joints": self.joints.tolist(), "reached": self.reached,
                "position_error": self.position_error, "orientation_error": self.orientation_error,
                "iterations": dict(self.iterations), "evaluations": self.evaluations,
                "solve_time_ms": self.solve_time_ms, "method": self.method,
                "pose": pose_dict(self.pose)}


@dataclass
class Attempt:
    """What a method hands back to the dispatcher: joints and how much work they cost."""

    joints: np.ndarray
    iterations: dict[str, int]
    evaluations: int
    history: list[float] = field(default_factory=list)


@dataclass(frozen=True)
class Problem:
    """A validated solve: robot, target as contiguous arrays for the kernels, and options."""

    robot: Robot
    target: Target
    options: SolveOptions

    @property
    def orient(self) -> bool:
        return self.target.rotation is not None

    @cached_property
    def target_rotation(self) -> np.ndarray:
        R = self.target.rotation
        return np.ascontiguousarray(np.eye(3) if R is None else R)

    @cached_property
    def target_position(self) -> np.ndarray:
        return np.ascontiguousarray(self.target.position)

    @property
    def tolerance_orientation(self) -> float:
        """Orientation tolerance the kernels test; position-only targets always pass it."""
        return self.options.tolerance_orientation if self.orient else math.inf

    def within(self, pos_err: float, ori_err: float) -> bool:
        return pos_err <= self.options.tolerance_position and ori_err <= self.tolerance_orientation
