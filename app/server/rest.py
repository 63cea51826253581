"""REST routes (DESIGN.md's contract). Solves run in the worker pool, never on the event loop,
and stop early when the client hangs up, when a batch reaches BATCH_TIME_CAP, or when the server
shuts down."""

from __future__ import annotations

import asyncio
import functools
import itertools
import math
import time
from collections.abc import Callable
from dataclasses import dataclass, field, replace

import numpy as np
from fastapi import APIRouter, HTTPException, Request
from fastapi.responses import PlainTextResponse, Response
from prometheus_client import CONTENT_TYPE_LATEST
from pydantic import TypeAdapter

from app import ik, urdf
from app.cell import Cell, CellClearance
from app.config import Settings
from app.errors import DpsoError
from app.pose import pose_dict
from app.robot import Robot
from app.server.metrics import Metrics
from app.server.pool import SHUTDOWN, PoolFull, SolverPool
from app.teleop.motion.output import stopping_figures
from app.teleop.workspace import Workspace
from app.wire.ops import HealthResponse, RobotResponse, SettingsResponse, errors
from app.wire.rest import (
    MAX_BATCH,
    BatchRequest,
    BatchResponse,
    CellResponse,
    FKRequest,
    FKResponse,
    SolveRequest,
    SolveResponse,
)

BATCH_CHUNK = 64  # targets solved between two looks at the batch's cancel flag
BATCH_TIME_CAP = 30.0  # s a /solve/batch request may take in all, its wait for a thread included
POLL_INTERVAL = 0.1  # s between checks that the client is still connected

router = APIRouter()
ERRORS = errors(413, 422, 503)
SOLVE_RESPONSE, BATCH_RESPONSE = TypeAdapter(SolveResponse), TypeAdapter(BatchResponse)


@dataclass
class Api:
    """What the REST routes need; the same in a station and in an `--api-only` replica, which
    holds nothing else (no teleop session, no viser), so replicas are interchangeable."""

    robot: Robot
    settings: Settings
    workspace: Workspace
    pool: SolverPool
    metrics: Metrics
    clearance: CellClearance | None = None  # the arm in its cell (None: no cell loaded)
    started: float = field(default_factory=time.monotonic)

    @functools.cached_property
    def keepout(self) -> ik.Keepout | None:
        """What the solves keep clear of: the cell at the teleop's stop distance (None: no cell)."""
        if self.clearance is None:
            return None
        return ik.Keepout(self.clearance, self.settings.teleop.stop_distance)

    @functools.cached_property
    def shapes(self) -> CellClearance:
        """The arm's capsules, in its cell or in an empty one (what /fk draws either way)."""
        return self.clearance or CellClearance(self.robot, Cell("none", ()))


def api(request: Request) -> Api:
    return request.app.state.api


def options_of(req: SolveRequest, cancel: ik.Cancel | None = None,
               keepout: ik.Keepout | None = None) -> ik.SolveOptions:
    """A validated request's solver options (the CLI's too); `keepout`, the station's cell,
    unless the request turns it off (`"clearance": false`)."""
    seed = None if req.seed_joints is None else np.array(req.seed_joints, dtype=float)  # the kernel's form
    return ik.SolveOptions(tolerance_position=req.tolerance.position,
                           tolerance_orientation=req.tolerance.orientation,
                           time_budget=req.time_budget, random_seed=req.random_seed,
                           seed_joints=seed,
                           cancel=cancel, priority=req.priority,
                           clearance=keepout if req.clearance else None)


def _solve(st: Api, req: SolveRequest, cancel: ik.Cancel) -> Response:
    result = ik.solve(st.robot, req.target(), req.method, options_of(req, cancel, st.keepout))
    return _json(SOLVE_RESPONSE, _answer(st, result))


def _json(model: TypeAdapter, answer: dict) -> Response:
    """The answer checked against its response model and written as JSON by pydantic's compiled
    serialiser, on the solver's thread: FastAPI would check it again on the event loop and
    write it with the json module (the routes keep response_model for the schema)."""
    return Response(model.dump_json(model.validate_python(answer)), media_type="application/json")


def _answer(st: Api, result: ik.IKResult) -> dict:
    st.metrics.solve_seconds.labels(method=result.method, source="rest").observe(
        result.solve_time_ms / 1000)
    # ik.solve promises finite joints; checked again here because JSON cannot carry NaN or inf
    # (in plain floats: numpy's isfinite and all cost ~9 us an answer, these ~1).
    if not (all(map(math.isfinite, result.joints.tolist()))
            and all(map(math.isfinite, result.pose.ravel().tolist()))
            and math.isfinite(result.position_error) and math.isfinite(result.orientation_error)):
        raise ik.SolveError("the solver found no finite answer for this target")
    return result.as_dict()


