"""The teleop websocket protocol (DESIGN.md) as pydantic models: what clients send (parsed here),
the error codes, and what the server sends (serialised here); `json_schema` publishes both.

Parsing is pydantic's (its Rust JSON parser bounds nesting and number sizes), so a hostile frame
becomes a `ProtocolError` with a code and a one-line message, never an exception in the server.
"""

from __future__ import annotations

from enum import StrEnum
from typing import Annotated, Literal

from pydantic import (
    AfterValidator,
    BaseModel,
    ConfigDict,
    Field,
    StringConstraints,
    TypeAdapter,
    ValidationError,
    model_validator,
)

from app.teleop.mapping import MAX_AXES, MAX_BUTTONS, MODES, SPEEDS, Sample
from app.wire.statuses import STATUSES

MAX_MESSAGE = 16384  # bytes of one text frame
MAX_TOKEN = 256
MAX_NAME = 40  # characters of a display name
MAX_ERROR_TEXT = 300  # characters: an error never echoes a hostile frame back at length


class ErrorCode(StrEnum):
    bad_hello = "bad_hello"  # the first message was not a valid hello
    bad_name = "bad_name"  # the display name is empty, too long or not printable
    hello_timeout = "hello_timeout"
    bad_token = "bad_token"  # wrong or missing token (the socket closes after a few)
    too_many_attempts = "too_many_attempts"  # wrong tokens from this address: back off
    origin_not_allowed = "origin_not_allowed"
    too_many_clients = "too_many_clients"
    control_held = "control_held"  # another operator holds control with a live link
    control_taken = "control_taken"  # your stale link lost control to another operator
    control_busy = "control_busy"  # a control step hangs: an observer until the claim is answered
    read_only = "read_only"  # observers cannot drive, reset, home or change the mode
    estop_held = "estop_held"  # reset refused while the e-stop button is held
    estop_relatched = "estop_relatched"  # reset refused: the e-stop latched again after it was sent
    bad_json = "bad_json"
    bad_message = "bad_message"  # not a protocol message (binary, unknown type, wrong shape)
    too_large = "too_large"
    bad_sample = "bad_sample"
    bad_command = "bad_command"
    rate_limited = "rate_limited"  # too many bad frames: the socket closes
    internal = "internal"


class ProtocolError(Exception):
    def __init__(self, code: ErrorCode, message: str) -> None:
        super().__init__(message)
        self.code = code


Number = Annotated[float, Field(strict=True, allow_inf_nan=False)]
Token = Annotated[str, Field(max_length=MAX_TOKEN)]


def _printable(name: str) -> str:
    if not name.isprintable():
        raise ValueError("a name is printable text (no control characters or line breaks)")
    return name


DisplayName = Annotated[str, StringConstraints(strip_whitespace=True, min_length=1,
                                               max_length=MAX_NAME), AfterValidator(_printable)]


class _Message(BaseModel):
    model_config = ConfigDict(extra="forbid")


class Hello(_Message):
    type: Literal["hello"]
    role: Literal["operator", "observer"]
    token: Token | None = None
    name: DisplayName | None = None  # shown to people beside the client id (which stays the audit's)


class Button(BaseModel):
    """The browser's GamepadButton; `touched` and other extras are ignored."""

    model_config = ConfigDict(extra="ignore")
    pressed: Annotated[bool, Field(strict=True)] | None = None
    value: Number | None = None

    def is_pressed(self) -> bool:
        if self.pressed is not None:
            return self.pressed
        return self.value is not None and self.value > 0.5


