"""``/ws/stream``: the tablet's live stream (frames in, people + track ids + gesture events out).

The protocol is in ``openapi/websocket.md``; the session logic in :mod:`gesturelets.app.streaming.session`.
"""
from __future__ import annotations

from fastapi import APIRouter, WebSocket

from gesturelets.app.deps import StreamServiceDep
from gesturelets.app.security import authorize_websocket
from gesturelets.app.streaming.session import StreamSession

router = APIRouter(tags=["streaming"])


@router.websocket("/ws/stream")
async def ws_stream(websocket: WebSocket, service: StreamServiceDep) -> None:
    """Frames (binary JPEG/PNG, optionally after a ``frame`` header) or ``skeletons`` messages in;
    one ``result`` per processed frame out. A wrong or missing token (bearer header, or a first message
    ``{"type": "auth", "token": TOKEN}``) closes with 4401."""
    if not await authorize_websocket(websocket):
        return
    await StreamSession(service, websocket).run()
