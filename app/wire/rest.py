"""The REST contract of DESIGN.md as pydantic models: validation errors name the field.

Requests are checked here, at the edge; `server.rest` turns them into the solver's arguments."""

from __future__ import annotations

import math
from typing import Annotated, Literal

from pydantic import BaseModel, ConfigDict, Field, ValidationInfo, field_validator, model_validator

from app.pose import Target
from app.solve_bounds import (
    MAX_POSITION,
    MAX_TIME_BUDGET,
    MAX_TOLERANCE_ORIENTATION,
    MAX_TOLERANCE_POSITION,
    METHOD_NAMES,
    MIN_TIME_BUDGET,
    MIN_TOLERANCE,
    PAPER_TIME_ALLOWANCE,
    PAPER_TOLERANCE_ORIENTATION,
    PAPER_TOLERANCE_POSITION,
    POSITION_PRIORITY_METHODS,
)
from app.wire.teleop import ClearanceOut

# Every number on the wire is a JSON number (strict: no "1", no true; ints are fine for floats),
# finite, and within +-MAX_NUMBER: past that nothing about this arm makes sense, and squares of
# bigger numbers overflow. Positions are in metres, angles and revolute joints in radians.
MAX_NUMBER = MAX_POSITION
MAX_DOF = 32  # longest joint vector accepted; the robot checks its own length
MIN_QUATERNION_NORM = 1e-6
MAX_RANDOM_SEED = 2**63 - 1
MAX_BATCH = 1000
MAX_METHOD_NAME = 64

Number = Annotated[float, Field(strict=True, allow_inf_nan=False, ge=-MAX_NUMBER, le=MAX_NUMBER)]
Vec3 = Annotated[list[Number], Field(min_length=3, max_length=3)]
Vec4 = Annotated[list[Number], Field(min_length=4, max_length=4)]
Joints = Annotated[list[Number], Field(min_length=1, max_length=MAX_DOF)]
BOUNDS = f"Numbers are finite and within +-{MAX_NUMBER:g}."


class Strict(BaseModel):
    """Unknown fields are errors, and numbers must be JSON numbers."""

    model_config = ConfigDict(extra="forbid", strict=True)


class Tolerance(Strict):
    position: float = Field(PAPER_TOLERANCE_POSITION, allow_inf_nan=False, ge=MIN_TOLERANCE,
                            le=MAX_TOLERANCE_POSITION,
                            description=f"Position tolerance, metres, in [{MIN_TOLERANCE:g}, "
                                        f"{MAX_TOLERANCE_POSITION:g}] (paper: 0.005).")
    orientation: float = Field(PAPER_TOLERANCE_ORIENTATION, allow_inf_nan=False, ge=MIN_TOLERANCE,
                               le=MAX_TOLERANCE_ORIENTATION,
                               description=f"Geodesic orientation tolerance, radians, in "
                                           f"[{MIN_TOLERANCE:g}, pi] (paper: 0.008).")


