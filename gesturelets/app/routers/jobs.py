"""Jobs: list, get, cancel; /ws/jobs pushes every job change."""
from __future__ import annotations

import asyncio

from fastapi import APIRouter, HTTPException, Query, WebSocket, WebSocketDisconnect

from gesturelets.app.deps import Auth, JobHubDep, JobsDep, StorageDep
from gesturelets.app.schemas import Job
from gesturelets.app.storage import FINISHED_JOB_STATES
from gesturelets.app.routers.common import PROTECTED, errors
from gesturelets.app.security import authorize_websocket

router = APIRouter(tags=["jobs"])


@router.get("/api/jobs", response_model=list[Job], **PROTECTED, summary="List jobs (newest first)")
def list_jobs(storage: StorageDep, state: str | None = Query(None, pattern="^(queued|running|succeeded|failed|cancelled)$"),
              kind: str | None = Query(None, pattern="^(extract|train|evaluate)$"),
              limit: int = Query(200, ge=1, le=5000)) -> list[Job]:
    return [Job.of(r) for r in storage.list_jobs(state, kind, limit)]


@router.get("/api/jobs/{job_id}", response_model=Job, dependencies=[Auth], responses=errors(401, 404, 429))
def get_job(job_id: str, storage: StorageDep) -> Job:
    return Job.of(storage.get_job(job_id))


@router.post("/api/jobs/{job_id}/cancel", status_code=202, response_model=Job, dependencies=[Auth],
             responses=errors(401, 404, 409, 429), summary="Cancel a queued or running job")
def cancel_job(job_id: str, storage: StorageDep, jobs: JobsDep) -> Job:
    job = storage.get_job(job_id)
    if job.state in FINISHED_JOB_STATES:
        raise HTTPException(409, f"job {job_id} has already {job.state}; nothing to cancel")
    return Job.of(jobs.cancel(job_id))


@router.websocket("/ws/jobs")
async def ws_jobs(websocket: WebSocket, hub: JobHubDep, storage: StorageDep) -> None:
    """Sends ``{"type": "jobs", "jobs": [Job...]}`` (the queued and running ones) on connect, then
    ``{"type": "job", "job": Job}`` on every change. Needs the token when the server has one (a bearer
    header, or a first message ``{"type": "auth", "token": TOKEN}``); what the client sends after it is
    ignored."""
    if not await authorize_websocket(websocket):
        return
    q = hub.subscribe()
    try:
        active = storage.list_jobs("running") + storage.list_jobs("queued")
        await websocket.send_json({"type": "jobs", "jobs": [Job.of(r).model_dump(mode="json") for r in active]})

        async def pump() -> None:
            while True:
                row = await q.get()
                await websocket.send_json({"type": "job", "job": Job.of(row).model_dump(mode="json")})

        async def drain() -> None:
            while True:  # ignore anything the client sends (text or binary); notice when it goes away
                if (await websocket.receive())["type"] == "websocket.disconnect":
                    return

        tasks = [asyncio.create_task(pump()), asyncio.create_task(drain())]
        done, pending = await asyncio.wait(tasks, return_when=asyncio.FIRST_COMPLETED)
        for t in pending:
            t.cancel()
        for t in done:
            if t.exception() and not isinstance(t.exception(), (WebSocketDisconnect, RuntimeError)):
                raise t.exception()
    except WebSocketDisconnect:
        pass
    finally:
        hub.unsubscribe(q)
