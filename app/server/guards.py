"""HTTP guards: a request body limit, security headers on every response, a 422 (not 400) for
bodies FastAPI cannot even parse, and the per-route request counter.

The middlewares are pure ASGI: Starlette's BaseHTTPMiddleware (`@app.middleware("http")`) runs
the app's receive inside a task group, where `Request.is_disconnected()` never sees the client
hang up, and the routes need that to cancel solves nobody waits for any more.
"""

from __future__ import annotations

from fastapi.exception_handlers import http_exception_handler
from fastapi.responses import JSONResponse, Response
from starlette.datastructures import Headers
from starlette.exceptions import HTTPException
from starlette.requests import Request
from starlette.routing import BaseRoute, Match
from starlette.types import ASGIApp, Message, Receive, Scope, Send

MAX_BODY_BYTES = 1 << 20  # 1 MiB: a full 1000-target batch is ~250 kB

_COMMON = "base-uri 'self'; form-action 'self'; object-src 'none'"
# The console, the dashboard and /static: same-origin scripts, styles and websockets only (the
# pages have no inline script, handler or style); data: for the SVG favicon. The embedded 3D view
# is framed from another site of this same station (its own renderer process, so it cannot
# starve the gamepad loop: static/js/viewer-frame.js), so frames may come from `frames`.
PAGE_CSP = ("default-src 'self'; frame-src 'self' {frames}; img-src 'self' data:; "
            f"frame-ancestors 'self'; {_COMMON}")
# The viser client (/viser/) is a prebuilt single-file bundle: it unpacks itself from an inline
# script, evaluates strings once its scene is live, runs WebAssembly and blob: workers, and uses
# data:/blob: images and fonts. The console frames it from another site of this station.
VISER_CSP = ("default-src 'self'; script-src 'self' 'unsafe-inline' 'unsafe-eval' "
             "'wasm-unsafe-eval'; style-src 'self' 'unsafe-inline'; "
             "img-src 'self' data: blob:; font-src 'self' data:; worker-src 'self' blob:; "
             "connect-src 'self' data: blob:; frame-ancestors 'self' {frames}; " + _COMMON)
# /docs and /redoc: Swagger UI and ReDoc from /static-docs (fastapi-offline's assets); both inject
# styles, ReDoc draws data: images and runs a blob: worker.
DOCS_CSP = ("default-src 'self'; style-src 'self' 'unsafe-inline'; img-src 'self' data:; "
            f"worker-src 'self' blob:; frame-ancestors 'self'; {_COMMON}")
CSP_BY_PREFIX = (("/viser", VISER_CSP), ("/docs", DOCS_CSP), ("/redoc", DOCS_CSP))
LOOPBACK_TWIN = {"127.0.0.1": "localhost", "localhost": "127.0.0.1"}


def twin_sites(host: str | None) -> list[str]:
    """This station under its other loopback name (127.0.0.1 <-> localhost), same port."""
    if not host:
        return []
    name, _, port = host.partition(":")
    twin = LOOPBACK_TWIN.get(name.lower())
    return [f"http://{twin}{':' + port if port else ''}"] if twin else []


def csp_for(path: str, host: str | None = None, origins: tuple[str, ...] = ()) -> str:
    frames = " ".join([*twin_sites(host), *origins])
    for prefix, policy in CSP_BY_PREFIX:
        if path == prefix or path.startswith(prefix + "/"):
            return policy.format(frames=frames)
    return PAGE_CSP.format(frames=frames)


class _AtResponseStart:
    """Pure ASGI middleware that sees, and may change, the start message of every HTTP response
    (status and headers); bodies, streamed or files, pass through untouched."""

    def __init__(self, app: ASGIApp) -> None:
        self.app = app

    async def __call__(self, scope: Scope, receive: Receive, send: Send) -> None:
        if scope["type"] != "http":
            await self.app(scope, receive, send)
            return

        async def send_started(message: Message) -> None:
            if message["type"] == "http.response.start":
                message = self.started(scope, message)
            await send(message)

        await self.app(scope, receive, send_started)

    def started(self, scope: Scope, message: Message) -> Message:
        raise NotImplementedError


