"""The teleop websocket `/ws/teleop`: the edge between the network and the control loop.

Protocol (DESIGN.md, kept as a contract; codes in `protocol.ErrorCode`): the first message is
{"type": "hello", "role": "operator" | "observer", "token": str}; the answer is a welcome or an
error, and nothing else reaches the client before it (it joins the state fan-out only after).
Then gamepad samples and commands flow in and states flow out. A refused operator (control held
by a live link) stays connected as an observer and may retry with "take"; a holder whose link has
been stale for more than `takeover_after` s is displaced by a take (or an operator hello) with the
operator token. Observers cannot drive; anyone may press e-stop; only the operator may reset,
home or change the mode or speed.

Nothing here decides who drives: the safety rules do, on the control thread, and the hub's
roles follow their events (`Station._control_changed`); this edge parses, calls the control
service (`teleop.service`) and sends its answers.
Nothing here waits on the control loop after the handshake, and the handshake waits for it at
most WELCOME_WAIT (a hung step must not keep a newcomer from pressing the e-stop): each sample
is parsed and handed over at once, and a command's answer is sent when the control loop gives
it, so the socket is read as fast as frames come (pongs included), a backlog never forms, and a
hung control step cannot stop a socket (see `teleop.control`). An e-stop, from a pad's button
in any client's frame or an `estop` command, is latched here, as the frame is read (safety R9),
before anything is queued.
Hostile input: the Origin is checked before the handshake; every bad frame gets an error with a
code and the socket stays open until its bad-frame budget runs out; wrong tokens close the
socket after a few and back off per address (`access`).
"""

from __future__ import annotations

import asyncio
import contextlib
import logging
import secrets
import time
from concurrent.futures import Future

from fastapi import APIRouter, WebSocket, WebSocketDisconnect
from fastapi.responses import JSONResponse

from app.recording import COMMAND, ERROR, SAMPLE, CommandRecord, ErrorRecord, SampleRecord
from app.server.access import SOCKET_FAILURES
from app.server.hub import Client
from app.server.station import Station
from app.teleop.control import STEP_TIMEOUT, Stopped
from app.teleop.faults import describe
from app.teleop.safety import Refusal
from app.teleop.service import Caller
from app.wire import teleop as protocol
from app.wire.ops import TeleopSchemaResponse
from app.wire.teleop import Command, ErrorCode, Gamepad, Ping, ProtocolError

router = APIRouter()
log = logging.getLogger(__name__)
HELLO_TIMEOUT = 5.0  # s
# s: how long a hello waits for the control thread's answer (a healthy step takes milliseconds)
# before the step under way is taken to hang: as long as the watchdog lets a step run before it
# latches. The client is then welcomed as an observer from the newest state shown (the latch
# included), so that it can press the e-stop (R9)
WELCOME_WAIT = STEP_TIMEOUT
POLICY_VIOLATION = 1008
FAILURE_LOG_PERIOD = 10.0  # s


class Closing(Exception):
    """Close the socket after this error (the client has used up its chances)."""

    def __init__(self, code: ErrorCode, message: str) -> None:
        super().__init__(message)
        self.code = code


_error = protocol.error


def _fail(st: Station, client: Client, code: ErrorCode, message: str) -> str:
    """An error for `client`, recorded in the open session."""
    st.record(ERROR, ErrorRecord.model_construct(
        client=client.id, error=protocol.ErrorMessage.model_construct(code=code, message=message)))
    return _error(code, message)


def _caller(client: Client) -> Caller:
    return Caller(client.id, client.address)


def _count_clients(st: Station) -> None:
    for role in ("operator", "observer"):
        st.metrics.active_clients.labels(role=role).set(st.hub.count(role))


@router.get("/schema/teleop", tags=["teleop"], response_model=TeleopSchemaResponse,
            summary="The teleop websocket protocol as JSON Schema")
async def teleop_schema() -> dict:
    """Every message a client may send and every message the server sends on /ws/teleop."""
    return protocol.json_schema()


SCHEMA_DOCUMENT = {200: {"content": {"application/schema+json": {"schema": {"type": "object"}}}}}


@router.get("/schema/teleop/client.json", tags=["teleop"], response_class=JSONResponse,
            responses=SCHEMA_DOCUMENT, summary="What a client sends on /ws/teleop (JSON Schema)")
async def teleop_client_schema() -> JSONResponse:
    """A JSON Schema (2020-12) document: a `oneOf` of the messages, discriminated by `type`."""
    return JSONResponse(protocol.client_schema(), media_type="application/schema+json")


@router.get("/schema/teleop/server.json", tags=["teleop"], response_class=JSONResponse,
            responses=SCHEMA_DOCUMENT, summary="What the server sends on /ws/teleop (JSON Schema)")
async def teleop_server_schema() -> JSONResponse:
    """A JSON Schema (2020-12) document: a `oneOf` of the messages, discriminated by `type`;
    a state's `status` one of the statuses, an error's `code` one of the codes."""
    return JSONResponse(protocol.server_schema(), media_type="application/schema+json")


