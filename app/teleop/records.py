"""The session's two records: its configuration, and the snapshot every client is told.

Apart from the session, so that what only needs the records (the settings, the wire form of a
state) does not load the session, the solvers and their compiled kernels.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import NamedTuple

import numpy as np

from app.pose import Target
from app.teleop.mapping import PadMapping
from app.wire.statuses import MOVING


@dataclass(frozen=True)
class TeleopConfig:
    mapping: PadMapping = field(default_factory=PadMapping)
    stale_after: float = 0.25  # s without a fresh sample -> hold, "stale"
    takeover_after: float = 2.0  # s of staleness after which another client may take control
    default_dt: float = 1 / 60  # s, the first step's length
    max_dt: float = 0.05  # s: one step never carries more than this much motion
    solve_budget: float = 0.004  # s per step at most, shared by its solves (60 Hz: 16 ms in all)
    min_solve_budget: float = 0.001  # s: and at least this, however fast samples come
    # Rate mode moves the target a little per step, so an IK answer further than this (in
    # seconds of motion at joint speed limits) is a jump to another branch and is refused.
    max_branch_jump: float = 0.25
    tolerance_position: float = 1e-4
    tolerance_orientation: float = 1e-3
    # Singularity slow-down (rate mode, MoveIt Servo's idea): while a step would bring the
    # Jacobian's smallest singular value further down, below `singularity_slow` the commanded
    # speed is scaled linearly down to `singularity_floor` of itself at `singularity_stop`, and
    # held there, so the arm creeps through the singular surface instead of lunging (the joint
    # speed limits then slow it more). A step away from the singularity is never scaled.
    singularity_slow: float = 0.08
    singularity_stop: float = 0.02
    singularity_floor: float = 0.2
    # Collision avoidance (with a cell, `serve --cell`): each checked pair's approach is slowed
    # from `slow_distance` (m) down to a stop at `stop_distance` (m); away or along, not slowed.
    slow_distance: float = 0.10
    stop_distance: float = 0.02


class Clearance(NamedTuple):
    """The closest checked pair of a state: distance (m, <= 0 in contact), link, other (an
    obstacle or a link)."""

    distance: float
    link: str
    other: str


@dataclass(frozen=True)
class TeleopState:
    """One snapshot of the session: what every client is told (the wire form is the server's)."""

    seq: int
    joints: np.ndarray
    target: Target
    pose: np.ndarray  # forward kinematics of `joints`, (4, 4)
    reached: bool
    position_error: float
    orientation_error: float
    solve_time_ms: float
    status: str
    message: str
    mode: str
    speed: str
    deadman: bool
    estop: bool
    estop_reason: str | None
    needs_rearm: bool
    operator: str | None
    sample_rate: float
    client_time: float | None
    manipulability: float  # at `joints`: 0 at a singularity
    min_singular_value: float
    generation: int  # the e-stop latch's generation it was built under (newer states win)
    velocities: np.ndarray  # the arm's measured joint velocities (m/s, rad/s)
    time: float  # the station's monotonic clock at the step this state follows (s)
    stop_joints: np.ndarray  # where a controlled stop started now would bring the arm to rest
    clearance: Clearance | None = None  # the closest pair at `joints` (None: no cell loaded)

    @property
    def moving(self) -> bool:
        return self.status in MOVING