class Gamepad(_Message):
    type: Literal["gamepad"]
    seq: Annotated[int, Field(strict=True, ge=0, le=2**53)]
    axes: list[Number] = Field(max_length=MAX_AXES)
    buttons: list[Button | Annotated[bool, Field(strict=True)] | Number] = Field(
        max_length=MAX_BUTTONS)
    pad: Literal[0, 1] = 0
    t: Number | None = None  # the client's clock, ms: echoed back as client_time

    def sample(self) -> Sample:
        pressed = tuple(b.is_pressed() if isinstance(b, Button) else
                        (b if isinstance(b, bool) else b > 0.5) for b in self.buttons)
        axes = tuple(min(1.0, max(-1.0, a)) for a in self.axes)
        return Sample(self.seq, axes, pressed, self.pad, self.t)


class Command(_Message):
    type: Literal["command"]
    action: Literal["home", "estop", "reset", "mode", "speed", "release", "take"]
    value: Literal["rate", "absolute", "slow", "normal", "fast"] | None = None  # mode, speed
    token: Token | None = None  # for take
    name: DisplayName | None = None  # for take: the display name to be known by

    @model_validator(mode="after")
    def _value_fits_the_action(self) -> Command:
        """mode takes a mode, speed a speed (checked here once, at the edge)."""
        words = {"mode": MODES, "speed": SPEEDS}.get(self.action)
        if words is not None and self.value not in words:
            raise ValueError(f"{self.action} needs a value, one of {list(words)}")
        if self.name is not None and self.action != "take":
            raise ValueError("only take carries a name")
        return self


class Ping(_Message):
    type: Literal["ping"]
    t: Number | None = None


ClientMessage = Gamepad | Command | Ping | Hello
_client_message = TypeAdapter(Annotated[ClientMessage, Field(discriminator="type")])
_hello = TypeAdapter(Hello)
_CODE_OF_TYPE = {"gamepad": ErrorCode.bad_sample, "command": ErrorCode.bad_command}


def _describe(exc: ValidationError, skip_tag: bool) -> str:
    parts = []
    for err in exc.errors(include_url=False, include_input=False)[:3]:
        loc = err.get("loc", ())[1 if skip_tag else 0:]
        where = ".".join(str(p)[:40] for p in loc)
        parts.append(f"{where}: {err.get('msg', 'invalid')}" if where else err.get("msg", ""))
    return "; ".join(parts)[:MAX_ERROR_TEXT]


def _names_the_name(exc: ValidationError, skip_tag: bool) -> bool:
    """Whether the first error is the display name's (its own code: the page asks again)."""
    loc = exc.errors(include_url=False, include_input=False)[0].get("loc", ())
    return tuple(loc[1 if skip_tag else 0:][:1]) == ("name",)


def _bad_name(exc: ValidationError, skip_tag: bool) -> ProtocolError:
    return ProtocolError(ErrorCode.bad_name, f"a display name is 1 to {MAX_NAME} printable "
                         "characters: " + _describe(exc, skip_tag))


def parse_hello(text: str | None) -> Hello:
    if text is None:
        raise ProtocolError(ErrorCode.bad_hello, "binary frame: the protocol is JSON text")
    try:
        return _hello.validate_json(text)
    except ValidationError as exc:
        if _names_the_name(exc, skip_tag=False):
            raise _bad_name(exc, skip_tag=False) from None
        raise ProtocolError(ErrorCode.bad_hello, 'first message must be {"type": "hello", "role": '
                            '"operator" | "observer", "token": ...}: '
                            + _describe(exc, skip_tag=False)) from None


def parse_message(text: str) -> Gamepad | Command | Ping | Hello:
    """One client frame after the handshake; raises ProtocolError naming what is wrong."""
    if len(text) > MAX_MESSAGE:
        raise ProtocolError(ErrorCode.too_large, f"messages are limited to {MAX_MESSAGE} bytes")
    try:
        return _client_message.validate_json(text)
    except ValidationError as exc:
        first = exc.errors(include_url=False, include_input=False)[0]
        kind = first["type"]
        if kind == "json_invalid":
            raise ProtocolError(ErrorCode.bad_json, f"not JSON: {first['msg']}"[:MAX_ERROR_TEXT]
                                ) from None
        if kind in ("union_tag_invalid", "union_tag_not_found", "model_attributes_type"):
            raise ProtocolError(ErrorCode.bad_message, "a message is a JSON object whose type is "
                                "gamepad, command or ping") from None
        if _names_the_name(exc, skip_tag=True):
            raise _bad_name(exc, skip_tag=True) from None
        loc = first.get("loc") or ("",)
        code = _CODE_OF_TYPE.get(str(loc[0]), ErrorCode.bad_message)
        raise ProtocolError(code, _describe(exc, skip_tag=True)) from None


