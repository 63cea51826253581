"""The FastAPI app factory: one process, one port for REST, teleop, the pages and viser."""

from __future__ import annotations

import asyncio
import contextlib
from collections.abc import AsyncIterator
from pathlib import Path

import viser
from fastapi import FastAPI, Request
from fastapi.exceptions import RequestValidationError
from fastapi.responses import FileResponse, JSONResponse
from fastapi.staticfiles import StaticFiles
from starlette.exceptions import HTTPException

from app import ik
from app.robot import Robot
from app.scene import ArmScene
from app.server import guards, rest, teleop_ws, viser_proxy
from app.server.hub import Hub
from app.server.metrics import Metrics
from app.server.pool import SolverPool
from app.server.schemas import describe_validation_error, state_joint_count
from app.server.station import Station
from app.teleop.session import TeleopConfig, TeleopSession

STATIC = Path(__file__).resolve().parents[2] / "static"


def create_app(robot: Robot, operator_token: str, workers: int = 2,
               teleop: TeleopConfig | None = None) -> FastAPI:
    @contextlib.asynccontextmanager
    async def lifespan(app: FastAPI) -> AsyncIterator[None]:
        await asyncio.to_thread(ik.warm_up)
        session = TeleopSession(robot, teleop)
        server = viser.ViserServer(host="127.0.0.1", port=0, label="DPSO teleop", verbose=False)
        ws = session.workspace
        scene = ArmScene(server, robot, ws.radius, (ws.z_min, ws.z_max))
        st = Station(robot=robot, operator_token=operator_token, session=session,
                     pool=SolverPool(workers), metrics=Metrics(), hub=Hub(),
                     viser_server=server, scene=scene)
        app.state.station = st
        watchdog = asyncio.create_task(teleop_ws.watchdog(st))
        try:
            yield
        finally:
            watchdog.cancel()
            st.close()

    app = FastAPI(title="DPSO teleoperation station",
                  description="Inverse kinematics by Dual Particle Swarm Optimization for the "
                              "nuclear-dismantling arm, a gamepad teleop websocket and a live "
                              "viser scene. Metres and radians; RPY is intrinsic X-Y-Z.",
                  version="0.1.0", lifespan=lifespan)
    # Added innermost first: headers go on every response, the 413s included.
    app.add_middleware(guards.BodyLimit)
    app.add_middleware(guards.CountRequests)
    app.add_middleware(guards.SecurityHeaders)
    app.add_exception_handler(HTTPException, guards.http_error)
    build_openapi = app.openapi
    app.openapi = lambda: app.openapi_schema or state_joint_count(build_openapi(), robot.dof)

    @app.exception_handler(RequestValidationError)
    async def invalid_request(_: Request, exc: RequestValidationError) -> JSONResponse:
        errors = [{"loc": list(e.get("loc", ())), "msg": e.get("msg", ""), "type": e.get("type")}
                  for e in exc.errors()]
        return JSONResponse({"detail": describe_validation_error(exc), "errors": errors}, 422)

    @app.exception_handler(ValueError)
    async def invalid_value(_: Request, exc: ValueError) -> JSONResponse:
        return JSONResponse({"detail": str(exc)}, 422)

    app.include_router(rest.router)
    app.include_router(teleop_ws.router)
    app.include_router(viser_proxy.router)
    app.mount("/static", StaticFiles(directory=STATIC), name="static")

    @app.get("/", include_in_schema=False)
    async def console() -> FileResponse:
        return FileResponse(STATIC / "console.html")

    @app.get("/observer", include_in_schema=False)
    async def observer() -> FileResponse:
        return FileResponse(STATIC / "observer.html")

    return app
