"""The audit trail over HTTP: `GET /recordings` lists the recorded operator sessions,
`GET /recordings/{id}` downloads one MCAP file (app.recording), `GET /recordings/layout.json`
is a Foxglove layout for them. Who may read them is who may watch: anyone, unless the station
wants an observer token, then `Authorization: Bearer <the observer or the operator token>`."""

from __future__ import annotations

import secrets

from fastapi import APIRouter, HTTPException, Request
from fastapi.responses import FileResponse

from app import recording
from app.server.station import Station
from app.wire.ops import FoxgloveLayoutOut, RecordingOut, errors

router = APIRouter(tags=["recordings"], responses=errors(401))


def _recordings_dir(request: Request):
    st: Station = request.app.state.station
    access = st.access
    if access.observer_token is not None:
        given = request.headers.get("authorization", "").removeprefix("Bearer ").strip()
        if not any(secrets.compare_digest(given.encode(), t.encode())
                   for t in (access.operator_token, access.observer_token)):
            raise HTTPException(401, "recordings need the observer or operator token "
                                     "(Authorization: Bearer ...)",
                                headers={"WWW-Authenticate": "Bearer"})
    return request.app.state.api.settings.recordings_dir


@router.get("/recordings", summary="The recorded operator sessions, newest first",
            response_model=list[RecordingOut])
async def list_recordings(request: Request) -> list[dict]:
    """Each: id, start, end, operator (client id), address, estops (latches), size (bytes),
    complete (false: still recording, or cut short by a crash), end_reason, dropped."""
    return recording.recordings(_recordings_dir(request))


@router.get("/recordings/layout.json", summary="A Foxglove layout for the recordings",
            response_model=FoxgloveLayoutOut)
async def foxglove_layout(request: Request) -> dict:
    """Import it in Foxglove (Layouts, Import from file), then open a recording: the arm, the
    target and the cell in 3D, the errors, joint velocities and status over time, the raw
    states. For this station's robot and cell. Declared before `/recordings/{id}`; no
    recording is shadowed, as every id begins with its start time."""
    # imported here: foxglove's layout classes cost every station 0.1 s at start-up otherwise
    from app.foxglove_layout import layout

    _recordings_dir(request)  # who may read the recordings may read their layout
    api = request.app.state.api
    return layout(api.robot, None if api.clearance is None else api.clearance.cell)


@router.get("/recordings/{recording_id}", summary="Download one recording (MCAP)",
            response_class=FileResponse, responses={
                200: {"content": {"application/octet-stream": {
                    "schema": {"type": "string", "format": "binary"}}}},
                **errors(404, 422)})
async def download(recording_id: str, request: Request) -> FileResponse:
    path = recording.recording_path(_recordings_dir(request), recording_id)
    if path is None:
        raise HTTPException(404, f"no recording {recording_id[:120]!r}")
    return FileResponse(path, media_type="application/octet-stream",
                        filename=f"{recording_id}.mcap")