def _solve_batch(st: Api, batch: BatchRequest, cancel: ik.Cancel) -> Response:
    """Every core solves (ik.solve_many), BATCH_CHUNK targets at a time so that a cancel stops
    the batch between chunks; a chained batch runs in order, each chunk seeded by the last."""
    start = time.perf_counter()
    targets, methods, options = [], [], []
    for i, req in enumerate(batch.targets):
        try:
            targets.append(req.target())
            options.append(options_of(req, cancel, st.keepout))
            if req.seed_joints is not None:
                st.robot.check_joints(req.seed_joints, "seed_joints")
        except DpsoError as exc:
            raise DpsoError(f"targets[{i}]: {exc}") from exc
        methods.append(req.method)
    results: list[dict] = []
    last: ik.IKResult | None = None
    for lo in range(0, len(targets), BATCH_CHUNK):
        if cancel.is_set():
            break
        hi = min(lo + BATCH_CHUNK, len(targets))
        chunk_options = options[lo:hi]
        if batch.chain and last is not None:
            chunk_options[0] = replace(chunk_options[0], seed_joints=last.joints)
        chunk = ik.solve_many(st.robot, targets[lo:hi], methods[lo:hi], chunk_options,
                              chain=batch.chain)
        if cancel.is_set():  # answers after the first unreached one may be cut short: a prefix
            chunk = list(itertools.takewhile(lambda r: r.reached, chunk))
        results += [_answer(st, r) for r in chunk]
        last = chunk[-1] if chunk else last
    answer = {"results": results, "reached": sum(r["reached"] for r in results),
              "solve_time_ms": 1000 * (time.perf_counter() - start), "complete": not cancel.is_set()}
    if cancel.is_set():
        answer["detail"] = (f"stopped with {len(results)} of {len(batch.targets)} targets "
                            f"answered: {cancel.reason}")
    return _json(BATCH_RESPONSE, answer)


async def _in_pool(request: Request, fn: Callable[..., Response], *args: object,
                   batch: bool = False, time_cap: float | None = None) -> Response:
    """Run fn(station, *args, cancel) in the pool and wait for it, cancelling it when the client
    disconnects, when time_cap seconds have passed, or when the server shuts down.

    A batch stopped by its time cap answers what it has (`complete: false`); a single solve
    stopped early (its answer may be cut short) and any request still open at shutdown answer
    503 with Retry-After.
    """
    st = api(request)
    cancel = ik.Cancel()
    try:
        future = st.pool.submit(fn, st, *args, cancel, cancel=cancel, batch=batch)
    except PoolFull:
        st.metrics.rejected.inc()
        raise _unavailable("solver queue full, retry shortly") from None
    cap_at = None if time_cap is None else time.monotonic() + time_cap
    try:
        # After a cancel, keep waiting: the job stops within a solver round, and its thread is
        # only free (and counted free) once it has.
        while not future.done():
            await asyncio.wait([future], timeout=POLL_INTERVAL)
            if future.done():
                break
            if await request.is_disconnected():
                cancel.set("the client disconnected")
            elif cap_at is not None and time.monotonic() >= cap_at:
                cancel.set(f"the batch time cap of {time_cap:g} s was reached")
    except asyncio.CancelledError:
        # uvicorn cancels the requests still open when its graceful-shutdown timeout ends, and
        # exits right after: answer 503 at once (the job stops by itself within a solver
        # round), rather than leave uvicorn to send a bare 500.
        cancel.set(SHUTDOWN)
        raise _unavailable(f"{SHUTDOWN}, retry shortly") from None
    if future.cancelled() or (cancel.is_set() and not batch):
        raise _unavailable(f"{cancel.reason or SHUTDOWN}, retry shortly")
    return future.result()


def _unavailable(detail: str) -> HTTPException:
    return HTTPException(503, detail, headers={"Retry-After": "1"})


@router.post("/solve", response_model=SolveResponse, responses=ERRORS, tags=["ik"],
             summary="Solve IK for one target")
async def solve(req: SolveRequest, request: Request) -> Response:
    """Unreachable targets answer 200 with `reached: false` and the best joints found."""
    return await _in_pool(request, _solve, req)


@router.post("/solve/batch", response_model=BatchResponse, responses=ERRORS, tags=["ik"],
             summary=f"Solve up to {MAX_BATCH} targets, optionally as a chained trajectory",
             description=(
                 "With `chain: true` each target is warm-started from the previous answer, so the "
                 "joints of a trajectory stay continuous (no jumps between IK branches).\n\n"
                 f"A batch may take {BATCH_TIME_CAP:g} s in all, its wait for a thread included: "
                 "then it answers 200 with the results so far, `complete: false` and a `detail` "
                 "saying why. Batches run on threads of their own, so `/solve` keeps answering "
                 "while they run."))
async def solve_batch(batch: BatchRequest, request: Request) -> Response:
    return await _in_pool(request, _solve_batch, batch, batch=True, time_cap=BATCH_TIME_CAP)


