"""What every solver shares: the options it accepts and the result record it returns."""

from __future__ import annotations

import math
import random
import threading
import time
from dataclasses import dataclass, field
from functools import cached_property, lru_cache

import numpy as np

from app.cell import CellClearance
from app.errors import DpsoError
from app.ik.lm import tolerances
from app.ik.swarm_kernels import NO_CELL, OFFSET, STOP, WEIGHT
from app.pose import Target, pose_dict
from app.robot import Robot, Singularity
from app.solve_bounds import (
    DEFAULT_PRIORITY,
    MAX_TIME_BUDGET,
    MAX_TOLERANCE_ORIENTATION,
    MAX_TOLERANCE_POSITION,
    MIN_TIME_BUDGET,
    MIN_TOLERANCE,
    PAPER_TIME_ALLOWANCE,
    PAPER_TOLERANCE_ORIENTATION,
    PAPER_TOLERANCE_POSITION,
    PRIORITIES,
)

MASK64 = (1 << 64) - 1
MAX_STOP_DISTANCE = 1.0  # m: a keep-out wider than this would shut the arm out of its cell
# The fitness's clearance penalty (swarm_kernels.penalty), in the fitness's units (m, rad): a
# particle in collision ranks behind clear ones up to PENALTY_OFFSET from the target, and each
# centimetre deeper costs as much as PENALTY_WEIGHT centimetres of position error.
PENALTY_OFFSET = 0.5
PENALTY_WEIGHT = 10.0


class SolveError(DpsoError, ValueError):
    """A solve was asked with bad arguments; the message names the argument."""


class Cancel:
    """Stops a running solve early: its client went away, its batch hit the time cap, or the
    server is shutting down. The solvers poll it between rounds and swarm steps, so a solve
    stops within one round and still answers with its best joints so far. Compiled solves
    (a whole dpso solve is one call) poll `flag`, which set() raises."""

    def __init__(self) -> None:
        self._event = threading.Event()
        self._lock = threading.Lock()
        self.reason: str | None = None
        self.flag = np.zeros(1, dtype=np.uint8)

    def set(self, reason: str) -> None:
        """Cancel; the first reason given is the one reported."""
        with self._lock:
            if self.reason is None:
                self.reason = reason
                self.flag[0] = 1
                self._event.set()

    def is_set(self) -> bool:
        return self._event.is_set()