class SecurityHeaders(_AtResponseStart):
    """Adds the CSP for the path, nosniff and no-referrer to every HTTP response; `origins` are
    the --allowed-origin sites, which may also frame the 3D view or be framed by the console."""

    def __init__(self, app: ASGIApp, origins: tuple[str, ...] = ()) -> None:
        super().__init__(app)
        self.origins = origins

    def started(self, scope: Scope, message: Message) -> Message:
        policy = csp_for(scope["path"], Headers(scope=scope).get("host"), self.origins)
        extra = [(b"content-security-policy", policy.encode()),
                 (b"x-content-type-options", b"nosniff"),
                 (b"referrer-policy", b"no-referrer")]
        return {**message, "headers": [*message.get("headers", []), *extra]}


class BodyLimit:
    """413 for a request body over MAX_BODY_BYTES: at once, reading nothing, when Content-Length
    says so; else (chunked) as soon as the chunks received pass the limit. A body within the
    limit is read here (at most 1 MiB held) and handed to the app in one piece."""

    def __init__(self, app: ASGIApp, max_bytes: int = MAX_BODY_BYTES) -> None:
        self.app, self.max_bytes = app, max_bytes

    async def __call__(self, scope: Scope, receive: Receive, send: Send) -> None:
        if scope["type"] != "http":
            await self.app(scope, receive, send)
            return
        declared = Headers(scope=scope).get("content-length", "")
        if declared.isdigit() and int(declared) > self.max_bytes:
            await self._too_large(scope, receive, send)
            return
        chunks: list[bytes] = []
        size = 0
        more = True
        while more:
            message = await receive()
            if message["type"] != "http.request":
                return  # the client left before sending its whole body: nobody to answer
            chunks.append(message.get("body", b""))
            size += len(chunks[-1])
            if size > self.max_bytes:
                await self._too_large(scope, receive, send)
                return
            more = message.get("more_body", False)
        body: bytes | None = b"".join(chunks)

        async def replay() -> Message:
            nonlocal body
            if body is None:
                return await receive()  # after the body: wait for the disconnect
            message, body = {"type": "http.request", "body": body, "more_body": False}, None
            return message

        await self.app(scope, replay, send)

    async def _too_large(self, scope: Scope, receive: Receive, send: Send) -> None:
        # Connection: close, since the rest of the body is never read.
        response = JSONResponse({"detail": f"request: the body is over {self.max_bytes} bytes"},
                                413, headers={"connection": "close"})
        await response(scope, receive, send)


class CountRequests(_AtResponseStart):
    """Counts every HTTP response by route template and status (`dpso_http_requests_total`)."""

    def started(self, scope: Scope, message: Message) -> Message:
        station = getattr(scope["app"].state, "station", None)
        if station is not None:
            station.metrics.requests.labels(route=route_template(scope),
                                            status=str(message["status"])).inc()
        return message


def route_template(scope: Scope) -> str:
    """The template of the route a request is for: the one routing chose, else (the routes
    Starlette adds itself, such as /openapi.json, and the requests answered before routing,
    such as a 413) the first of the app's routes (`app.state.routes`, the included routers'
    with theirs) that has a template and matches it; "unmatched" for none (a 404)."""
    return getattr(scope.get("route") or route_of(scope), "path", "unmatched")


def route_of(scope: Scope) -> BaseRoute | None:
    """The first of the app's routes with a template that matches the request fully."""
    return next((r for r in scope["app"].state.routes if getattr(r, "path", None)
                 and r.matches(scope)[0] is Match.FULL), None)


async def http_error(request: Request, exc: HTTPException) -> Response:
    """FastAPI answers 400 "There was an error parsing the body" when the JSON parser fails with
    something other than a JSONDecodeError (a number of over 4300 digits, nesting deeper than
    Python's recursion limit); docs/rest-api.md promises 422 with a `detail` for any unparseable body."""
    if exc.status_code == 400 and isinstance(exc.__cause__, ValueError | RecursionError):
        return JSONResponse({"detail": "request: the body is not JSON this server can parse "
                                       "(nested too deeply or a number too long)"}, 422)
    return await http_exception_handler(request, exc)
