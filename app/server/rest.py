"""REST routes (DESIGN.md's contract). Solves run in the worker pool, never on the event loop."""

from __future__ import annotations

import time

from fastapi import APIRouter, HTTPException, Request
from fastapi.responses import PlainTextResponse
from prometheus_client import CONTENT_TYPE_LATEST

from app import ik
from app.pose import pose_dict
from app.robot import RobotError
from app.server.pool import PoolFull
from app.server.schemas import MAX_BATCH, BatchRequest, BatchResponse, FKRequest, SolveRequest, SolveResponse
from app.server.station import Station

router = APIRouter()
ERRORS = {422: {"description": "Invalid input; `detail` names the field"},
          503: {"description": "Solver queue full; retry after the Retry-After seconds"}}


def station(request: Request) -> Station:
    return request.app.state.station


def _solve(st: Station, req: SolveRequest, seed_joints: list[float] | None = None) -> dict:
    result = ik.solve(st.robot, req.target(), req.method, req.options(seed_joints))
    st.metrics.solve_seconds.labels(method=req.method, source="rest").observe(
        result.solve_time_ms / 1000)
    return result.as_dict()


def _solve_batch(st: Station, batch: BatchRequest) -> dict:
    start = time.perf_counter()
    results: list[dict] = []
    for i, req in enumerate(batch.targets):
        seed = results[-1]["joints"] if batch.chain and results else None
        try:
            results.append(_solve(st, req, seed))
        except ValueError as exc:
            raise ValueError(f"targets[{i}]: {exc}") from exc
    return {"results": results, "reached": sum(r["reached"] for r in results),
            "solve_time_ms": 1000 * (time.perf_counter() - start)}


async def _in_pool(st: Station, fn, *args):
    try:
        return await st.pool.run(fn, *args)
    except PoolFull:
        st.metrics.rejected.inc()
        raise HTTPException(503, "solver queue full, retry shortly",
                            headers={"Retry-After": "1"}) from None


@router.post("/solve", response_model=SolveResponse, responses=ERRORS, tags=["ik"],
             summary="Solve IK for one target")
async def solve(req: SolveRequest, request: Request) -> dict:
    """Unreachable targets answer 200 with `reached: false` and the best joints found."""
    st = station(request)
    return await _in_pool(st, _solve, st, req)


@router.post("/solve/batch", response_model=BatchResponse, responses=ERRORS, tags=["ik"],
             summary=f"Solve up to {MAX_BATCH} targets, optionally as a chained trajectory")
async def solve_batch(batch: BatchRequest, request: Request) -> dict:
    """With `chain: true` each target is warm-started from the previous answer, so the joints
    of a trajectory stay continuous (no jumps between IK branches)."""
    st = station(request)
    return await _in_pool(st, _solve_batch, st, batch)


@router.post("/fk", tags=["kinematics"], responses=ERRORS, summary="Forward kinematics")
async def fk(req: FKRequest, request: Request) -> dict:
    robot = station(request).robot
    try:
        q = robot.check_joints(req.joints, "joints", within_limits=False)
    except RobotError as exc:
        raise ValueError(str(exc)) from exc
    inside = bool(((q >= robot.lower) & (q <= robot.upper)).all())
    return {"joints": q.tolist(), "pose": pose_dict(robot.fk(q)), "within_limits": inside}


@router.get("/robot", tags=["kinematics"], summary="The robot model and its conventions")
async def robot(request: Request) -> dict:
    st = station(request)
    return {**st.robot.as_dict(), "dof": st.robot.dof,
            "workspace": st.session.workspace.as_dict(),
            "conventions": {
                "dh": "standard (distal): T_i = Rz(theta) Tz(d) Tx(a) Rx(alpha)",
                "joint_variable": "adds sign*q to d (prismatic) or theta (revolute); "
                                  "flip: true means sign = -1 (the mast extends downward)",
                "rpy": "intrinsic X-Y-Z: R = Rx(roll) Ry(pitch) Rz(yaw)",
                "quaternion": "[w, x, y, z]",
                "units": "metres and radians",
                "orientation_error": "geodesic angle of R_target^T R_actual (rad)",
                "position_error": "Euclidean distance (m)"},
            "methods": sorted(ik.METHODS), "max_batch": MAX_BATCH,
            "pad_mapping": st.session.config.mapping.as_dict()}


@router.get("/healthz", tags=["ops"])
async def healthz(request: Request) -> dict:
    st = station(request)
    return {"status": "ok", "uptime_s": round(time.monotonic() - st.started, 3),
            "viser_port": st.viser_port, "operator": st.session.operator,
            "clients": len(st.hub.clients), "solver_queue": st.pool.pending}


@router.get("/metrics", tags=["ops"], response_class=PlainTextResponse)
async def metrics(request: Request) -> PlainTextResponse:
    return PlainTextResponse(station(request).metrics.render(), media_type=CONTENT_TYPE_LATEST)
