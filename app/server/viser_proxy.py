"""The viser client under /viser/ on the FastAPI port: its page from the wheel, its websocket
proxied to the viser server bound to 127.0.0.1 (viser has no authentication of its own, so the
FastAPI app is the only door, and it checks the browser's Origin as the teleop socket does).
The browser asks for subprotocol viser-v<version>; the proxy
accepts with the same one and opens the upstream connection with it, or viser closes (1002).

The page is viser's own with one script put first: below Mantine's xs breakpoint (36em) viser
swaps its control panel for a bottom sheet that opens expanded over the whole view and ignores
the server's `main_panel.minimize()` (viser 1.1.1 has no option for it; `control_layout` is
deprecated). The script answers that one media query "no", so a phone gets the docked panel,
minimised like everywhere else.
"""

from __future__ import annotations

import asyncio
import contextlib
import functools
from pathlib import Path

import viser
import websockets
from fastapi import APIRouter, WebSocket, WebSocketDisconnect
from fastapi.responses import HTMLResponse, RedirectResponse

router = APIRouter()
CLIENT_PAGE = Path(viser.__file__).parent / "client" / "build" / "index.html"
NO_PHONE_SHEET = ("<script>(() => { const ask = window.matchMedia.bind(window); window.matchMedia = "
                  "(q) => ask(/max-width:\\s*36em/.test(q) ? 'not all' : q); })();</script>")


@functools.cache
def _client_page() -> str:
    page = CLIENT_PAGE.read_text(encoding="utf-8")
    head = page.index("<head>") + len("<head>")
    return page[:head] + NO_PHONE_SHEET + page[head:]


@router.get("/viser", include_in_schema=False)
async def viser_redirect() -> RedirectResponse:
    return RedirectResponse("/viser/")


@router.get("/viser/", include_in_schema=False)
async def viser_page() -> HTMLResponse:
    return HTMLResponse(_client_page())


@router.websocket("/viser")  # the client drops the trailing slash of its page's URL
@router.websocket("/viser/")
async def viser_socket(websocket: WebSocket) -> None:
    st = websocket.app.state.station
    if not st.access.origins.allows(websocket.headers.get("origin"),
                                    websocket.headers.get("host"), websocket.url.scheme):
        await websocket.close(code=1008)  # before accepting: the browser sees a refused upgrade
        return
    port = st.viser_port
    protocols = list(websocket.scope.get("subprotocols", []))
    try:
        upstream = await websockets.connect(f"ws://127.0.0.1:{port}/", subprotocols=protocols,
                                            max_size=None, open_timeout=5)
    except (OSError, websockets.InvalidHandshake):
        await websocket.close(code=1011)
        return
    await websocket.accept(subprotocol=upstream.subprotocol)
    async with upstream:
        tasks = [asyncio.create_task(_browser_to_viser(websocket, upstream)),
                 asyncio.create_task(_viser_to_browser(upstream, websocket))]
        _, pending = await asyncio.wait(tasks, return_when=asyncio.FIRST_COMPLETED)
        for task in pending:
            task.cancel()
    with contextlib.suppress(RuntimeError, WebSocketDisconnect):
        await websocket.close()


async def _browser_to_viser(websocket: WebSocket, upstream) -> None:
    with contextlib.suppress(WebSocketDisconnect, websockets.ConnectionClosed):
        while True:
            message = await websocket.receive()
            if message["type"] == "websocket.disconnect":
                return
            data = message.get("bytes")
            await upstream.send(data if data is not None else message.get("text", ""))


async def _viser_to_browser(upstream, websocket: WebSocket) -> None:
    with contextlib.suppress(websockets.ConnectionClosed, RuntimeError, WebSocketDisconnect):
        async for data in upstream:
            if isinstance(data, bytes):
                await websocket.send_bytes(data)
            else:
                await websocket.send_text(data)