# ----- what the server sends ---------------------------------------------------------------------
class _Out(BaseModel):
    model_config = ConfigDict(extra="forbid")


class PoseOut(_Out):
    position: list[float] = Field(description="[x, y, z], metres, base frame.")
    rpy: list[float] | None = Field(None, description="Intrinsic X-Y-Z roll, pitch, yaw, rad.")
    quaternion: list[float] | None = Field(None, description="[w, x, y, z], w >= 0.")


class ClearanceOut(_Out):
    """The closest checked pair (with a cell): a link capsule and an obstacle or another link."""

    distance: float = Field(description="Metres between their surfaces; <= 0 when they touch "
                                        "or overlap (minus the depth).")
    link: str = Field(description="The link (its joint's name) whose capsule is closest.")
    other: str = Field(description="The obstacle's name, or the other link's.")


class EstopEventOut(_Out):
    """A latch or a reset of the e-stop, with who made it: every page logs each one."""

    kind: Literal["latch", "reset"]
    count: int = Field(description="Latches and resets since the station started (1, 2, ...): a "
                                   "page logs each new count once.")
    by: str | None = Field(description="client_id of who latched or reset it (null: the "
                                       "station itself, e.g. a fault).")
    by_name: str | None = Field(description="Their display name, if they gave one.")
    reason: str = Field(description="Why it latched (for a reset: the reason it had).")


class StateMessage(_Out):
    """One state of the session, sent to every client."""

    type: Literal["state"] = "state"
    seq: int = Field(description="The newest sample applied (-1: none since control changed).")
    joints: list[float] = Field(description="[d1 (m), th2..th6 (rad)], where the arm is.")
    velocities: list[float] = Field(description="The joints' measured velocities (m/s, rad/s).")
    time: float = Field(description="The station's clock at this step (s, monotonic).")
    stop_joints: list[float] = Field(description="Where the arm would come to rest if a "
                                                 "controlled stop started now (the ghost).")
    target: PoseOut = Field(description="What was asked (position only: no rpy / quaternion).")
    pose: PoseOut = Field(description="Forward kinematics of `joints`: what the arm does.")
    reached: bool
    position_error: float = Field(description="|target - pose|, metres.")
    orientation_error: float = Field(description="Geodesic angle target -> pose, radians.")
    solve_time_ms: float = Field(description="IK time spent in this step.")
    status: str = Field(description="Why the arm moves or not (`statuses` in the welcome).")
    message: str = Field(description="What the status means and what to do.")
    mode: Literal["rate", "absolute"]
    speed: Literal["slow", "normal", "fast"]
    deadman: bool = Field(description="The deadman as the server last saw it.")
    estop: bool = Field(description="The e-stop is latched.")
    estop_reason: str | None = Field(description="Why it latched (null when not latched).")
    needs_rearm: bool = Field(description="The deadman must be released and pressed again.")
    operator: str | None = Field(description="client_id of the operator, null for nobody.")
    operator_name: str | None = Field(None, description="The operator's display name (their "
                                                        "hello's or take's `name`), if given.")
    sample_rate: float = Field(description="Position-pad samples/s over the last second.")
    client_time: float | None = Field(description="`t` of the newest sample, echoed back.")
    server_ms: float | None = Field(description="Receipt of the newest sample -> this state.")
    manipulability: float = Field(description="sqrt(det(J J^T)) at `joints`: 0 at a singularity.")
    min_singular_value: float = Field(description="The Jacobian's smallest singular value at "
                                                  "`joints` (rate mode slows down below 0.08).")
    notice: str | None = Field(None, description="What the station cannot do now that does not "
                                                 "stop the arm (e.g. recording has stopped).")
    clearance: ClearanceOut | None = Field(None, description="The closest checked pair at "
                                                             "`joints`, every control step "
                                                             "(null without a cell).")
    estop_event: EstopEventOut | None = Field(None, description="The newest e-stop latch or "
                                              "reset since the station started, and who made "
                                              "it (null: none yet).")


