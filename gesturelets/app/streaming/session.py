"""``/ws/stream``: one :class:`StreamSession` per tablet connection, and the socket's :class:`Sender`
(the token check every WebSocket starts with is :func:`gesturelets.app.security.authorize_websocket`)."""
from __future__ import annotations

import asyncio
import itertools
import json
import logging
import time
from typing import TYPE_CHECKING, Any, Callable

from pydantic import ValidationError

from gesturelets.app import metrics
from gesturelets.app.storage import dump_json
from gesturelets.app.streaming.frames import FrameDecodeError, header_problem
from gesturelets.app.streaming.processor import FrameProcessor, WorkItem
from gesturelets.app.streaming.protocol import FrameHeader, HelloMessage, SkeletonsMessage, validation_message
from gesturelets.app.streaming.slot import LatestSlot

if TYPE_CHECKING:
    from starlette.websockets import WebSocket

    from gesturelets.app.streaming.service import StreamService

log = logging.getLogger("gesturelets.app.streaming")


class Sender:
    """Serialises sends on one socket (results and replies come from two tasks)."""

    def __init__(self, websocket: WebSocket) -> None:
        self.ws = websocket
        self._lock = asyncio.Lock()

    async def send(self, msg: dict) -> None:
        text = dump_json(msg)
        async with self._lock:
            await self.ws.send_text(text)


