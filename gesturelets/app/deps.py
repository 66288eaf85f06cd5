"""FastAPI dependencies: settings, storage, jobs, the active model, the streaming service, and
bearer-token auth. Routers take them as annotated parameters (``storage: StorageDep``); every router
but health's carries ``dependencies=[Auth]`` (reads need the token too)."""
from __future__ import annotations

from typing import Annotated

from fastapi import Depends, HTTPException, Request
from fastapi.security import HTTPAuthorizationCredentials, HTTPBearer
from starlette.requests import HTTPConnection

from gesturelets.app.active_model import ActiveModel
from gesturelets.app.jobs import JobHub, JobManager
from gesturelets.app.security import AUTHORISED, TokenGate
from gesturelets.app.settings import Settings
from gesturelets.app.storage import Storage
from gesturelets.app.streaming.service import StreamService, get_stream_service

bearer = HTTPBearer(auto_error=False, description="GESTURE_API_TOKEN; required on every /api/ endpoint when "
                                                  "the server has a token")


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


def require_token(request: Request, creds: HTTPAuthorizationCredentials | None = Depends(bearer)) -> None:
    """The token itself is checked by the :class:`~gesturelets.app.security.Guard` middleware, before the
    body is read; this dependency puts the bearer scheme into the OpenAPI document and refuses a request
    that did not pass the Guard (an app assembled without it)."""
    if request.scope.get(AUTHORISED) is None:
        raise HTTPException(401, "this request was not authorised: the service's Guard middleware is missing",
                            headers={"WWW-Authenticate": "Bearer"})


def get_token_gate(conn: HTTPConnection) -> TokenGate:
    return conn.app.state.token_gate


TokenGateDep = Annotated[TokenGate, Depends(get_token_gate)]
Auth = Depends(require_token)
