"""The wire contract of DESIGN.md as pydantic models: validation errors name the field."""

from __future__ import annotations

from typing import Annotated, Literal

from pydantic import BaseModel, ConfigDict, Field, field_validator, model_validator

from app.ik import METHODS, SolveOptions
from app.ik.base import (
    MAX_TIME_BUDGET,
    MIN_TOLERANCE,
    PAPER_TIME_ALLOWANCE,
    PAPER_TOLERANCE_ORIENTATION,
    PAPER_TOLERANCE_POSITION,
)
from app.pose import Target

Finite = Annotated[float, Field(allow_inf_nan=False)]
Vec3 = Annotated[list[Finite], Field(min_length=3, max_length=3)]
Vec4 = Annotated[list[Finite], Field(min_length=4, max_length=4)]
MAX_BATCH = 1000


class Tolerance(BaseModel):
    model_config = ConfigDict(extra="forbid")
    position: Finite = Field(PAPER_TOLERANCE_POSITION, ge=MIN_TOLERANCE,
                             description="Position tolerance, metres (paper: 0.005).")
    orientation: Finite = Field(PAPER_TOLERANCE_ORIENTATION, ge=MIN_TOLERANCE,
                                description="Geodesic orientation tolerance, radians (paper: 0.008).")


class SolveRequest(BaseModel):
    """One IK target. Neither rpy nor quaternion means position-only IK."""

    model_config = ConfigDict(extra="forbid", json_schema_extra={"examples": [
        {"position": [-1.99, 0.642, -3.14], "rpy": [-2.35, -0.82, -1.74]},
        {"position": [1.62, 1.62, -5.0], "quaternion": [0.5, -0.5, 0.5, 0.5], "method": "dpso",
         "tolerance": {"position": 1e-6, "orientation": 1e-6}, "random_seed": 7},
    ]})
    position: Vec3 = Field(description="Target position [x, y, z] in metres, base frame (z up; "
                                       "the mast extends downward, so reachable z is negative).")
    rpy: Vec3 | None = Field(None, description="Orientation as intrinsic X-Y-Z roll, pitch, yaw "
                                               "(R = Rx Ry Rz), radians.")
    quaternion: Vec4 | None = Field(None, description="Orientation as a quaternion [w, x, y, z].")
    method: str = Field("dpso", description=f"Solver: one of {sorted(METHODS)}.")
    seed_joints: list[Finite] | None = Field(
        None, description="Warm start [d1, th2..th6]: the answer stays near it.")
    tolerance: Tolerance = Field(default_factory=Tolerance)
    time_budget: Finite = Field(PAPER_TIME_ALLOWANCE, gt=0, le=MAX_TIME_BUDGET,
                                description="Seconds the solver may spend (paper: 0.25).")
    random_seed: int | None = Field(None, ge=0, description="Makes the answer reproducible.")

    @field_validator("method")
    @classmethod
    def _known_method(cls, value: str) -> str:
        if value not in METHODS:
            raise ValueError(f"unknown method {value!r}; choose one of {sorted(METHODS)}")
        return value

    @model_validator(mode="after")
    def _one_orientation(self) -> SolveRequest:
        if self.rpy is not None and self.quaternion is not None:
            raise ValueError("give rpy or quaternion, not both")
        return self

    def target(self) -> Target:
        return Target.build(self.position, self.rpy, self.quaternion)

    def options(self, seed_joints: list[float] | None = None) -> SolveOptions:
        seed = self.seed_joints if seed_joints is None else seed_joints
        return SolveOptions(tolerance_position=self.tolerance.position,
                            tolerance_orientation=self.tolerance.orientation,
                            time_budget=self.time_budget, random_seed=self.random_seed,
                            seed_joints=None if seed is None else list(seed))


class PoseOut(BaseModel):
    position: list[float] = Field(description="[x, y, z], metres.")
    rpy: list[float] = Field(description="Intrinsic X-Y-Z roll, pitch, yaw, radians.")
    quaternion: list[float] = Field(description="[w, x, y, z], w >= 0.")


class SolveResponse(BaseModel):
    joints: list[float] = Field(description="[d1 (m), th2..th6 (rad)], inside the limits.")
    reached: bool = Field(description="Both errors within tolerance.")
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


class BatchRequest(BaseModel):
    model_config = ConfigDict(extra="forbid")
    targets: list[SolveRequest] = Field(min_length=1, max_length=MAX_BATCH,
                                        description=f"Up to {MAX_BATCH} targets.")
    chain: bool = Field(False, description="Solve as a trajectory: each target is warm-started "
                                           "from the previous answer (continuous joints).")


class BatchResponse(BaseModel):
    results: list[SolveResponse]
    reached: int = Field(description="How many targets were reached.")
    solve_time_ms: float


class FKRequest(BaseModel):
    model_config = ConfigDict(extra="forbid",
                              json_schema_extra={"examples": [{"joints": [5, 0, 0, 0.5, 0.5, 0]}]})
    joints: list[Finite] = Field(description="[d1 (m), th2..th6 (rad)].")


class Hello(BaseModel):
    model_config = ConfigDict(extra="forbid")
    type: Literal["hello"]
    role: Literal["operator", "observer"]
    token: str | None = None


def describe_validation_error(exc: Exception) -> str:
    """One line naming each bad field, e.g. "position: List should have at least 3 items"."""
    errors = getattr(exc, "errors", None)
    if errors is None:
        return str(exc)
    parts = []
    for err in errors():
        where = ".".join(str(p) for p in err.get("loc", ()) if p != "body") or "request"
        parts.append(f"{where}: {err.get('msg', 'invalid')}")
    return "; ".join(parts)
