"""`python -m app serve`: resolve the operator token, then run uvicorn with the settings; the
station's URLs are printed once it answers (a URL printed before that is one a newcomer opens
onto "connection refused")."""

from __future__ import annotations

import secrets
import threading
import time
import urllib.request

import uvicorn
from pydantic import SecretStr

from app.config import Settings
from app.robot import Robot
from app.server.app import create_app

WS_PING_INTERVAL = 2.0  # s: a link that stops answering pings is closed after ~4 s
WS_PING_TIMEOUT = 2.0
GRACEFUL_SHUTDOWN_S = 2
# No permessage-deflate (uvicorn offers it by default): it compresses every frame once per socket,
# so a state fanned out to 200 observers was compressed 200 times: 23% of the event loop thread's
# time, two thirds of its sends' (py-spy during `bench observers`), and the operator's frames
# waited behind it. A state is ~1 kB; OBSERVER_RATE of them a second is no load on any link.
WS_PER_MESSAGE_DEFLATE = False
ANSWER_POLL_S = 0.2  # between two looks at /healthz while the station starts


def serve(settings: Settings, robot: Robot) -> int:
    base = f"http://{settings.host}:{settings.port}"
    if settings.api_only:
        lines = [f"REST IK only (no teleop, no viser): {base}/solve   API docs: {base}/docs"]
    else:
        generated = settings.operator_token is None
        lines = []
        if generated:
            token = secrets.token_urlsafe(12)
            settings = settings.model_copy(update={"operator_token": SecretStr(token)})
            lines.append("operator token (generated; set --operator-token or DPSO_OPERATOR_TOKEN "
                         f"to choose one): {token}")
        # The token goes in the fragment, which browsers never send: not in access logs or Referers.
        console = f"{base}/#token={token}" if generated else f"{base}/ (the operator token you set)"
        state = settings.state_dir.resolve() if settings.state_dir else "none (not remembered)"
        lines.append(f"console: {console}   observers: {base}/observer   API docs: {base}/docs   "
                     f"safety state and recordings: {state}")
    server = uvicorn.Server(uvicorn.Config(
        create_app(robot, settings),
        host=settings.host, port=settings.port, log_level="info", access_log=settings.access_log,
        ws_max_size=1 << 20,
        ws_ping_interval=WS_PING_INTERVAL, ws_ping_timeout=WS_PING_TIMEOUT,
        ws_per_message_deflate=WS_PER_MESSAGE_DEFLATE,
        # On SIGTERM uvicorn waits for open requests and sockets up to the graceful timeout, then
        # cancels them; the lifespan's exit then cancels any solve still running (ik.Cancel), so
        # the process is gone within ~3 s even mid-batch.
        timeout_graceful_shutdown=GRACEFUL_SHUTDOWN_S))
    threading.Thread(target=_announce_when_up, args=(server, base, lines), daemon=True,
                     name="announce").start()
    server.run()
    return 0


def _announce_when_up(server: uvicorn.Server, base: str, lines: list[str]) -> None:
    """Print `lines` once the station answers GET /healthz (nothing if it never starts)."""
    while not server.should_exit:
        if server.started:
            try:
                with urllib.request.urlopen(f"{base}/healthz", timeout=2) as answer:
                    if answer.status == 200:
                        print("\n".join(lines), flush=True)
                        return
            except OSError:
                pass
        time.sleep(ANSWER_POLL_S)
