"""Server-side sources (``/api/sources``) and their viewers (``/ws/sources/{id}``).

The server reads a webcam, an RTSP/HTTP stream or a video file itself (on the robot, the Jetson owns
the camera), runs pose + tracking + gesture detection on it, and broadcasts the same ``result``
messages as ``/ws/stream`` to every viewer. A camera that fails is reopened with exponential
backoff; ``GET`` shows its state (connecting / running / retrying / stopped / failed), last error
and fps. Sources live in memory: they are not restored after a restart.
"""
from __future__ import annotations

from fastapi import APIRouter, HTTPException, Response, WebSocket, status

from gesturelets.app.deps import Auth, StreamServiceDep
from gesturelets.app.streaming.protocol import CLOSE_NOT_FOUND
from gesturelets.app.streaming.sources import SourceCreate, SourceInfo, TooManySources
from gesturelets.app.routers.common import PROTECTED, errors
from gesturelets.app.security import authorize_websocket

router = APIRouter(tags=["sources"])


def _not_found(source_id: str) -> HTTPException:
    return HTTPException(status.HTTP_404_NOT_FOUND, detail=f"no source {source_id!r}: see GET /api/sources")


def _runner(service, source_id: str):
    """The running source ``source_id``; 404 when there is none."""
    runner = service.sources.get(source_id)
    if runner is None:
        raise _not_found(source_id)
    return runner


@router.post("/api/sources", status_code=status.HTTP_201_CREATED, response_model=SourceInfo,
             dependencies=[Auth], responses=errors(400, 401, 403, 409, 422, 429))
async def create_source(body: SourceCreate, service: StreamServiceDep) -> SourceInfo:
    """Start reading a webcam (``uri`` = index), an RTSP/HTTP URL or a video file on the server."""
    try:
        runner = await service.sources.create(body)
    except (ValueError, LookupError) as e:
        raise HTTPException(status.HTTP_400_BAD_REQUEST, detail=str(e)) from None
    except TooManySources as e:
        raise HTTPException(status.HTTP_409_CONFLICT, detail=str(e)) from None
    return runner.info()


@router.get("/api/sources", response_model=list[SourceInfo], **PROTECTED)
async def list_sources(service: StreamServiceDep) -> list[SourceInfo]:
    return [r.info() for r in service.sources.sources.values()]


@router.get("/api/sources/{source_id}", response_model=SourceInfo, dependencies=[Auth],
            responses=errors(401, 404, 429))
async def get_source(source_id: str, service: StreamServiceDep) -> SourceInfo:
    runner = _runner(service, source_id)
    return runner.info()


@router.post("/api/sources/{source_id}/stop", response_model=SourceInfo, dependencies=[Auth],
             responses=errors(401, 404), summary="Stop reading and processing the source (its viewers stay "
                                                 "connected, told by a state message); start resumes it")
async def stop_source(source_id: str, service: StreamServiceDep) -> SourceInfo:
    runner = _runner(service, source_id)
    await runner.halt()
    return runner.info()


@router.post("/api/sources/{source_id}/start", response_model=SourceInfo, dependencies=[Auth],
             responses=errors(401, 404), summary="Start a stopped source again (a file from its first frame)")
async def start_source(source_id: str, service: StreamServiceDep) -> SourceInfo:
    runner = _runner(service, source_id)
    await runner.resume()
    return runner.info()


@router.delete("/api/sources/{source_id}", status_code=status.HTTP_204_NO_CONTENT,
               dependencies=[Auth], responses=errors(401, 404, 429))
async def delete_source(source_id: str, service: StreamServiceDep) -> Response:
    """Stop the source and close its viewers (close code 1001)."""
    if not await service.sources.delete(source_id):
        raise _not_found(source_id)
    return Response(status_code=status.HTTP_204_NO_CONTENT)


@router.websocket("/ws/sources/{source_id}")
async def ws_source(websocket: WebSocket, source_id: str, service: StreamServiceDep) -> None:
    """A viewer: a ``ready`` message, then every ``result`` of the source (newest wins for a slow viewer;
    events are never lost). ``?preview=1``: each result is preceded by a ``frame`` message with the
    processed frame as a base64 JPEG. Unknown id: close 4404."""
    if not await authorize_websocket(websocket):
        return
    runner = service.sources.get(source_id)
    if runner is None:
        await websocket.close(code=CLOSE_NOT_FOUND, reason=f"no source {source_id!r}")
        return
    preview = websocket.query_params.get("preview", "").lower() in ("1", "true", "yes")
    await runner.serve_viewer(websocket, preview=preview)
