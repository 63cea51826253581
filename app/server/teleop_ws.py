"""The teleop websocket `/ws/teleop`: handshake, roles, gamepad samples, commands, watchdog.

Protocol (DESIGN.md, kept as a contract): the first message is
{"type": "hello", "role": "operator" | "observer", "token": str}; the answer is
{"type": "welcome", ...} or {"type": "error", "code", "message"}. Then gamepad samples and
commands flow in and `state` messages flow out to every client. A refused operator (control
held by someone else) stays connected as an observer and may retry with the "take" command.
An observer's gamepad messages are refused; any client may press e-stop (anyone watching can
stop the arm), only the operator may reset, home or change mode.
"""

from __future__ import annotations

import asyncio
import json
import logging
import secrets
import time

from fastapi import APIRouter, WebSocket, WebSocketDisconnect
from pydantic import ValidationError

from app.server.hub import Client
from app.server.schemas import Hello, describe_validation_error
from app.server.station import Station
from app.teleop.mapping import SampleError, parse_sample

router = APIRouter()
log = logging.getLogger(__name__)
HELLO_TIMEOUT = 5.0  # s
WATCHDOG_PERIOD = 0.02  # s: "stale" is reported within 20 ms of the 250 ms deadline
MAX_MESSAGE = 16384  # bytes
OPERATOR_ONLY = {"home", "reset", "mode", "speed"}


def _error(code: str, message: str) -> dict:
    return {"type": "error", "code": code, "message": message}


def _token_ok(st: Station, token: str | None) -> bool:
    return token is not None and secrets.compare_digest(token.encode(), st.operator_token.encode())


def _welcome(st: Station, client: Client) -> dict:
    return {"type": "welcome", "role": client.role, "client_id": client.id,
            "robot": st.robot.as_dict(), "mapping": st.session.config.mapping.as_dict(),
            "stale_after_ms": 1000 * st.session.config.stale_after, "state": st.session.state()}


def _count_clients(st: Station) -> None:
    for role in ("operator", "observer"):
        st.metrics.active_clients.labels(role=role).set(st.hub.count(role))


def _take_control(st: Station, client: Client, token: str | None) -> None:
    """Make `client` the operator if its token is right and nobody else holds control."""
    if not _token_ok(st, token):
        client.push(_error("bad_token", "operator token missing or wrong; connected as observer"))
        client.role = "observer"
        return
    if not st.session.claim(client.id):
        client.push(_error("control_held", f"control is held by {st.session.operator}; you are "
                                           "an observer until they release it or disconnect"))
        client.role = "observer"
        return
    client.role, client.token = "operator", token


@router.websocket("/ws/teleop")
async def teleop(websocket: WebSocket) -> None:
    st: Station = websocket.app.state.station
    await websocket.accept()
    client = st.hub.join(websocket)
    try:
        hello = await _handshake(st, client)
        if hello is None:
            await _drain(client)
            await websocket.close(code=1008)
            return
        _count_clients(st)
        client.push(_welcome(st, client))
        if client.role == "operator":  # everyone sees who took control
            st.hub.broadcast(st.session.state())
        await _serve(st, client)
    except WebSocketDisconnect:
        pass
    finally:
        st.hub.leave(client)
        if client.role == "operator":
            state = await st.in_teleop_thread(_release_and_show, st, client.id)
            if state is not None:
                st.hub.broadcast(state)
        _count_clients(st)


async def _drain(client: Client) -> None:
    """Let the sender deliver queued messages (the error) before the socket closes."""
    for _ in range(50):
        if client.queue.empty():
            break
        await asyncio.sleep(0.01)
    await asyncio.sleep(0.01)


async def _handshake(st: Station, client: Client) -> Hello | None:
    try:
        raw = await asyncio.wait_for(_receive_text(client.websocket), HELLO_TIMEOUT)
    except TimeoutError:
        client.push(_error("hello_timeout", f"send hello within {HELLO_TIMEOUT:.0f} s"))
        return None
    if raw is None:
        raw = ""
    try:
        hello = Hello.model_validate_json(raw)
    except ValidationError as exc:
        client.push(_error("bad_hello", "first message must be {\"type\": \"hello\", \"role\": "
                                        "\"operator\" | \"observer\", \"token\": ...}: "
                                        + describe_validation_error(exc)))
        return None
    if hello.role == "operator":
        if not _token_ok(st, hello.token):
            client.push(_error("bad_token", "operator token missing or wrong"))
            return None
        _take_control(st, client, hello.token)
    return hello


async def _receive_text(ws: WebSocket) -> str | None:
    """The next text frame; None for a binary one (the protocol is JSON text only)."""
    message = await ws.receive()
    if message["type"] == "websocket.disconnect":
        raise WebSocketDisconnect(message.get("code", 1000))
    return message.get("text")