@router.websocket("/ws/teleop")
async def teleop(websocket: WebSocket) -> None:
    st: Station = websocket.app.state.station
    origin = websocket.headers.get("origin")
    if not st.access.origins.allows(origin, websocket.headers.get("host"),
                                    websocket.url.scheme):
        await _refuse(websocket, ErrorCode.origin_not_allowed,
                      f"origin {origin[:100]!r} may not connect: open the console from this "
                      "station, or start it with --allowed-origin")
        return
    if len(st.hub.connected) >= st.access.max_clients:
        await _refuse(websocket, ErrorCode.too_many_clients,
                      f"the station serves at most {st.access.max_clients} clients: try later")
        return
    await websocket.accept()
    client = st.hub.connect(websocket)
    try:
        if await _handshake(st, client):
            await _serve(st, client)
    except Closing as exc:
        await client.close(_fail(st, client, exc.code, str(exc)), POLICY_VIOLATION)
    except WebSocketDisconnect:
        pass
    finally:
        st.hub.leave(client)
        st.service.disconnect(_caller(client))  # a holder no longer holds control (R6)
        st.people.forget(client.id)
        _count_clients(st)


async def _refuse(websocket: WebSocket, code: ErrorCode, message: str) -> None:
    """Refuse before the handshake: say why, then close."""
    await websocket.accept()
    with contextlib.suppress(Exception):
        await websocket.send_text(_error(code, message))
        await websocket.close(code=POLICY_VIOLATION)


async def _receive_text(ws: WebSocket) -> str | None:
    """The next text frame; None for a binary one (the protocol is JSON text only)."""
    message = await ws.receive()
    if message["type"] == "websocket.disconnect":
        raise WebSocketDisconnect(message.get("code", 1000))
    return message.get("text")


# ----- the handshake ---------------------------------------------------------------------------
async def _handshake(st: Station, client: Client) -> bool:
    try:
        raw = await asyncio.wait_for(_receive_text(client.websocket), HELLO_TIMEOUT)
    except TimeoutError:
        raise Closing(ErrorCode.hello_timeout, f"send hello within {HELLO_TIMEOUT:.0f} s") from None
    try:
        hello = protocol.parse_hello(raw)
    except ProtocolError as exc:
        raise Closing(exc.code, str(exc)) from None
    st.people.named(client.id, hello.name)
    if hello.role == "observer":
        if st.access.observer_token is not None:
            _check_token(st, client, hello.token, observer=True)
        observed = st.service.observe(_caller(client))
        state = observed.result() if await _answered(observed) else st.shown_state()
        st.hub.admit(client, "observer", [st.welcome(client.id, "observer", state)])
    else:
        _check_token(st, client, hello.token, observer=False)
        if not await _answered(_claim(st, client, hello.token, take=False)) \
                and client.id not in st.hub.clients:
            busy = _fail(st, client, ErrorCode.control_busy,
                         f"the control loop has not answered for {WELCOME_WAIT:g} s (a control "
                         "step hangs): you are an observer until it answers your claim; the "
                         "e-stop works")
            st.hub.admit(client, "observer",
                         [busy, st.welcome(client.id, "observer", st.shown_state())])
    _count_clients(st)
    return True


async def _answered(answer: Future) -> bool:
    """Whether the control thread answered within WELCOME_WAIT (its exception, if it raised);
    it goes on either way, and a claim answered later changes the client's role then."""
    try:
        await asyncio.wait_for(asyncio.shield(asyncio.wrap_future(answer)), WELCOME_WAIT)
    except TimeoutError:
        return False
    return True


def _check_token(st: Station, client: Client, token: str | None, observer: bool) -> None:
    """Raise Closing unless `token` is right (the observer token or the operator's)."""
    access, now = st.access, time.monotonic()
    wait = access.limiter.retry_after(client.address, now)
    if wait > 0:
        raise Closing(ErrorCode.too_many_attempts,
                      f"too many wrong tokens from {client.address}: retry in {wait:.0f} s")
    accepted = [access.operator_token] + ([access.observer_token] if observer else [])
    if token is not None and any(secrets.compare_digest(token.encode(), t.encode())
                                 for t in accepted if t):
        access.limiter.succeeded(client.address)
        return
    access.limiter.failed(client.address, now)
    client.bad_tokens += 1
    which = "observer or operator" if observer else "operator"
    raise Closing(ErrorCode.bad_token, f"{which} token missing or wrong")


def _claim(st: Station, client: Client, token: str | None, take: bool) -> Future:
    """Ask for control (hello as operator, or take): the safety rules decide, and the hub
    follows their event (the role, the welcome, why not) before any state that shows it. Until
    then the client's samples go to the control loop, which judges them (R5)."""
    client.token = token
    client.claiming += 1  # on the event loop, like its decrement (after the role's change)
    caller = _caller(client)
    future = st.service.take(caller) if take else st.service.claim(caller)
    future.add_done_callback(lambda _: st.loop.call_soon_threadsafe(_claimed, client))
    return future