class StatusInfo(_Out):
    level: Literal["stop", "warn", "ok", "idle"]
    label: str
    plain: str | None = Field(None, description="What it means in plain words, for visitors.")


class Welcome(_Out):
    type: Literal["welcome"] = "welcome"
    role: Literal["operator", "observer"]
    client_id: str
    robot: dict = Field(description="The robot model (the fields of GET /robot).")
    mapping: dict = Field(description="The pad mapping: which button and axis does what.")
    stale_after_ms: float = Field(description="Silence after which the link is stale.")
    takeover_after_ms: float = Field(description="Staleness after which control may be taken.")
    solve_budget_ms: float = Field(description="IK time one control step may spend at most "
                                               "(the pages colour the solve time against it).")
    observer_rate_hz: float = Field(description="States per second an observer gets at most "
                                                "(fewer when many observers share the budget).")
    statuses: dict[str, StatusInfo] = Field(description="Every status in precedence order.")
    state: StateMessage


class ErrorMessage(_Out):
    type: Literal["error"] = "error"
    code: ErrorCode
    message: str = Field(max_length=MAX_ERROR_TEXT)


class Pong(_Out):
    type: Literal["pong"] = "pong"
    t: float | None = Field(description="The ping's `t`, echoed back.")
    server_time: float = Field(description="The server's clock (Unix seconds).")


ServerMessage = Welcome | StateMessage | ErrorMessage | Pong


def error(code: ErrorCode, message: str) -> str:
    return ErrorMessage(code=code, message=message[:MAX_ERROR_TEXT]).model_dump_json()


SCHEMA_DIALECT = "https://json-schema.org/draft/2020-12/schema"


def _document(messages: object, title: str, description: str) -> dict:
    """One direction's messages as a JSON Schema document: a `oneOf` discriminated by `type`,
    the messages in `$defs`, `type` required in each (pydantic leaves a field with a default
    optional), a state's `status` one of STATUSES (the model keeps a string: the control loop
    must never fail on its own state)."""
    schema = TypeAdapter(Annotated[messages, Field(discriminator="type")]).json_schema()
    for definition in schema["$defs"].values():
        kind = definition.get("properties", {}).get("type", {})
        if "const" in kind:
            definition["required"] = ["type", *(r for r in definition.get("required", ())
                                                if r != "type")]
    if "StateMessage" in schema["$defs"]:
        schema["$defs"]["StateMessage"]["properties"]["status"]["enum"] = list(STATUSES)
    return {"$schema": SCHEMA_DIALECT, "title": title, "description": description, **schema}


def client_schema() -> dict:
    """What a client may send on /ws/teleop (GET /schema/teleop/client.json)."""
    return _document(ClientMessage, "Teleop client-to-server message",
                     "Every message a client may send on /ws/teleop, by its `type`.")


def server_schema() -> dict:
    """What the server sends on /ws/teleop (GET /schema/teleop/server.json)."""
    return _document(ServerMessage, "Teleop server-to-client message",
                     "Every message the server sends on /ws/teleop, by its `type`.")


def json_schema() -> dict:
    """Both directions' documents (GET /schema/teleop)."""
    return {"client_to_server": client_schema(), "server_to_client": server_schema()}
