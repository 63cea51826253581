"""`python -m app serve`: resolve the operator token, then run uvicorn with the app."""

from __future__ import annotations

import argparse
import os
import secrets

import uvicorn

from app.robot import Robot
from app.server.app import create_app

TOKEN_ENV = "DPSO_OPERATOR_TOKEN"
GRACEFUL_SHUTDOWN_S = 2


def serve(args: argparse.Namespace, robot: Robot) -> int:
    token = args.operator_token or os.environ.get(TOKEN_ENV)
    if not token:
        token = secrets.token_urlsafe(12)
        print(f"operator token (generated; set --operator-token or {TOKEN_ENV} to choose one): "
              f"{token}", flush=True)
    if args.workers < 1:
        raise ValueError("--workers must be at least 1")
    print(f"console: http://{args.host}:{args.port}/?token={token}   observers: "
          f"http://{args.host}:{args.port}/observer   API docs: http://{args.host}:{args.port}/docs",
          flush=True)
    # On SIGTERM uvicorn waits for open requests and sockets up to the graceful timeout, then
    # cancels them; the lifespan's exit then cancels any solve still running (ik.Cancel), so the
    # process is gone within ~3 s even mid-batch.
    uvicorn.run(create_app(robot, token, workers=args.workers), host=args.host, port=args.port,
                log_level="info", ws_max_size=1 << 20,
                timeout_graceful_shutdown=GRACEFUL_SHUTDOWN_S)
    return 0