class StreamSession:
    """One tablet connection: a receive task (fills the slot) and a process task (drains it)."""

    _ids = itertools.count(1)

    def __init__(self, service: StreamService, websocket: WebSocket) -> None:
        self.service = service
        self.ws = websocket
        self.id = f"stream-{next(self._ids)}"
        self.sender = Sender(websocket)
        self.slot = LatestSlot(on_drop=lambda: metrics.FRAMES_DROPPED.labels(kind="stream").inc())
        self.processor: FrameProcessor | None = None
        self.received = 0
        self.processed = 0
        self._header: FrameHeader | None = None
        self._task: asyncio.Task | None = None
        self._stopped = False

    def stop(self) -> None:
        self._stopped = True
        self.slot.close()
        if self._task is not None:
            self._task.cancel()

    async def run(self) -> None:
        """Serve the connection until the client goes away (normally or abruptly)."""
        metrics.ACTIVE_STREAMS.labels(kind="stream").inc()
        self.service.sessions.add(self)
        proc = asyncio.create_task(self._process_loop(), name=f"{self.id}-process")
        self._task = asyncio.current_task()
        try:
            await self._receive_loop()
        except asyncio.CancelledError:
            pass
        except Exception as e:  # noqa: BLE001 - a vanished client shows up as various errors
            log.debug("%s: receive loop ended: %r", self.id, e)
        finally:
            self.slot.close()
            proc.cancel()
            await asyncio.gather(proc, return_exceptions=True)
            self.service.sessions.discard(self)
            metrics.ACTIVE_STREAMS.labels(kind="stream").dec()
            self.processor = None

    async def _run_blocking(self, fn: Callable, *args: Any) -> Any:
        return await asyncio.get_running_loop().run_in_executor(self.service.pool, fn, *args)

    async def _error(self, message: str, **extra: Any) -> None:
        await self.sender.send({"type": "error", "message": message, **extra})

    async def _configure(self, hello: HelloMessage, reason: str) -> bool:
        base = self.processor.config if self.processor is not None else None
        try:
            config, ignored = await self._run_blocking(self.service.resolve_config, hello, base)
            info = await self._run_blocking(self.service.describe, config)
        except (ValueError, LookupError) as e:
            await self._error(str(e), request=hello.type)
            return False
        if self.processor is None:
            self.processor = FrameProcessor(self.service, config, origin=self.id)
        else:
            self.processor.request_config(config)
        msg = {"type": "ready", "stream": self.id, "reason": reason, **info}
        if ignored:
            msg["ignored_fields"] = ignored
        await self.sender.send(msg)
        return True

    async def _receive_loop(self) -> None:
        ws = self.ws
        while not self._stopped:
            message = await ws.receive()
            if message["type"] == "websocket.disconnect":
                return
            data = message.get("bytes")
            if data is not None:
                await self._on_binary(data)
                continue
            text = message.get("text")
            if text is not None:
                await self._on_text(text)

    async def _ensure_configured(self) -> bool:
        if self.processor is None:
            return await self._configure(HelloMessage(), reason="default")
        return True

    async def _on_binary(self, data: bytes) -> None:
        header, self._header = self._header, None
        index = self.received
        self.received += 1
        frame_id = header.frame_id if header and header.frame_id is not None else index
        problem = header_problem(data)
        if problem is not None:  # now, not when processed: a newer frame may replace it in the slot
            await self._error(problem, frame_id=frame_id)
            return
        if not await self._ensure_configured():
            return
        self.slot.put(WorkItem("image", frame_id, header.timestamp if header else None, time.perf_counter(), data))

    async def _on_text(self, text: str) -> None:
        try:
            obj = json.loads(text)
        except (ValueError, RecursionError):
            await self._error("a text message must be JSON (and not nested deeply): {\"type\": \"hello\" | "
                              "\"config\" | \"frame\" | \"skeletons\" | \"ping\", ...}")
            return
        kind = obj.get("type") if isinstance(obj, dict) else None
        try:
            if kind == "auth":
                pass  # the token message of a client that sends it whether or not the server needs it
            elif kind in ("hello", "config"):
                hello = HelloMessage.model_validate(obj)
                await self._configure(hello, reason=kind)
            elif kind == "frame":
                self._header = FrameHeader.model_validate(obj)
            elif kind == "skeletons":
                people, most = obj.get("people"), self.service.settings.max_people_per_frame
                if isinstance(people, list) and len(people) > most:
                    await self._error(f"a skeletons message with {len(people)} people; at most {most} a frame "
                                      f"(GESTURE_MAX_PEOPLE_PER_FRAME)", frame_id=obj.get("frame_id"))
                    return
                msg = SkeletonsMessage.model_validate(obj)
                index = self.received
                self.received += 1
                if await self._ensure_configured():
                    self.slot.put(WorkItem("skeletons", msg.frame_id if msg.frame_id is not None else index,
                                           msg.timestamp, time.perf_counter(), msg))
            elif kind == "ping":
                await self.sender.send({"type": "pong", "timestamp": obj.get("timestamp"),
                                        "server_time": time.time()})
            else:
                await self._error(f"unknown message type {kind!r}: expected hello, config, frame, skeletons "
                                  f"or ping")
        except ValidationError as e:
            await self._error(validation_message(e, str(kind)), frame_id=obj.get("frame_id"))

    async def _process_loop(self) -> None:
        loop = asyncio.get_running_loop()
        lane = self.service.scheduler.lane(self.slot)
        while True:
            if not await self.slot.wait():
                return
            processor = self.processor  # made before the first frame was put in the slot
            done = await lane.next(processor.process)
            if done is None:
                return
            item = done.item
            try:
                result, changed = done.result()
            except FrameDecodeError as e:
                await self._error(str(e), frame_id=item.frame_id)
                continue
            except ValueError as e:  # a malformed skeletons frame (joint count, ...)
                await self._error(f"frame {item.frame_id!r}: {e}", frame_id=item.frame_id)
                continue
            except asyncio.CancelledError:
                raise
            except Exception as e:  # noqa: BLE001 - a bug must not silently stall the stream
                log.exception("%s: processing frame %r failed", self.id, item.frame_id)
                await self._error(f"internal error processing frame {item.frame_id!r} ({type(e).__name__}: {e}); "
                                  f"the stream goes on", frame_id=item.frame_id)
                continue
            if changed and self.processed > 0:
                info = await loop.run_in_executor(self.service.pool, self.service.describe, processor.config)
                await self.sender.send({"type": "ready", "stream": self.id, "reason": "model_changed", **info})
            while processor.warnings:
                await self._error(processor.warnings.pop(0), warning=True)
            self.processed += 1
            result["dropped"] = self.slot.dropped
            await self.sender.send(result)
            metrics.FRAMES_PROCESSED.labels(kind="stream").inc()
            metrics.FRAME_LATENCY.labels(kind="stream").observe(time.perf_counter() - item.received)
            if result["events"]:
                self.service.submit_events(result["events"], f"ws:{self.id}", result.get("model"))
