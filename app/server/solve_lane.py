"""POST /solve's well-formed requests answered without FastAPI's routing.

Measured (an `--api-only` replica, one client's sequential /solve on a keep-alive connection,
`python -m app bench rest`): FastAPI's routing, dependency solving and endpoint wrapping cost
~0.2 ms of a 0.87 ms round trip, four times the solve itself.

The lane answers only what it can answer exactly as the route does: a POST to /solve whose
content type is application/json and whose body SolveRequest validates. It then runs the route's
own function (`rest.solve`) and hands what it raises to the app's own exception handlers, so the
answer, its status, its headers and its errors are the route's. Anything else (another path or
method, another content type, a body the model refuses) goes on to FastAPI with the body as it
came, and the route answers it: its 422s name the problem, its OpenAPI schema describes /solve.

It sits inside the other guards (BodyLimit hands it the body in one piece, the security headers
and the request counter see its answers as any other).
"""

from __future__ import annotations

import inspect
from collections.abc import Callable

from pydantic import ValidationError
from starlette.datastructures import Headers
from starlette.exceptions import HTTPException
from starlette.requests import Request
from starlette.routing import BaseRoute
from starlette.types import ASGIApp, Message, Receive, Scope, Send

from app.server import rest
from app.server.guards import route_of
from app.wire.rest import SolveRequest

PATH = "/solve"


class SolveLane:
    def __init__(self, app: ASGIApp) -> None:
        self.app = app
        self._route: BaseRoute | None = None  # /solve's, found at the first request it takes

    async def __call__(self, scope: Scope, receive: Receive, send: Send) -> None:
        if not _for_lane(scope):
            await self.app(scope, receive, send)
            return
        message = await receive()
        req = _validated(message)
        if req is None:
            await self.app(scope, _replaying(message, receive), send)
            return
        # the route FastAPI's routing would have chosen (the request counter reads it)
        self._route = scope["route"] = self._route or route_of(scope)
        request = Request(scope, receive, send)
        try:
            response = await rest.solve(req, request)
        except Exception as exc:
            handler = _handler(scope["app"].exception_handlers, exc)
            if handler is None:
                raise  # as from the route: ServerErrorMiddleware answers 500
            response = handler(request, exc)
            if inspect.isawaitable(response):
                response = await response
        await response(scope, receive, send)


def _for_lane(scope: Scope) -> bool:
    """A POST to /solve (under the app's root path) with a JSON body, by its content type."""
    if scope["type"] != "http" or scope["method"] != "POST":
        return False
    path, root = scope["path"], scope.get("root_path", "")
    if (path[len(root):] if root and path.startswith(root) else path) != PATH:
        return False
    media = Headers(scope=scope).get("content-type", "").partition(";")[0]
    return media.strip().lower() == "application/json"


def _validated(message: Message) -> SolveRequest | None:
    """The request a whole body in one message validates to, else None (the route answers)."""
    if message["type"] != "http.request" or message.get("more_body", False):
        return None
    try:
        return SolveRequest.model_validate_json(message.get("body", b""))
    except ValidationError:
        return None


def _replaying(first: Message, receive: Receive) -> Receive:
    """`receive` with the message the lane already took handed out again first."""
    pending: list[Message] = [first]

    async def replay() -> Message:
        return pending.pop() if pending else await receive()

    return replay


def _handler(handlers: dict, exc: Exception) -> Callable | None:
    """The app's handler for exc, looked up as Starlette's ExceptionMiddleware does: an
    HTTPException's status code first, then exc's class or its nearest base."""
    if isinstance(exc, HTTPException) and exc.status_code in handlers:
        return handlers[exc.status_code]
    for cls in type(exc).__mro__:
        if cls in handlers and cls is not Exception:
            return handlers[cls]
    return None