@router.post("/fk", response_model=FKResponse, tags=["kinematics"], responses=ERRORS,
             summary="Forward kinematics")
async def fk(req: FKRequest, request: Request) -> dict:
    """The pose, each link's capsule in world coordinates, and (with a cell) the closest pair."""
    st = api(request)
    robot = st.robot
    q = robot.check_joints(req.joints, "joints", within_limits=False)
    inside = bool(((q >= robot.lower) & (q <= robot.upper)).all())
    ends = st.shapes.capsule_ends(q)
    capsules = [{"link": c.link, "radius": c.radius, "a": a.tolist(), "b": b.tolist()}
                for c, (a, b) in zip(st.shapes.capsules, ends, strict=True)]
    clearance = None
    if st.clearance is not None:
        pair = st.clearance.closest(q)
        clearance = {"distance": pair.distance, "link": pair.link, "other": pair.other}
    return {"joints": q.tolist(), "pose": pose_dict(robot.fk(q)), "within_limits": inside,
            "capsules": capsules, "clearance": clearance}


@router.get("/cell", response_model=CellResponse, tags=["kinematics"],
            summary="The cell's obstacles, the link capsules and the pairs checked")
async def cell(request: Request) -> dict:
    """Without a cell: `cell` null, no obstacles, no pairs (nothing is checked)."""
    st = api(request)
    t = st.settings.teleop
    loaded = st.clearance
    return {"cell": None if loaded is None else loaded.cell.name,
            "obstacles": [] if loaded is None else [o.as_dict() for o in loaded.cell.obstacles],
            "links": [{"link": c.link, "radius": c.radius} for c in st.shapes.capsules],
            "slow_distance": t.slow_distance, "stop_distance": t.stop_distance,
            "pairs": [] if loaded is None else loaded.pairs()}


@router.get("/robot", tags=["kinematics"], summary="The robot model and its conventions",
            response_model=RobotResponse)
async def robot(request: Request) -> dict:
    st = api(request)
    return {**st.robot.as_dict(), "dof": st.robot.dof,
            # per joint from full speed (s; m or rad): what cell guarding is sized from
            "stopping": [f.as_dict() for f in stopping_figures(st.robot)],
            "workspace": st.workspace.as_dict(),
            "conventions": {
                "dh": "standard (distal): T_i = Rz(theta) Tz(d) Tx(a) Rx(alpha)",
                "joint_variable": "adds sign*q to d (prismatic) or theta (revolute); "
                                  "flip: true means sign = -1 (the mast extends downward)",
                "rpy": "intrinsic X-Y-Z: R = Rx(roll) Ry(pitch) Rz(yaw)",
                "quaternion": "[w, x, y, z]",
                "units": "metres and radians",
                "orientation_error": "geodesic angle of R_target^T R_actual (rad)",
                "position_error": "Euclidean distance (m)"},
            "methods": sorted(ik.METHODS), "priorities": list(ik.PRIORITIES),
            "max_batch": MAX_BATCH,
            "pad_mapping": st.settings.teleop_config().mapping.as_dict()}


@router.get("/robot.urdf", tags=["kinematics"], summary="The robot as URDF",
            response_class=Response,
            # text/xml (RFC 7303: the same as application/xml, for text a person may read):
            # client generators read text/* as a string, and have no reader for application/xml
            responses={200: {"content": {"text/xml": {"schema": {"type": "string"}}}}})
async def robot_urdf(request: Request) -> Response:
    """Generated from the DH model this process runs (app/urdf.py): the API's joint order, the
    model's limits and velocities; its FK equals /fk's."""
    return Response(urdf.robot_urdf(api(request).robot), media_type="text/xml")


@router.get("/settings", tags=["ops"], summary="The effective settings, tokens masked",
            response_model=SettingsResponse)
async def settings(request: Request) -> dict:
    """Defaults, the TOML file, DPSO_ variables and flags, merged as this process runs them."""
    return api(request).settings.public()


@router.get("/healthz", tags=["ops"], response_model=HealthResponse,
            response_model_exclude_unset=True)  # a replica has no teleop side to show
async def healthz(request: Request) -> dict:
    """Liveness; a station adds its teleop side, an api-only replica has none."""
    st = api(request)
    body = {"status": "ok", "role": "api" if st.settings.api_only else "station",
            "uptime_s": round(time.monotonic() - st.started, 3), "solver_queue": st.pool.pending}
    station = getattr(request.app.state, "station", None)
    if station is not None:
        body |= {"viser_port": station.viser_port, "operator": station.session.operator,
                 "clients": len(station.hub.clients)}
    return body


@router.get("/metrics", tags=["ops"], response_class=PlainTextResponse, responses={
    200: {"content": {"text/plain": {"schema": {"type": "string"}}}}})
async def metrics(request: Request) -> PlainTextResponse:
    return PlainTextResponse(api(request).metrics.render(), media_type=CONTENT_TYPE_LATEST)
