"""The Python client of a station, for other services, the benchmarks and the tests.

    from app.client import StationClient
    with StationClient("http://127.0.0.1:8000") as station:
        answer = station.solve([-1.99, 0.642, -3.14], rpy=[-2.35, -0.82, -1.74])
        print(answer.reached, answer.joints)
        print(station.fk(answer.joints)["pose"])

`StationClient` (sync) and `AsyncStationClient` speak REST over httpx and return the server's
own response models; `TeleopClient` (sync) and `AsyncTeleopClient` speak the teleop websocket:
hello on connect, then samples, commands and pings out, and the server's messages in, parsed
into `app.wire.teleop`'s models (so a message off the contract fails here, loudly). The
frames are built from the same models, so a client can only send what the protocol allows.
"""

from __future__ import annotations

import asyncio
import json
import ssl
import time
from collections.abc import AsyncIterator, Callable, Iterable, Iterator
from functools import cache
from typing import Annotated, Any, TypeVar

import httpx
from pydantic import BaseModel, Field, TypeAdapter
from websockets.asyncio.client import ClientConnection as AsyncConnection
from websockets.asyncio.client import connect as async_connect
from websockets.sync.client import ClientConnection, connect

from app.wire import teleop as protocol
from app.wire.rest import BatchResponse, SolveResponse
from app.wire.teleop import ErrorMessage, ServerMessage, StateMessage, Welcome

__all__ = ["AsyncStationClient", "AsyncTeleopClient", "StationClient", "StationError",
           "TeleopClient", "TeleopError", "wait_answering"]

BUTTONS = 17  # the standard mapping's button count
M = TypeVar("M", bound=BaseModel)
_server_message: TypeAdapter[Any] = TypeAdapter(
    Annotated[ServerMessage, Field(discriminator="type")])


@cache
def _default_tls() -> ssl.SSLContext:
    """httpx's default verifying context, built once a process: a new httpx client builds its
    own, 40-50 ms of CPU (the CA bundle loaded), which a service that makes a client per call
    would pay every time (0.14 ms a client with this one). One context serves any number of
    clients."""
    return httpx.create_ssl_context()


def _http_args(httpx_args: dict[str, Any]) -> dict[str, Any]:
    """The caller's httpx arguments, with the shared context unless they set TLS themselves."""
    if {"verify", "cert", "trust_env"} & httpx_args.keys():
        return httpx_args
    return {**httpx_args, "verify": _default_tls()}


def wait_answering(url: str, within: float, alive: Callable[[], bool] = lambda: True,
                   every: float = 0.05) -> bool:
    """GET `url` until it answers 200 (True), `alive()` turns False or `within` s pass (False):
    a station (or its load balancer) starting. One httpx client for every try: a new client a
    try would build an SSL context each time (`_default_tls`), on the cores the starting
    station needs (the test suite paid 16 s of CPU so)."""
    deadline = time.monotonic() + within
    with httpx.Client(timeout=1.0, **_http_args({})) as http:
        while alive() and time.monotonic() < deadline:
            try:
                if http.get(url).status_code == 200:
                    return True
            except httpx.HTTPError:
                pass
            time.sleep(every)
    return False


class StationError(Exception):
    """A REST call the station refused: `status` (422 bad input, 503 busy, ...) and `detail`."""

    def __init__(self, status: int, detail: str, retry_after: float | None = None) -> None:
        super().__init__(f"{status}: {detail}")
        self.status, self.detail, self.retry_after = status, detail, retry_after


class TeleopError(Exception):
    """An error message from the teleop websocket (`code` is a protocol.ErrorCode)."""

    def __init__(self, error: ErrorMessage) -> None:
        super().__init__(f"{error.code}: {error.message}")
        self.code, self.message = error.code, error.message


# ----- REST ----------------------------------------------------------------------------------------
def solve_body(position: Iterable[float], rpy: Iterable[float] | None = None,
               quaternion: Iterable[float] | None = None, **options: Any) -> dict:
    """A POST /solve body: the target plus any of method, seed_joints, tolerance, time_budget,
    random_seed (DESIGN.md's names)."""
    body = {"position": list(position), **options}
    if rpy is not None:
        body["rpy"] = list(rpy)
    if quaternion is not None:
        body["quaternion"] = list(quaternion)
    return body


def _answer(response: httpx.Response, model: type[M] | None = None) -> Any:
    """The response's body (as `model` when given), or StationError."""
    if response.status_code >= 400:
        try:
            detail = str(response.json().get("detail", response.text))
        except ValueError:
            detail = response.text
        retry = response.headers.get("retry-after")
        raise StationError(response.status_code, detail, float(retry) if retry else None)
    if response.headers.get("content-type", "").startswith("application/json"):
        body = response.json()
        return body if model is None else model.model_validate(body)
    return response.text