@dataclass(frozen=True)
class Keepout:
    """A cell the answers keep clear of: every checked pair of `clearance` (link-obstacle and
    non-adjacent link-link) at least stop_distance (m) apart, or the answer is not reached."""

    clearance: CellClearance
    stop_distance: float

    def __post_init__(self) -> None:
        if not isinstance(self.clearance, CellClearance):
            raise SolveError(f"clearance must be a CellClearance, got {type(self.clearance).__name__}")
        if not _finite_number(self.stop_distance) or not 0.0 <= self.stop_distance <= MAX_STOP_DISTANCE:
            raise SolveError(f"stop_distance must be in [0, {MAX_STOP_DISTANCE:g}] m, got "
                             f"{self.stop_distance!r}")

    @cached_property
    def cell(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """The kernels' `cell` argument (app/ik/swarm_kernels.py's layout), built once."""
        limits = np.empty(3)
        limits[STOP], limits[WEIGHT], limits[OFFSET] = (self.stop_distance, PENALTY_WEIGHT,
                                                        PENALTY_OFFSET)
        return (*self.clearance.kernel_arrays(), limits)

    def clear(self, joints: np.ndarray) -> bool:
        return self.clearance.distance(joints) >= self.stop_distance

    def blocked(self, joints: np.ndarray) -> str | None:
        """None when joints keep clear, else the closest pair, e.g. "elbow 0.004 m from
        vessel_wall (stop_distance 0.02 m)"."""
        closest = self.clearance.closest(joints)
        if closest.distance >= self.stop_distance:
            return None
        where = (f"{closest.distance:.3f} m from" if closest.distance >= 0.0
                 else f"{-closest.distance:.3f} m into")
        return f"{closest.link} {where} {closest.other} (stop_distance {self.stop_distance:g} m)"


@dataclass(frozen=True)
class SolveOptions:
    """Tolerances (m, rad), time budget (s), random seed, optional warm-start joints, the
    priority: "pose" (default) or "position" (app/ik/priority.py), and an optional cell to keep
    clear of (`clearance`: method dpso builds it into its search; every method's answer is
    checked against it)."""

    tolerance_position: float = PAPER_TOLERANCE_POSITION
    tolerance_orientation: float = PAPER_TOLERANCE_ORIENTATION
    time_budget: float = PAPER_TIME_ALLOWANCE
    random_seed: int | None = None
    seed_joints: np.ndarray | None = None
    record_history: bool = False
    cancel: Cancel | None = None
    priority: str = DEFAULT_PRIORITY
    clearance: Keepout | None = None

    def __post_init__(self) -> None:
        if self.clearance is not None and not isinstance(self.clearance, Keepout):
            raise SolveError(f"clearance must be a Keepout or None, got "
                             f"{type(self.clearance).__name__}")
        if not isinstance(self.priority, str) or self.priority not in PRIORITIES:
            raise SolveError(f"priority must be one of {list(PRIORITIES)}, got {self.priority!r}")
        for name, upper in (("tolerance_position", MAX_TOLERANCE_POSITION),
                            ("tolerance_orientation", MAX_TOLERANCE_ORIENTATION)):
            value = getattr(self, name)
            if not _finite_number(value) or not MIN_TOLERANCE <= value <= upper:
                raise SolveError(f"{name} must be in [{MIN_TOLERANCE:g}, {upper:g}], got {value!r}")
        if not _finite_number(self.time_budget) or not (
                MIN_TIME_BUDGET <= self.time_budget <= MAX_TIME_BUDGET):
            raise SolveError(f"time_budget must be in [{MIN_TIME_BUDGET:g}, {MAX_TIME_BUDGET:g}] s, "
                             f"got {self.time_budget!r}")
        if self.random_seed is not None and (isinstance(self.random_seed, bool)
                                             or not isinstance(self.random_seed, int)
                                             or self.random_seed < 0):
            raise SolveError(f"random_seed must be a non-negative integer, got {self.random_seed!r}")

    def random_state(self) -> np.ndarray:
        """The kernels' generator state: from random_seed (reproducible) or fresh entropy."""
        state = np.empty(1, dtype=np.uint64)  # then assigned: ~2x faster than np.array([...])
        state[0] = self._random_bits()
        return state

    def random_int64(self) -> int:
        """random_state's 64 bits as the int64 with the same bits (dpso_plain_solve's argument:
        a Python int numba converts without an array made for it)."""
        bits = self._random_bits()
        return bits - (1 << 64) if bits >> 63 else bits

    def _random_bits(self) -> int:
        return (random.getrandbits(64) if self.random_seed is None else self.random_seed) & MASK64


def _finite_number(value: object) -> bool:
    return isinstance(value, int | float) and not isinstance(value, bool) and math.isfinite(value)


class IKResult:
    """The one result record of every method (DESIGN.md's response fields).

    Cheap to make: the pose, the singularity measures and the wire form are computed on first
    use (the teleop loop and the benchmark mostly need the joints and errors only).
    `branch` is "local" when a warm start's local solve from seed_joints answered, "global" when
    the answer came from a search not tied to the seed (every cold solve, and a warm start whose
    local solve found nothing within tolerance).
    `reached` means both errors within tolerance; `position_reached` the position error alone
    (for a position-only target the two are the same). With a cell (SolveOptions.clearance)
    both also need the joints clear of it: otherwise `detail` names the closest pair.
    `priority` is the solve's.
    """

    __slots__ = ("_pose", "_singularity", "branch", "detail", "evaluations", "history", "iterations",
                 "joints", "method", "orientation_error", "position_error", "position_reached",
                 "priority", "reached", "robot", "solve_time_ms")

    def __init__(self, robot: Robot, joints: np.ndarray, reached: bool, position_error: float,
                 orientation_error: float, iterations: dict[str, int], evaluations: int,
                 solve_time_ms: float, method: str, branch: str,
                 history: list[float] | None = None, *, position_reached: bool | None = None,
                 priority: str = DEFAULT_PRIORITY, detail: str | None = None) -> None:
        self.robot, self.joints, self.reached = robot, joints, reached
        self.detail = detail
        self.position_reached = reached if position_reached is None else position_reached
        self.priority = priority
        self.position_error, self.orientation_error = position_error, orientation_error
        self.iterations, self.evaluations = iterations, evaluations
        self.solve_time_ms, self.method, self.branch = solve_time_ms, method, branch
        self.history = history or []
        self._pose: np.ndarray | None = None
        self._singularity: Singularity | None = None

    def __repr__(self) -> str:
        return (f"IKResult(method={self.method!r}, priority={self.priority!r}, "
                f"reached={self.reached}, position_reached={self.position_reached}, "
                f"branch={self.branch!r}, position_error={self.position_error:.3g}, "
                f"orientation_error={self.orientation_error:.3g}, joints={self.joints.tolist()})")

    @property
    def pose(self) -> np.ndarray:
        """Forward kinematics (4, 4) of the joints."""
        if self._pose is None:
            self._pose = self.robot.fk(self.joints)
        return self._pose

    @property
    def singularity(self) -> Singularity:
        if self._singularity is None:
            self._singularity = self.robot.singularity(self.joints)
        return self._singularity

    @property
    def manipulability(self) -> float:
        """Yoshikawa's sqrt(det(J J^T)) at the answer: 0 at a singularity."""
        return self.singularity.manipulability

    @property
    def min_singular_value(self) -> float:
        """The Jacobian's smallest singular value at the answer: 0 at a singularity."""
        return self.singularity.min_singular_value

    def as_dict(self) -> dict:
        return {"joints": self.joints.tolist(), "reached": self.reached,
                "position_reached": self.position_reached, "priority": self.priority,
                "position_error": self.position_error, "orientation_error": self.orientation_error,
                "iterations": dict(self.iterations), "evaluations": self.evaluations,
                "solve_time_ms": self.solve_time_ms, "method": self.method,
                "branch": self.branch, "manipulability": self.manipulability,
                "min_singular_value": self.min_singular_value, "pose": pose_dict(self.pose),
                "detail": self.detail}


def judged(robot: Robot, options: SolveOptions, tolerance_orientation: float, joints: np.ndarray,
           pos: float, ori: float, iterations: dict[str, int], evaluations: int,
           solve_time_ms: float, method: str, branch: str, history: list[float] | None = None,
           blocked: str | None = None) -> IKResult:
    """The result of settled joints with these errors: reached within the tolerances (and,
    with a cell, only clear of it: `blocked` names the closest pair otherwise)."""
    position_reached = pos <= options.tolerance_position and blocked is None
    return IKResult(robot, joints, position_reached and ori <= tolerance_orientation, pos, ori,
                    iterations, evaluations, solve_time_ms, method, branch, history,
                    position_reached=position_reached, priority=options.priority, detail=blocked)


@dataclass
class Attempt:
    """What a method hands back to the dispatcher: joints, how much work they cost, and whether
    they came from the local solve from seed_joints or from a search (IKResult.branch).
    `settled`: the (position, orientation) errors of joints the method already settled as the
    dispatcher would (finite, clipped, turned nearest the seed: `dh_kernels.finish`), or None."""

    joints: np.ndarray
    iterations: dict[str, int]
    evaluations: int
    history: list[float] = field(default_factory=list)
    branch: str = "global"
    settled: tuple[float, float] | None = None


@dataclass(frozen=True)
class Problem:
    """A validated solve: robot, target, options, and the validated seed joints (or None)."""

    robot: Robot
    target: Target
    options: SolveOptions
    seed: np.ndarray | None = None

    @property
    def orient(self) -> bool:
        return self.target.rotation is not None

    @property
    def goal(self) -> np.ndarray:
        """The target as the kernels' (4, 4) array."""
        return self.target.goal

    @property
    def tolerance_orientation(self) -> float:
        return orientation_tolerance(self.options, self.orient)

    def within(self, pos_err: float, ori_err: float) -> bool:
        return pos_err <= self.options.tolerance_position and ori_err <= self.tolerance_orientation

    @property
    def cell(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """The kernels' `cell` argument: the keep-out's, or NO_CELL."""
        keepout = self.options.clearance
        return NO_CELL if keepout is None else keepout.cell

    def clear(self, q: np.ndarray) -> bool:
        """True when q keeps clear of the cell (always, without one)."""
        keepout = self.options.clearance
        return keepout is None or keepout.clear(q)

    def out_of_time(self, deadline: float) -> bool:
        """Past the deadline, or cancelled: the solver stops and answers its best so far."""
        cancel = self.options.cancel
        return time.perf_counter() >= deadline or (cancel is not None and cancel.is_set())

    def tolerances(self, margin: float) -> np.ndarray:
        """[tolerance p, o, then margin * each (never below MIN_TOLERANCE)]: what the kernels
        count as reached, and the tighter figure a polish aims at (shared: do not modify)."""
        return _tolerances(self.options.tolerance_position, self.tolerance_orientation, margin)


def orientation_tolerance(options: SolveOptions, orient: bool) -> float:
    """Orientation tolerance the kernels test; position-only targets always pass it."""
    return options.tolerance_orientation if orient else math.inf


@lru_cache(maxsize=64)
def _tolerances(position: float, orientation: float, margin: float) -> np.ndarray:
    """Cached: a handful of tolerances serve every solve, and building the array costs ~2 us."""
    return tolerances(float(position), float(orientation), float(margin))  # one compiled version
