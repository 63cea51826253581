"""HTTP guards: the request body limit, security headers on every response, and a 422 (not 400)
for bodies FastAPI cannot even parse.

The body limit itself is FastAPI's `max_body_size` (Starlette's RequestBodyLimitMiddleware): a
Content-Length over the limit is answered 413 before any of the body is read, and a chunked body
is counted as it arrives and answered 413 as soon as it passes the limit.
"""

from __future__ import annotations

from fastapi.exception_handlers import http_exception_handler
from fastapi.responses import JSONResponse, Response
from starlette.exceptions import HTTPException
from starlette.requests import Request
from starlette.types import ASGIApp, Message, Receive, Scope, Send

MAX_BODY_BYTES = 1 << 20  # 1 MiB: a full 1000-target batch is ~250 kB

_COMMON = "frame-ancestors 'self'; base-uri 'self'; form-action 'self'; object-src 'none'"
# The console, the observer page and /static: same-origin scripts, styles, frames (the viser
# iframe) and websockets only; data: for the inline SVG favicon. The pages' few inline style
# attributes need 'unsafe-inline' for styles (never for scripts).
PAGE_CSP = (f"default-src 'self'; img-src 'self' data:; style-src 'self' 'unsafe-inline'; "
            f"{_COMMON}")
# The viser client (/viser/) is a prebuilt single-file bundle: it unpacks itself from an inline
# script, runs blob: workers and WebAssembly, and uses data:/blob: images and fonts.
VISER_CSP = ("default-src 'self'; script-src 'self' 'unsafe-inline' 'unsafe-eval' "
             "'wasm-unsafe-eval' blob:; style-src 'self' 'unsafe-inline'; "
             "img-src 'self' data: blob:; font-src 'self' data:; worker-src 'self' blob:; "
             f"connect-src 'self' data: blob:; {_COMMON}")
# FastAPI's /docs and /redoc load Swagger UI / ReDoc from the jsDelivr CDN with an inline
# bootstrap script. The one place to change once they are served from /static.
DOCS_CSP = ("default-src 'self'; script-src 'self' 'unsafe-inline' https://cdn.jsdelivr.net; "
            "style-src 'self' 'unsafe-inline' https://cdn.jsdelivr.net; "
            "img-src 'self' data: https://fastapi.tiangolo.com; worker-src 'self' blob:; "
            f"{_COMMON}")
CSP_BY_PREFIX = (("/viser", VISER_CSP), ("/docs", DOCS_CSP), ("/redoc", DOCS_CSP))


def csp_for(path: str) -> str:
    for prefix, policy in CSP_BY_PREFIX:
        if path == prefix or path.startswith(prefix + "/"):
            return policy
    return PAGE_CSP


class SecurityHeaders:
    """Adds the CSP for the path, nosniff and no-referrer to every HTTP response (pure ASGI, so
    streamed and file responses pass through untouched)."""

    def __init__(self, app: ASGIApp) -> None:
        self.app = app

    async def __call__(self, scope: Scope, receive: Receive, send: Send) -> None:
        if scope["type"] != "http":
            await self.app(scope, receive, send)
            return
        extra = [(b"content-security-policy", csp_for(scope["path"]).encode()),
                 (b"x-content-type-options", b"nosniff"),
                 (b"referrer-policy", b"no-referrer")]

        async def send_with_headers(message: Message) -> None:
            if message["type"] == "http.response.start":
                message = {**message, "headers": [*message.get("headers", []), *extra]}
            await send(message)

        await self.app(scope, receive, send_with_headers)


async def http_error(request: Request, exc: HTTPException) -> Response:
    """FastAPI answers 400 "There was an error parsing the body" when the JSON parser fails with
    something other than a JSONDecodeError (a number of over 4300 digits, nesting deeper than
    Python's recursion limit); the README promises 422 with a `detail` for any unparseable body."""
    if exc.status_code == 400 and isinstance(exc.__cause__, ValueError | RecursionError):
        return JSONResponse({"detail": "request: the body is not JSON this server can parse "
                                       "(nested too deeply or a number too long)"}, 422)
    return await http_exception_handler(request, exc)