class StationClient:
    """REST calls to one station (or to an api-only replica, or their load balancer)."""

    def __init__(self, url: str, timeout: float = 30.0, **httpx_args: Any) -> None:
        self.url = url.rstrip("/")
        self._http = httpx.Client(base_url=self.url, timeout=timeout, **_http_args(httpx_args))

    def solve(self, position: Iterable[float], rpy: Iterable[float] | None = None,
              quaternion: Iterable[float] | None = None, **options: Any) -> SolveResponse:
        return _answer(self._http.post("/solve", json=solve_body(position, rpy, quaternion,
                                                                 **options)), SolveResponse)

    def solve_batch(self, targets: list[dict], chain: bool = False) -> BatchResponse:
        """`targets` are /solve bodies (see `solve_body`)."""
        return _answer(self._http.post("/solve/batch", json={"targets": targets, "chain": chain}),
                       BatchResponse)

    def fk(self, joints: Iterable[float]) -> dict:
        return _answer(self._http.post("/fk", json={"joints": list(joints)}))

    def get(self, path: str) -> Any:
        """Any GET route: /robot, /robot.urdf (text), /settings, /healthz, /recordings, ..."""
        return _answer(self._http.get(path))

    def robot(self) -> dict:
        return self.get("/robot")

    def download(self, path: str) -> bytes:
        """A GET route's body as bytes (GET /recordings/{id}: an MCAP file)."""
        response = self._http.get(path)
        if response.status_code >= 400:
            _answer(response)
        return response.content

    def teleop(self, role: str = "observer", token: str | None = None, **connect_args: Any
               ) -> TeleopClient:
        return TeleopClient(self.url, role, token, **connect_args)

    def close(self) -> None:
        self._http.close()

    def __enter__(self) -> StationClient:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


class AsyncStationClient:
    """`StationClient` for asyncio code (many concurrent requests from one thread)."""

    def __init__(self, url: str, timeout: float = 30.0, **httpx_args: Any) -> None:
        self.url = url.rstrip("/")
        self._http = httpx.AsyncClient(base_url=self.url, timeout=timeout,
                                       **_http_args(httpx_args))

    async def solve(self, position: Iterable[float], rpy: Iterable[float] | None = None,
                    quaternion: Iterable[float] | None = None, **options: Any) -> SolveResponse:
        return _answer(await self._http.post("/solve", json=solve_body(
            position, rpy, quaternion, **options)), SolveResponse)

    async def solve_batch(self, targets: list[dict], chain: bool = False) -> BatchResponse:
        return _answer(await self._http.post("/solve/batch",
                                             json={"targets": targets, "chain": chain}),
                       BatchResponse)

    async def fk(self, joints: Iterable[float]) -> dict:
        return _answer(await self._http.post("/fk", json={"joints": list(joints)}))

    async def get(self, path: str) -> Any:
        return _answer(await self._http.get(path))

    async def robot(self) -> dict:
        return await self.get("/robot")

    async def close(self) -> None:
        await self._http.aclose()

    async def __aenter__(self) -> AsyncStationClient:
        return self

    async def __aexit__(self, *exc: object) -> None:
        await self.close()


# ----- the teleop websocket ------------------------------------------------------------------------
def teleop_url(url: str) -> str:
    """ws(s)://host:port/ws/teleop from a station's http(s) URL (a ws URL is kept as it is)."""
    if url.startswith(("ws://", "wss://")):
        return url
    return url.rstrip("/").replace("http", "ws", 1) + "/ws/teleop"


def hello_frame(role: str, token: str | None) -> str:
    return protocol.Hello(type="hello", role=role, token=token).model_dump_json()


def gamepad_frame(seq: int, axes: Iterable[float], pressed: Iterable[int], pad: int = 0,
                  t: float | None = None, buttons: int = BUTTONS) -> str:
    """One gamepad sample; `pressed` are the indices of the buttons held."""
    held = set(pressed)
    return protocol.Gamepad(
        type="gamepad", seq=seq, axes=list(axes), pad=pad,
        t=time.time() * 1000 if t is None else t,
        buttons=[protocol.Button(pressed=i in held, value=float(i in held))
                 for i in range(max(buttons, max(held, default=-1) + 1))]).model_dump_json()


def command_frame(action: str, value: str | None = None, token: str | None = None) -> str:
    return protocol.Command(type="command", action=action, value=value, token=token
                            ).model_dump_json(exclude_none=True)


def parse(text: str | bytes) -> Any:
    """A server message as its protocol model (Welcome, StateMessage, ErrorMessage, Pong)."""
    return _server_message.validate_json(text)


class _Frames:
    """What both teleop clients send: the next sample's seq, and the frames themselves."""

    seq = 0

    def _sample(self, axes: Iterable[float], pressed: Iterable[int], pad: int,
                t: float | None, seq: int | None) -> str:
        self.seq = self.seq + 1 if seq is None else seq
        return gamepad_frame(self.seq, axes, pressed, pad, t)