class SolveRequest(Strict):
    """One IK target. Neither rpy nor quaternion means position-only IK."""

    model_config = ConfigDict(json_schema_extra={"examples": [
        {"position": [-1.99, 0.642, -3.14], "rpy": [-2.35, -0.82, -1.74]},
        {"position": [1.62, 1.62, -5.0], "quaternion": [0.5, -0.5, 0.5, 0.5], "method": "dpso",
         "tolerance": {"position": 1e-6, "orientation": 1e-6}, "random_seed": 7},
    ]})
    position: Vec3 = Field(description="Target position [x, y, z] in metres, base frame (z up; "
                                       "the mast extends downward, so reachable z is negative). "
                                       + BOUNDS)
    rpy: Vec3 | None = Field(None, description="Orientation as intrinsic X-Y-Z roll, pitch, yaw "
                                               "(R = Rx Ry Rz), radians. " + BOUNDS)
    quaternion: Vec4 | None = Field(None, description="Orientation as a quaternion [w, x, y, z], "
                                                      f"normalised here; its norm must be at least "
                                                      f"{MIN_QUATERNION_NORM:g}. " + BOUNDS)
    method: str = Field("dpso", max_length=MAX_METHOD_NAME, json_schema_extra={"enum": sorted(METHOD_NAMES)},
                        description=f"Solver: one of {sorted(METHOD_NAMES)}.")
    seed_joints: Joints | None = Field(
        None, description="Warm start [d1, th2..th6], inside the joint limits: the answer stays "
                          "near it.")
    tolerance: Tolerance = Field(default_factory=Tolerance)
    time_budget: float = Field(PAPER_TIME_ALLOWANCE, allow_inf_nan=False, ge=MIN_TIME_BUDGET,
                               le=MAX_TIME_BUDGET,
                               description=f"Seconds the solver may spend, in [{MIN_TIME_BUDGET:g}, "
                                           f"{MAX_TIME_BUDGET:g}] (paper: 0.25).")
    random_seed: int | None = Field(None, ge=0, le=MAX_RANDOM_SEED,
                                    description="Makes the answer reproducible; 0 to 2^63 - 1.")
    priority: Literal["pose", "position"] = Field(
        "pose", description="pose: both errors alike (`reached` or the best compromise). "
                            "position: the position within its tolerance whenever it is "
                            "reachable, and there the smallest orientation error the arm allows "
                            "(`position_reached`, `orientation_error`); method "
                            f"{' or '.join(sorted(POSITION_PRIORITY_METHODS))} only.")
    clearance: bool = Field(True, description="With a cell loaded (`GET /cell`), keep every "
                                              "checked pair at least `stop_distance` apart: an "
                                              "answer that cannot is `reached: false` with "
                                              "`detail` naming the closest pair. false: ignore "
                                              "the cell for this call.")

    @field_validator("priority")
    @classmethod
    def _priority_method(cls, value: str, info: ValidationInfo) -> str:
        method = info.data.get("method")
        if value == "position" and method is not None and method not in POSITION_PRIORITY_METHODS:
            raise ValueError(f"'position' is solved by method {sorted(POSITION_PRIORITY_METHODS)} "
                             f"only, got method {method!r}")
        return value

    @field_validator("method")
    @classmethod
    def _known_method(cls, value: str) -> str:
        if value not in METHOD_NAMES:
            raise ValueError(f"unknown method {value!r}; choose one of {sorted(METHOD_NAMES)}")
        return value

    @field_validator("quaternion")
    @classmethod
    def _not_zero(cls, value: list[float] | None) -> list[float] | None:
        if value is not None and math.hypot(*value) < MIN_QUATERNION_NORM:
            raise ValueError(f"the norm must be at least {MIN_QUATERNION_NORM:g} (this is no rotation)")
        return value

    @model_validator(mode="after")
    def _one_orientation(self) -> SolveRequest:
        if self.rpy is not None and self.quaternion is not None:
            raise ValueError("give rpy or quaternion, not both")
        return self

    def target(self) -> Target:
        return Target.build(self.position, self.rpy, self.quaternion)


class PoseOut(BaseModel):
    position: list[float] = Field(description="[x, y, z], metres.")
    rpy: list[float] = Field(description="Intrinsic X-Y-Z roll, pitch, yaw, radians.")
    quaternion: list[float] = Field(description="[w, x, y, z], w >= 0.")


class SolveResponse(BaseModel):
    joints: list[float] = Field(description="[d1 (m), th2..th6 (rad)], inside the limits.")
    reached: bool = Field(description="Both errors within tolerance (with a cell, and the joints "
                                      "clear of it: else `detail` says why not).")
    position_reached: bool = Field(description="The position error within tolerance (for a "
                                               "position-only target the same as `reached`; "
                                               "with a cell, and the joints clear of it).")
    priority: Literal["pose", "position"] = Field(description="The request's priority.")
    position_error: float = Field(description="Euclidean distance to the target, metres.")
    orientation_error: float = Field(description="Geodesic angle to the target, radians.")
    iterations: dict[str, int] = Field(description="Iterations per phase of the method.")
    evaluations: int = Field(description="Forward-kinematics evaluations spent.")
    solve_time_ms: float
    method: str
    branch: Literal["local", "global"] = Field(
        description="local: a warm start's local solve from seed_joints answered (the joints "
                    "stay on the seed's branch); global: the answer came from a search not tied "
                    "to the seed (every cold solve, and a warm start with no local answer).")
    manipulability: float = Field(description="sqrt(det(J J^T)) of the geometric Jacobian at "
                                              "`joints`: 0 at a singularity.")
    min_singular_value: float = Field(description="The Jacobian's smallest singular value at "
                                                  "`joints`: 0 at a singularity.")
    pose: PoseOut = Field(description="Forward kinematics of `joints`.")
    detail: str | None = Field(None, description="With a cell: the closest pair when the "
                                                 "answer is inside its `stop_distance` (then not "
                                                 "reached), e.g. \"elbow 0.004 m from vessel "
                                                 "(stop_distance 0.02 m)\"; null otherwise.")


class BatchRequest(Strict):
    targets: list[SolveRequest] = Field(min_length=1, max_length=MAX_BATCH,
                                        description=f"Up to {MAX_BATCH} targets.")
    chain: bool = Field(False, description="Solve as a trajectory: each target is warm-started "
                                           "from the previous answer (continuous joints).")