def _claimed(client: Client) -> None:
    client.claiming -= 1


# ----- after the handshake ---------------------------------------------------------------------
async def _serve(st: Station, client: Client) -> None:
    ws = client.websocket
    while True:
        raw = await _receive_text(ws)
        received = time.perf_counter()
        try:
            if raw is None:
                raise ProtocolError(ErrorCode.bad_message, "binary frames are not part of the "
                                                           "protocol: send JSON text")
            msg = protocol.parse_message(raw)
            if isinstance(msg, Gamepad):
                _on_gamepad(st, client, msg, received)
            elif isinstance(msg, Command):
                _on_command(st, client, msg, received)
            elif isinstance(msg, Ping):
                client.send(protocol.Pong(t=msg.t, server_time=time.time()).model_dump_json())
            else:
                raise ProtocolError(ErrorCode.bad_message, "hello was already done")
        except ProtocolError as exc:
            _bad_frame(st, client, exc.code, str(exc))
        except (Closing, WebSocketDisconnect):
            raise
        except Exception:  # a bug must not drop the socket, nor let a client flood the log
            _log_failure(client)
            client.send(_fail(st, client, ErrorCode.internal,
                              "the server could not handle this message"))


_last_failure_log = [0.0]


def _log_failure(client: Client) -> None:
    """Log a handling failure with its traceback, at most once per FAILURE_LOG_PERIOD s."""
    now = time.monotonic()
    if now - _last_failure_log[0] >= FAILURE_LOG_PERIOD:
        _last_failure_log[0] = now
        log.exception("teleop message from %s failed (further failures for %.0f s are not "
                      "logged)", client.id, FAILURE_LOG_PERIOD)


def _bad_frame(st: Station, client: Client, code: ErrorCode, message: str) -> None:
    st.metrics.teleop_bad_frames.labels(code=str(code)).inc()
    if not client.frames.spend(time.monotonic()):
        raise Closing(ErrorCode.rate_limited, "too many bad frames: closing")
    client.send(_fail(st, client, code, message))


def _on_gamepad(st: Station, client: Client, msg: Gamepad, received: float) -> None:
    sample = msg.sample()
    if sample.button(st.session.config.mapping.estop):  # R9: before any check, from anyone
        st.estop.latch(f"e-stop button pressed on the pad of {st.people.who(client.id)}",
                       received, by=client.id)
    if client.role != "operator" and not client.claiming:
        st.metrics.teleop_samples.labels(outcome="refused").inc()
        raise ProtocolError(ErrorCode.read_only, "observers cannot drive: take control with the "
                                                 "operator token first")
    st.metrics.teleop_samples.labels(outcome="received").inc()
    st.service.sample(_caller(client), sample, received)
    st.record(SAMPLE, SampleRecord.model_construct(client=client.id, sample=msg))


def _on_command(st: Station, client: Client, msg: Command, received: float) -> None:
    """Apply a command in order with the samples; its answer (an error, if any) is sent when the
    control loop has it (`_answer`), without holding up the socket."""
    action = msg.action
    st.record(COMMAND, CommandRecord.model_construct(
        client=client.id, address=client.address, command=msg.model_copy(update={"token": None})))
    if action == "estop":
        # R9: now; then the session
        st.estop.latch(f"e-stop pressed by {st.people.who(client.id)}", received, by=client.id)
    if action == "take":
        if client.role != "operator":
            token = msg.token if msg.token is not None else client.token
            try:
                _check_token(st, client, token, observer=False)
            except Closing as exc:
                if exc.code is ErrorCode.bad_token and client.bad_tokens < SOCKET_FAILURES:
                    raise ProtocolError(exc.code, str(exc)) from None
                raise
            st.people.named(client.id, msg.name)
            _answer(st, client, _claim(st, client, token, take=True))
        return
    if action == "release":
        _answer(st, client, st.service.release(_caller(client)))
        return
    seen = st.estop.latches  # R9: a reset clears no latch that comes after it was read
    _answer(st, client, st.service.command(_caller(client), msg, seen))


def _answer(st: Station, client: Client, future: Future) -> None:
    """When the control loop has answered: a refusal or a failure goes back to the client (a
    failure has latched the e-stop: safety R12), and the client counts are updated."""

    def answered(done: Future) -> None:
        exc = done.exception()
        if isinstance(exc, Stopped):
            return  # shutting down
        if exc is not None:
            client.send(_fail(st, client, ErrorCode.internal, "the station could not apply "
                              f"this command ({describe(exc)}): the e-stop is latched"))
        elif isinstance(answer := done.result(), Refusal):
            client.send(_fail(st, client, ErrorCode(answer.code), answer.message))
        _count_clients(st)

    future.add_done_callback(lambda done: st.loop.call_soon_threadsafe(answered, done))