async def _serve(st: Station, client: Client) -> None:
    ws = client.websocket
    while True:
        raw = await _receive_text(ws)
        if raw is None:
            client.push(_error("bad_message", "binary frames are not part of the protocol: "
                                              "send JSON text"))
            continue
        if len(raw) > MAX_MESSAGE:
            client.push(_error("too_large", f"messages are limited to {MAX_MESSAGE} bytes"))
            continue
        try:
            msg = json.loads(raw)
        except json.JSONDecodeError as exc:
            client.push(_error("bad_json", f"not JSON: {exc.msg}"))
            continue
        if not isinstance(msg, dict):
            client.push(_error("bad_message", "a message must be a JSON object with a type"))
            continue
        kind = msg.get("type")
        if kind == "gamepad":
            await _on_gamepad(st, client, msg)
        elif kind == "command":
            await _on_command(st, client, msg)
        elif kind == "ping":
            client.push({"type": "pong", "t": msg.get("t"), "server_time": time.time()})
        else:
            client.push(_error("bad_message", f"unknown message type {kind!r} "
                                              "(gamepad, command, ping)"))


async def _on_gamepad(st: Station, client: Client, msg: dict) -> None:
    if client.role != "operator":
        st.metrics.teleop_samples.labels(outcome="refused").inc()
        client.push(_error("read_only", "observers cannot drive: take control with the operator "
                                        "token first"))
        return
    try:
        sample = parse_sample(msg)
    except SampleError as exc:
        st.metrics.teleop_samples.labels(outcome="invalid").inc()
        client.push(_error("bad_sample", str(exc)))
        return
    received = time.perf_counter()
    state = await st.in_teleop_thread(st.session.handle_sample, sample, time.monotonic())
    if state is None:
        outcome = "pad1" if sample.pad == 1 else "dropped_old"
        st.metrics.teleop_samples.labels(outcome=outcome).inc()
        return
    state["server_ms"] = 1000 * (time.perf_counter() - received)
    st.hub.broadcast(state)
    # The 3D view follows ~1 ms later on the same thread (so in order), off the reply's path.
    st.teleop_thread.submit(_show, st, state)
    st.metrics.teleop_samples.labels(outcome="applied").inc()
    if state["status"] in ("moving", "joint_speed_limit", "workspace_limit", "homing"):
        st.metrics.solve_seconds.labels(method="dpso", source="teleop").observe(
            state["solve_time_ms"] / 1000)


def _show(st: Station, state: dict) -> None:
    try:
        st.scene.show_state(state, moving=state["status"] != "deadman_released")
    except Exception:  # a drawing failure must not stop the control loop: log it
        log.exception("scene update failed")


def _release_and_show(st: Station, client_id: str) -> dict | None:
    state = st.session.release(client_id)
    if state is not None:
        st.scene.show_state(state, moving=False)
    return state


async def _on_command(st: Station, client: Client, msg: dict) -> None:
    action = msg.get("action")
    if action == "take":
        if client.role != "operator":
            await st.in_teleop_thread(_take_control, st, client, msg.get("token", client.token))
            _count_clients(st)
        client.push(_welcome(st, client))
        if client.role == "operator":
            st.hub.broadcast(st.session.state())
        return
    if action == "release":
        if client.role == "operator":
            client.role = "observer"
            state = await st.in_teleop_thread(_release_and_show, st, client.id)
            _count_clients(st)
            client.push(_welcome(st, client))
            if state is not None:
                st.hub.broadcast(state)
        return
    if action in OPERATOR_ONLY and client.role != "operator":
        client.push(_error("read_only", f"only the operator may {action}"))
        return
    try:
        state = await st.in_teleop_thread(_command_and_show, st, str(action), msg.get("value"))
    except ValueError as exc:
        client.push(_error("bad_command", str(exc)))
        return
    st.hub.broadcast(state)


def _command_and_show(st: Station, action: str, value: object) -> dict:
    state = st.session.handle_command(action, value)
    st.scene.show_state(state, moving=False)
    return state


async def watchdog(st: Station) -> None:
    """Hold the arm and tell everyone when the operator's samples stop arriving; also draw a
    state the scene's refresh limit held back, so the scene always ends on the last state."""
    while True:
        await asyncio.sleep(WATCHDOG_PERIOD)
        try:
            if st.scene.has_pending:
                await st.in_teleop_thread(st.scene.flush)
            state = st.session.check_watchdog(time.monotonic())
            if state is not None:
                st.hub.broadcast(state)
                await st.in_teleop_thread(st.scene.show_state, state, False)
        except Exception:  # the watchdog must outlive any one failure: log it and go on
            log.exception("teleop watchdog step failed")
