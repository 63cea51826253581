"""The teleop websocket protocol (DESIGN.md): the client's messages as pydantic models, the error
codes, and the wire form of what the server sends.

Parsing is pydantic's (its Rust JSON parser bounds nesting and number sizes), so a hostile frame
becomes a `ProtocolError` with a code and a one-line message, never an exception in the server.
"""

from __future__ import annotations

from enum import StrEnum
from typing import Annotated, Literal

from pydantic import BaseModel, ConfigDict, Field, TypeAdapter, ValidationError

from app.pose import pose_dict
from app.teleop.mapping import MAX_AXES, MAX_BUTTONS, Sample
from app.teleop.session import TeleopState

MAX_MESSAGE = 16384  # bytes of one text frame
MAX_TOKEN = 256
MAX_ERROR_TEXT = 300  # characters: an error never echoes a hostile frame back at length


class ErrorCode(StrEnum):
    bad_hello = "bad_hello"  # the first message was not a valid hello
    hello_timeout = "hello_timeout"
    bad_token = "bad_token"  # wrong or missing token (the socket closes after a few)
    too_many_attempts = "too_many_attempts"  # wrong tokens from this address: back off
    origin_not_allowed = "origin_not_allowed"
    too_many_clients = "too_many_clients"
    control_held = "control_held"  # another operator holds control with a live link
    control_taken = "control_taken"  # your stale link lost control to another operator
    read_only = "read_only"  # observers cannot drive, reset, home or change the mode
    estop_held = "estop_held"  # reset refused while the e-stop button is held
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


class _Message(BaseModel):
    model_config = ConfigDict(extra="forbid")


class Hello(_Message):
    type: Literal["hello"]
    role: Literal["operator", "observer"]
    token: Token | None = None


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


def parse_hello(text: str | None) -> Hello:
    if text is None:
        raise ProtocolError(ErrorCode.bad_hello, "binary frame: the protocol is JSON text")
    try:
        return _hello.validate_json(text)
    except ValidationError as exc:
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
        loc = first.get("loc") or ("",)
        code = _CODE_OF_TYPE.get(str(loc[0]), ErrorCode.bad_message)
        raise ProtocolError(code, _describe(exc, skip_tag=True)) from None


def error(code: ErrorCode, message: str) -> dict:
    return {"type": "error", "code": str(code), "message": message[:MAX_ERROR_TEXT]}


def state_message(state: TeleopState, server_ms: float | None) -> dict:
    """The wire form of a state (DESIGN.md's fields, plus the safety ones the README lists)."""
    return {
        "type": "state", "seq": state.seq, "joints": state.joints.tolist(),
        "target": state.target.as_dict(), "pose": pose_dict(state.pose),
        "reached": state.reached, "position_error": state.position_error,
        "orientation_error": state.orientation_error, "solve_time_ms": state.solve_time_ms,
        "status": state.status, "message": state.message, "mode": state.mode,
        "speed": state.speed, "deadman": state.deadman, "estop": state.estop,
        "estop_reason": state.estop_reason, "needs_rearm": state.needs_rearm,
        "operator": state.operator, "sample_rate": state.sample_rate,
        "client_time": state.client_time, "server_ms": server_ms,
    }