class BatchResponse(BaseModel):
    results: list[SolveResponse] = Field(description="One per target solved, in order; fewer "
                                                     "than the targets when `complete` is false.")
    reached: int = Field(description="How many targets were reached.")
    solve_time_ms: float
    complete: bool = Field(True, description="False when the batch was stopped before every "
                                             "target had its full solve (see `detail`).")
    detail: str | None = Field(None, description="Why the batch stopped early, e.g. the batch "
                                                 "time cap.")


class CapsuleOut(BaseModel):
    link: str = Field(description="The link: its joint's name.")
    radius: float = Field(description="Metres around the segment a-b.")
    a: list[float] = Field(description="[x, y, z] of the segment's first end, metres, world.")
    b: list[float] = Field(description="[x, y, z] of its other end.")


class LinkOut(BaseModel):
    link: str
    radius: float = Field(description="The capsule's radius, metres (the robot JSON's `radius`).")


class ObstacleOut(BaseModel):
    """One obstacle as the cell file gives it (the fields its kind has; the others null)."""

    name: str
    kind: Literal["box", "sphere", "cylinder", "plane"]
    center: list[float] | None = Field(None, description="Solids: the centre, metres.")
    size: list[float] | None = Field(None, description="Box: full edge lengths along its axes.")
    rpy: list[float] | None = Field(None, description="Box, cylinder: orientation about the "
                                                      "centre (intrinsic X-Y-Z, radians).")
    radius: float | None = Field(None, description="Sphere, cylinder.")
    length: float | None = Field(None, description="Cylinder: along its own z axis.")
    point: list[float] | None = Field(None, description="Plane: a point on it.")
    normal: list[float] | None = Field(None, description="Plane: the unit normal, towards the "
                                                         "free side.")


class CellResponse(BaseModel):
    """The cell the station keeps the arm clear of. Without a cell (`serve` without `--cell`):
    `cell` null, no obstacles and no pairs (nothing is checked); `links` and the distances are
    still given (what a cell would use)."""

    cell: str | None = Field(description="The cell's name; null: no cell loaded.")
    obstacles: list[ObstacleOut]
    links: list[LinkOut] = Field(description="The arm's link capsules, in chain order.")
    slow_distance: float = Field(description="Metres: closer than this, a pair's approach is "
                                             "slowed (teleop).")
    stop_distance: float = Field(description="Metres: a pair's approach stops here; IK answers "
                                             "keep every pair at least this far apart.")
    pairs: list[tuple[str, str]] = Field(description="Every pair checked: (link, obstacle), then "
                                                     "(link, link) for links that are not "
                                                     "neighbours along the chain.")


class FKRequest(Strict):
    model_config = ConfigDict(json_schema_extra={"examples": [{"joints": [5, 0, 0, 0.5, 0.5, 0]}]})
    joints: Joints = Field(description="[d1 (m), th2..th6 (rad)]. " + BOUNDS)


class FKResponse(BaseModel):
    joints: list[float] = Field(description="The joints asked, as given.")
    pose: PoseOut = Field(description="The end effector's pose.")
    within_limits: bool = Field(description="Every joint inside its limits.")
    capsules: list[CapsuleOut] = Field(description="Each link's capsule at `joints`, in chain "
                                                   "order (a link with no length has none).")
    clearance: ClearanceOut | None = Field(description="The closest checked pair at `joints` "
                                                       "(null without a cell).")


def state_joint_count(spec: dict, dof: int) -> dict:
    """Write the robot's joint count into an OpenAPI spec (in place), which the models cannot:
    they serve any robot, and only the running app knows which one."""
    models = spec["components"]["schemas"]
    for model, name in (("FKRequest", "joints"), ("SolveRequest", "seed_joints")):
        field = models[model]["properties"][name]
        for variant in field.get("anyOf", [field]):
            if variant.get("type") == "array":
                variant.update(minItems=dof, maxItems=dof)
    return spec


def describe_validation_error(exc: Exception) -> str:
    """One line naming each bad field, e.g. "position: List should have at least 3 items"."""
    errors = getattr(exc, "errors", None)
    if errors is None:
        return str(exc)
    parts = []
    for err in errors():
        if err.get("type") == "json_invalid":  # its loc is a character offset, not a field
            reason = err.get("ctx", {}).get("error", "")
            parts.append(f"request: the body is not valid JSON ({reason})")
            continue
        where = ".".join(str(p) for p in err.get("loc", ()) if p != "body") or "request"
        parts.append(f"{where}: {err.get('msg', 'invalid')}")
    return "; ".join(parts)
