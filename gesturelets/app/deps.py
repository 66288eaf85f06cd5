"""FastAPI dependencies: settings, storage, jobs, the active model, the streaming service, and
bearer-token auth. Routers take them as annotated parameters (``storage: StorageDep``) and guard
mutating endpoints with ``dependencies=[Auth]``."""
from __future__ import annotations

import secrets
from typing import Annotated

from fastapi import Depends, HTTPException, Request, WebSocket
from fastapi.security import HTTPAuthorizationCredentials, HTTPBearer
from starlette.requests import HTTPConnection

from gesturelets.app.active_model import ActiveModel
from gesturelets.app.jobs import JobHub, JobManager
from gesturelets.app.settings import Settings, is_loopback
from gesturelets.app.storage import Storage
from gesturelets.app.streaming.service import StreamService, get_stream_service

bearer = HTTPBearer(auto_error=False, description="GESTURE_API_TOKEN; required on every mutating endpoint "
                                                  "when the server has a token")


def get_settings(conn: HTTPConnection) -> Settings:
    return conn.app.state.settings


def get_storage(conn: HTTPConnection) -> Storage:
    storage = getattr(conn.app.state, "storage", None)
    if storage is None:
        raise HTTPException(503, "the service is starting up; try again in a moment")
    return storage


def get_jobs(conn: HTTPConnection) -> JobManager:
    jobs = getattr(conn.app.state, "jobs", None)
    if jobs is None:
        raise HTTPException(503, "the service is starting up; try again in a moment")
    return jobs


def get_job_hub(conn: HTTPConnection) -> JobHub:
    return conn.app.state.job_hub


def get_active_model(conn: HTTPConnection) -> ActiveModel:
    return conn.app.state.active_model


def get_streaming(conn: HTTPConnection) -> StreamService:
    return get_stream_service(conn.app)


SettingsDep = Annotated[Settings, Depends(get_settings)]
StorageDep = Annotated[Storage, Depends(get_storage)]
JobsDep = Annotated[JobManager, Depends(get_jobs)]
JobHubDep = Annotated[JobHub, Depends(get_job_hub)]
ActiveModelDep = Annotated[ActiveModel, Depends(get_active_model)]
StreamServiceDep = Annotated[StreamService, Depends(get_streaming)]


def token_matches(settings: Settings, presented: str | None) -> bool:
    if settings.api_token is None:
        return True
    return presented is not None and secrets.compare_digest(presented.encode(), settings.api_token.encode())


def _reached_off_loopback(scope: dict) -> bool:
    """True when the request came in on a non-loopback address (e.g. the app was started by some other
    launcher on 0.0.0.0 without a token): then the token-less mode must not apply."""
    server = scope.get("server")
    return bool(server) and not is_loopback(str(server[0]))


def require_token(request: Request, creds: HTTPAuthorizationCredentials | None = Depends(bearer)) -> None:
    settings: Settings = request.app.state.settings
    if settings.api_token is None:
        if _reached_off_loopback(request.scope):
            raise HTTPException(403, "this server has no GESTURE_API_TOKEN, so it only accepts changes on a "
                                     "loopback address; set GESTURE_API_TOKEN and restart it")
        return
    if creds is None:
        raise HTTPException(401, "missing bearer token: send the header 'Authorization: Bearer <token>' with the "
                                 "server's GESTURE_API_TOKEN", headers={"WWW-Authenticate": "Bearer"})
    if not token_matches(settings, creds.credentials):
        raise HTTPException(401, "wrong bearer token: use the server's GESTURE_API_TOKEN",
                            headers={"WWW-Authenticate": "Bearer"})


def websocket_authorised(websocket: WebSocket) -> bool:
    """WebSockets carry the token as ``?token=`` (browsers cannot set headers) or a bearer header."""
    settings: Settings = websocket.app.state.settings
    if settings.api_token is None:
        return not _reached_off_loopback(websocket.scope)
    token = websocket.query_params.get("token")
    if token is None:
        auth = websocket.headers.get("authorization", "")
        if auth.lower().startswith("bearer "):
            token = auth[7:].strip()
    return token_matches(settings, token)


Auth = Depends(require_token)
