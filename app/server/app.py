"""The FastAPI app factory: one process, one port for REST, teleop, the pages and viser; or,
with `api_only`, the REST IK alone (no teleop session, no viser, no state), to run as replicas."""

from __future__ import annotations

import asyncio
import contextlib
import importlib.resources
import io
import logging
from collections.abc import AsyncIterator
from dataclasses import replace
from pathlib import Path

import fastapi_offline
import viser
from fastapi import FastAPI, Request
from fastapi.exceptions import RequestValidationError
from fastapi.responses import FileResponse, JSONResponse, Response
from fastapi.staticfiles import StaticFiles
from starlette.exceptions import HTTPException

from app import ik
from app.cell import CellClearance, load_cell
from app.config import Settings, SettingsError
from app.errors import DpsoError
from app.recording import Recorder
from app.robot import Robot
from app.scene import ArmScene
from app.server import audit, guards, rest, teleop_ws, viser_proxy
from app.server.access import OriginPolicy
from app.server.hub import Hub
from app.server.metrics import Metrics
from app.server.pool import SolverPool
from app.server.rest import Api
from app.server.solve_lane import SolveLane
from app.server.station import Access, Station
from app.teleop.faults import describe
from app.teleop.persistence import Persister, SavedState, StateStore
from app.teleop.safety import EstopLatch, latched_start
from app.teleop.session import TeleopSession
from app.teleop.warm_up import warm_up_session
from app.teleop.workspace import Workspace
from app.wire.rest import describe_validation_error, state_joint_count

# The pages: package data of app.static (pyproject maps the source's static/ onto it), so they
# are found the same way in a checkout, an editable install and an installed wheel.
STATIC = Path(str(importlib.resources.files("app.static")))
# Swagger UI and ReDoc from a pip package, so /docs and /redoc work offline; the pages that load
# them are ours (static/api-*.html), with no inline script, so they work under a strict CSP.
DOCS_ASSETS = Path(fastapi_offline.__file__).parent / "static"
REDOC_CDN_LOGO = "https://cdn.redoc.ly/redoc/logo-mini.svg"
DOC_PAGES = {"/docs": "api-docs.html", "/redoc": "api-redoc.html"}
TELEOP_PAGES = {"/": "console.html", "/observer": "observer.html"}
log = logging.getLogger(__name__)


def _viser_server() -> viser.ViserServer:
    """viser on a private port (served through /viser), without its start-up banner: that prints
    the private port's URL, which a newcomer opened instead of the console (`verbose=False`
    silences only its per-connection lines; the banner goes to stdout whatever it is)."""
    with contextlib.redirect_stdout(io.StringIO()):
        return viser.ViserServer(host="127.0.0.1", port=0, label="DPSO teleop", verbose=False)


def _restore(robot: Robot, state_dir: str | Path | None
             ) -> tuple[SavedState, str | None, Persister | None]:
    """The saved safety state (latched when missing, invalid or left uncleanly) and the
    persister to keep it (None when it cannot be kept: then the station starts latched)."""
    if state_dir is None:
        problem = "no state directory: this station does not remember its safety state"
        return SavedState(latched_start(problem), robot.home), problem, None
    store = StateStore(state_dir, robot)
    saved, problem = store.load()
    try:
        return saved, problem, Persister(store, saved)
    except OSError as exc:
        problem = f"the safety state cannot be kept in {store.directory} ({describe(exc)})"
        return replace(saved, estop_reason=problem), problem, None


def _latch(saved: SavedState, persister: Persister | None) -> EstopLatch:
    """The e-stop latch (safety R9), written through the persister before it is visible (R13);
    a joint write that fails latches it (R12)."""
    estop = EstopLatch(saved.estop_reason, persister.save_reason if persister else None)
    if persister is not None:
        persister.failed = lambda exc: estop.latch(
            f"internal fault: the safety state can no longer be kept ({describe(exc)})")
    return estop


def access_of(settings: Settings) -> Access:
    """Who may connect, from the settings; a station needs its operator token by now."""
    if settings.operator_token is None:
        raise SettingsError("operator_token: a station needs one (serve generates it)")
    observer = settings.observer_token
    return Access(operator_token=settings.operator_token.get_secret_value(),
                  observer_token=None if observer is None else observer.get_secret_value(),
                  origins=OriginPolicy.of(settings.allowed_origins),
                  max_clients=settings.max_clients)


