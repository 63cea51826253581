"""The REST answers besides the solver's (DESIGN.md's contract), as pydantic models, so that the
OpenAPI document gives the schema of everything the station sends: the robot model, health,
the recordings' list, and the one error model every error answer has."""

from __future__ import annotations

from typing import Any, get_args

from pydantic import BaseModel, Field, SecretStr, create_model

from app.config import PadSettings, Settings
from app.robot import Joint


class FieldError(BaseModel):
    """One field at fault in a request whose shape is wrong."""

    loc: list[str | int] = Field(description="Where: 'body', then the field names and indices.")
    msg: str = Field(description="What is wrong with it.")
    type: str | None = Field(None, description="pydantic's error type.")


class ErrorResponse(BaseModel):
    """Every error answer (4xx, 5xx): `detail` says what went wrong in words, naming the field;
    a 422 for a request of the wrong shape also lists each field at fault."""

    detail: str = Field(description="What went wrong, naming the field at fault.")
    errors: list[FieldError] | None = Field(None, description="A 422 for a request of the "
                                                                "wrong shape: each field at fault.")


ERROR_TEXT = {401: "The station wants an observer token and this request has none",
              404: "No such resource",
              413: "Body over 1 MiB",
              422: "Invalid input; `detail` names the field",
              503: "Solver queue full or server shutting down; retry after the Retry-After "
                   "seconds"}


def errors(*codes: int) -> dict[int | str, dict[str, Any]]:
    """The `responses` of a route that answers these error codes, all with ErrorResponse."""
    return {code: {"model": ErrorResponse, "description": ERROR_TEXT[code]} for code in codes}


class Stop(BaseModel):
    time: float = Field(description="Seconds from full speed to rest.")
    distance: float = Field(description="Metres (prismatic) or radians travelled meanwhile.")


class StoppingOut(BaseModel):
    """One joint's stops from its full speed: what cell guarding is sized from (ISO 13855)."""

    joint: str
    controlled_stop: Stop = Field(description="Deadman release, stale link, hold (category 2).")
    estop: Stop = Field(description="The e-stop's braking, at (nearly) the model's maximum.")


class WorkspaceOut(BaseModel):
    """The reachable cylinder the teleop target is kept in."""

    radius: float = Field(description="Metres from the base's z axis.")
    z_min: float
    z_max: float


class RobotResponse(BaseModel):
    """The robot model this process runs (the same fields a robot JSON file has), with what a
    client needs to drive it."""

    name: str
    joints: list[Joint] = Field(description="DH rows with their types, limits, capsules, masses "
                                            "and efforts, in the API's joint order.")
    home: list[float]
    dof: int
    stopping: list[StoppingOut] = Field(description="Per joint, from full speed.")
    workspace: WorkspaceOut
    conventions: dict[str, str] = Field(description="DH form, RPY order, units, error measures.")
    methods: list[str] = Field(description="The IK methods `/solve` takes.")
    priorities: list[str] = Field(description="What `priority` takes.")
    max_batch: int = Field(description="The most targets one `/solve/batch` takes.")
    pad_mapping: PadSettings = Field(description="The gamepad's buttons and axes.")


class HealthResponse(BaseModel):
    """Liveness; a station adds its teleop side, an api-only replica has none."""

    status: str = Field(description="Always 'ok' when it answers.")
    role: str = Field(description="'station' or 'api' (an --api-only replica).")
    uptime_s: float
    solver_queue: int = Field(description="Solves waiting for a thread.")
    viser_port: int | None = Field(None, description="Station only: the 3D view's own port.")
    operator: str | None = Field(None, description="Station only: who holds control.")
    clients: int | None = Field(None, description="Station only: teleop sockets open.")


class RecordingOut(BaseModel):
    """One recorded operator session (an MCAP file)."""

    id: str
    start: str | None = Field(description="ISO time the session began.")
    end: str | None = Field(description="ISO time of its end, or of its last record.")
    operator: str | None = Field(description="The operator's client id.")
    address: str | None = Field(description="The operator's address.")
    estops: int = Field(description="E-stop latches during it.")
    size: int = Field(description="Bytes.")
    complete: bool = Field(description="False: still recording, or cut short by a crash.")
    end_reason: str | None
    dropped: int = Field(description="Records dropped (the writer fell behind).")


class FoxgloveLayoutOut(BaseModel):
    """A Foxglove layout, in the form Foxglove exports and imports (app/foxglove_layout.py)."""

    configById: dict[str, dict[str, Any]] = Field(description="Each panel's config, by panel "
                                                              "id (`Type!name`).")
    globalVariables: dict[str, Any]
    userNodes: dict[str, Any]
    linkedGlobalVariables: list[Any]
    playbackConfig: dict[str, Any]
    layout: dict[str, Any] | str = Field(description="The panels' arrangement: a react-mosaic "
                                                     "tree of panel ids.")


class TeleopSchemaResponse(BaseModel):
    """The teleop protocol's messages as JSON Schema, one document per direction."""

    client_to_server: dict[str, Any]
    server_to_client: dict[str, Any]


def _masked(annotation: object) -> object:
    """A token's type as GET /settings shows it: a string of asterisks (or null)."""
    return str | None if SecretStr in (annotation, *get_args(annotation)) else annotation


# GET /settings: the settings' own fields (every one present in the answer), the tokens shown
# masked: as plain strings, not as the write-only secrets the settings read.
SettingsResponse = create_model(
    "SettingsResponse", __doc__="The effective settings, tokens masked.",
    **{name: (_masked(f.annotation), Field(description=f.description))
       for name, f in Settings.model_fields.items()})
