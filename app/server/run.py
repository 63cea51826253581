"""`python -m app serve`: resolve the tokens and the state directory, then run uvicorn."""

from __future__ import annotations

import argparse
import os
import secrets

import uvicorn

from app.robot import Robot
from app.server.access import OriginPolicy
from app.server.app import create_app
from app.server.station import Access

TOKEN_ENV = "DPSO_OPERATOR_TOKEN"
OBSERVER_TOKEN_ENV = "DPSO_OBSERVER_TOKEN"
WS_PING_INTERVAL = 2.0  # s: a link that stops answering pings is closed after ~4 s
WS_PING_TIMEOUT = 2.0
GRACEFUL_SHUTDOWN_S = 2


def serve(args: argparse.Namespace, robot: Robot) -> int:
    if args.workers < 1:
        raise ValueError("--workers must be at least 1")
    token = args.operator_token or os.environ.get(TOKEN_ENV)
    generated = not token
    if generated:
        token = secrets.token_urlsafe(12)
    access = Access(operator_token=token,
                    observer_token=args.observer_token or os.environ.get(OBSERVER_TOKEN_ENV),
                    origins=OriginPolicy.of(args.allowed_origin), max_clients=args.max_clients)
    base = f"http://{args.host}:{args.port}"
    # The token goes in the fragment, which browsers never send: not in access logs or Referers.
    console = f"{base}/#token={token}" if generated else f"{base}/ (the operator token you set)"
    if generated:
        print(f"operator token (generated; set --operator-token or {TOKEN_ENV} to choose one): "
              f"{token}", flush=True)
    print(f"console: {console}   observers: {base}/observer   API docs: {base}/docs   "
          f"safety state: {os.path.abspath(args.state_dir)}", flush=True)
    uvicorn.run(create_app(robot, token, workers=args.workers, state_dir=args.state_dir,
                           access=access),
                host=args.host, port=args.port, log_level="info", ws_max_size=1 << 20,
                ws_ping_interval=WS_PING_INTERVAL, ws_ping_timeout=WS_PING_TIMEOUT,
                # On SIGTERM uvicorn waits for open requests and sockets up to the graceful
                # timeout, then cancels them; the lifespan's exit then cancels any solve still
                # running (ik.Cancel), so the process is gone within ~3 s even mid-batch.
                timeout_graceful_shutdown=GRACEFUL_SHUTDOWN_S)
    return 0