def create_app(robot: Robot, settings: Settings, access: Access | None = None) -> FastAPI:
    """The station (or, with `settings.api_only`, the REST IK alone). With `settings.state_dir`
    the safety state survives restarts (`teleop.persistence`) and operator sessions are recorded
    (`app.recording`); without it (tests, the benchmarks) the station starts latched and
    remembers nothing. `access` overrides the one made from the settings (tests)."""
    if not settings.api_only:
        access = access or access_of(settings)
    clearance = None if settings.cell is None else CellClearance(robot, load_cell(settings.cell))

    @contextlib.asynccontextmanager
    async def lifespan(app: FastAPI) -> AsyncIterator[None]:
        await asyncio.to_thread(ik.warm_up)
        pool, metrics = SolverPool(settings.workers), Metrics()
        if settings.api_only:
            app.state.api = Api(robot, settings, Workspace.of(robot), pool, metrics, clearance)
            try:
                yield
            finally:
                pool.shutdown()
            return
        saved, problem, persister = _restore(robot, settings.state_dir)
        if problem is not None:
            log.warning("starting with the e-stop latched: %s (safety state: %s)", problem,
                        settings.state_dir.resolve() if settings.state_dir else "not kept")
        await asyncio.to_thread(warm_up_session, robot, settings.teleop_config(), clearance)
        session = TeleopSession(robot, settings.teleop_config(), saved,
                                estop=_latch(saved, persister), clearance=clearance)
        server = _viser_server()
        ws = session.workspace
        t = settings.teleop
        scene = ArmScene(server, robot, ws.radius, (ws.z_min, ws.z_max), clearance,
                         (t.slow_distance, t.stop_distance))
        app.state.api = Api(robot, settings, ws, pool, metrics, clearance)
        recordings = settings.recordings_dir
        st = Station(robot=robot, access=access, session=session, pool=pool,
                     metrics=metrics, hub=Hub(), viser_server=server, scene=scene,
                     loop=asyncio.get_running_loop(), persister=persister,
                     startup_problem=problem,
                     recorder=None if recordings is None else
                     Recorder(recordings, robot, settings.recording,
                              cell=None if clearance is None else clearance.cell))
        app.state.station = st
        try:
            yield
        finally:
            st.close()

    app = FastAPI(title="DPSO teleoperation station",
                  description="Inverse kinematics by Dual Particle Swarm Optimization for the "
                              "nuclear-dismantling arm, a gamepad teleop websocket and a live "
                              "viser scene. Metres and radians; RPY is intrinsic X-Y-Z.",
                  version="0.1.0", lifespan=lifespan, docs_url=None, redoc_url=None,
                  # operation ids are the routes' names (solve, robot_urdf, ...): what a
                  # generated client calls them
                  generate_unique_id_function=lambda route: route.name)
    # Added innermost first: headers go on every response, the 413s included.
    app.add_middleware(SolveLane)
    app.add_middleware(guards.BodyLimit)
    app.add_middleware(guards.CountRequests)
    origins = () if access is None else tuple(sorted(access.origins.allowed))
    app.add_middleware(guards.SecurityHeaders, origins=origins)
    app.add_exception_handler(HTTPException, guards.http_error)
    build_openapi = app.openapi
    app.openapi = lambda: app.openapi_schema or state_joint_count(build_openapi(), robot.dof)

    @app.exception_handler(RequestValidationError)
    async def invalid_request(_: Request, exc: RequestValidationError) -> JSONResponse:
        errors = [{"loc": list(e.get("loc", ())), "msg": e.get("msg", ""), "type": e.get("type")}
                  for e in exc.errors()]
        return JSONResponse({"detail": describe_validation_error(exc), "errors": errors}, 422)

    @app.exception_handler(DpsoError)
    async def invalid_value(_: Request, exc: DpsoError) -> JSONResponse:
        return JSONResponse({"detail": str(exc)}, 422)

    routers = [rest.router] if settings.api_only else \
        [rest.router, teleop_ws.router, audit.router, viser_proxy.router]
    for router in routers:
        app.include_router(router)
    pages = DOC_PAGES if settings.api_only else {**TELEOP_PAGES, **DOC_PAGES}
    app.mount("/static", StaticFiles(directory=STATIC), name="static")
    redoc = (DOCS_ASSETS / "redoc.standalone.js").read_text().replace(REDOC_CDN_LOGO, "/static/favicon.svg")

    @app.get("/static-docs/redoc.standalone.js", include_in_schema=False)
    async def redoc_script() -> Response:  # ReDoc's side menu shows a logo from its CDN: ours
        return Response(redoc, media_type="text/javascript")

    app.mount("/static-docs", StaticFiles(directory=DOCS_ASSETS), name="static-docs")
    for path, page in pages.items():
        app.add_api_route(path, _page(STATIC / page), include_in_schema=False)
    # every route with its template, the included routers' too (the request counter's fallback)
    app.state.routes = [*app.router.routes, *(r for router in routers for r in router.routes)]
    return app


def _page(file: Path):
    async def page() -> FileResponse:
        return FileResponse(file)
    return page
