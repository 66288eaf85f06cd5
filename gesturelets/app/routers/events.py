"""The gesture event log: detections of live streams and server-side sources."""
from __future__ import annotations

from datetime import datetime

from fastapi import APIRouter, Query

from gesturelets.app.deps import StorageDep
from gesturelets.app.routers.common import PROTECTED
from gesturelets.app.schemas import Event

router = APIRouter(prefix="/api/events", tags=["events"], **PROTECTED)


@router.get("", response_model=list[Event], summary="Gesture events, newest first")
def list_events(storage: StorageDep,
                since: datetime | None = Query(None, description="only events at or after this time (ISO 8601 or "
                                                                 "unix seconds)"),
                until: datetime | None = Query(None, description="only events before this time"),
                track: int | None = Query(None, ge=0, le=2 ** 31),
                label: str | None = Query(None, max_length=100),
                source: str | None = Query(None, max_length=200),
                after_id: int | None = Query(None, ge=0, le=2 ** 62, description="only events with a larger id "
                                                                                 "(for polling)"),
                limit: int = Query(100, ge=1, le=10000)) -> list[Event]:
    rows = storage.list_events(since=since.timestamp() if since else None, until=until.timestamp() if until else None,
                               track=track, label=label, source=source, after_id=after_id, limit=limit)
    return [Event.of(r) for r in rows]