# A client that stopped reading (an observer behind on its stream) would otherwise wait
# websockets' 10 s for the server's close frame queued behind the states it did not read.
CLOSE_TIMEOUT = 1.0


class TeleopClient(_Frames):
    """A teleop websocket client: `first` is the server's answer to the hello (a Welcome, or
    an ErrorMessage; `control_held` and `control_busy` are followed by an observer's welcome,
    read by `recv`)."""

    def __init__(self, url: str, role: str = "observer", token: str | None = None,
                 open_timeout: float = 10.0, close_timeout: float = CLOSE_TIMEOUT,
                 **connect_args: Any) -> None:
        self.ws: ClientConnection = connect(teleop_url(url), open_timeout=open_timeout,
                                            close_timeout=close_timeout, **connect_args)
        self.ws.send(hello_frame(role, token))
        self.first = self.recv()

    def send_sample(self, axes: Iterable[float] = (0, 0, 0, 0), pressed: Iterable[int] = (),
                    pad: int = 0, t: float | None = None, seq: int | None = None) -> int:
        """Send one gamepad sample (seq: the last one's + 1 unless given); returns its seq."""
        self.ws.send(self._sample(axes, pressed, pad, t, seq))
        return self.seq

    def command(self, action: str, value: str | None = None, token: str | None = None) -> None:
        self.ws.send(command_frame(action, value, token))

    def ping(self, t: float | None = None) -> None:
        self.ws.send(protocol.Ping(type="ping", t=t).model_dump_json())

    def recv_json(self, timeout: float | None = 5.0) -> dict:
        """The next message as the JSON object that came over the wire."""
        return json.loads(self.ws.recv(timeout=timeout))

    def recv(self, timeout: float | None = 5.0) -> Any:
        return parse(self.ws.recv(timeout=timeout))

    def wait_for(self, predicate: Callable[[Any], bool], timeout: float = 5.0) -> Any:
        """The first message satisfying `predicate` within `timeout` s (TimeoutError if none)."""
        deadline = time.monotonic() + timeout
        while True:
            message = self.recv(max(0.01, deadline - time.monotonic()))
            if predicate(message):
                return message

    def states(self, timeout: float | None = 5.0) -> Iterator[StateMessage]:
        """The states as they come (other messages skipped); an error raises TeleopError."""
        while True:
            message = self.recv(timeout)
            if isinstance(message, ErrorMessage):
                raise TeleopError(message)
            if isinstance(message, StateMessage):
                yield message

    @property
    def welcome(self) -> Welcome:
        if not isinstance(self.first, Welcome):
            raise TeleopError(self.first)
        return self.first

    def close(self) -> None:
        self.ws.close()

    def __enter__(self) -> TeleopClient:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


class AsyncTeleopClient(_Frames):
    """`TeleopClient` for asyncio: `async with AsyncTeleopClient.connect(url, ...) as c:`."""

    def __init__(self, ws: AsyncConnection, first: Any) -> None:
        self.ws, self.first = ws, first

    @classmethod
    async def connect(cls, url: str, role: str = "observer", token: str | None = None,
                      close_timeout: float = CLOSE_TIMEOUT,
                      **connect_args: Any) -> AsyncTeleopClient:
        ws = await async_connect(teleop_url(url), close_timeout=close_timeout, **connect_args)
        await ws.send(hello_frame(role, token))
        return cls(ws, parse(await ws.recv()))

    async def send_sample(self, axes: Iterable[float] = (0, 0, 0, 0),
                          pressed: Iterable[int] = (), pad: int = 0, t: float | None = None,
                          seq: int | None = None) -> int:
        await self.ws.send(self._sample(axes, pressed, pad, t, seq))
        return self.seq

    async def command(self, action: str, value: str | None = None, token: str | None = None
                      ) -> None:
        await self.ws.send(command_frame(action, value, token))

    async def ping(self, t: float | None = None) -> None:
        await self.ws.send(protocol.Ping(type="ping", t=t).model_dump_json())

    async def send_raw(self, text: str) -> None:
        """A frame as it is, valid or not (the fault benchmark's hostile input)."""
        await self.ws.send(text)

    async def recv_json(self, timeout: float | None = 5.0) -> dict:
        """The next message as the JSON object that came over the wire (no model: cheaper at
        benchmark rates)."""
        return json.loads(await asyncio.wait_for(self.ws.recv(), timeout))

    async def recv(self, timeout: float | None = 5.0) -> Any:
        return parse(await asyncio.wait_for(self.ws.recv(), timeout))

    async def states(self, timeout: float | None = 5.0) -> AsyncIterator[StateMessage]:
        while True:
            message = await self.recv(timeout)
            if isinstance(message, ErrorMessage):
                raise TeleopError(message)
            if isinstance(message, StateMessage):
                yield message

    async def close(self) -> None:
        await self.ws.close()

    async def __aenter__(self) -> AsyncTeleopClient:
        return self

    async def __aexit__(self, *exc: object) -> None:
        await self.close()
