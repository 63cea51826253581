"""The audit trail over HTTP: `GET /recordings` lists the recorded operator sessions,
`GET /recordings/{id}` downloads one MCAP file (app.recording). Who may read them is who may
watch: anyone, unless the station wants an observer token, then `Authorization: Bearer <the
observer or the operator token>`."""

from __future__ import annotations

import secrets

from fastapi import APIRouter, HTTPException, Request
from fastapi.responses import FileResponse

from app import recording
from app.server.station import Station
from app.wire.ops import RecordingOut, errors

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
