"""Server-side sources (``/api/sources``): a webcam, an RTSP/HTTP stream or a video file the server
reads itself, each a :class:`SourceRunner` that processes its frames and broadcasts the results to
its :class:`Viewer` sockets; the :class:`SourceManager` holds them."""
from __future__ import annotations

import asyncio
import logging
import threading
import time
import uuid
from collections import deque
from typing import TYPE_CHECKING, Literal

from pydantic import BaseModel, ConfigDict, Field

from gesturelets.app import metrics
from gesturelets.app.streaming.processor import FrameProcessor, StreamConfig, WorkItem
from gesturelets.app.streaming.protocol import CLOSE_GOING_AWAY, HelloMessage
from gesturelets.app.streaming.session import Sender
from gesturelets.app.streaming.slot import LatestSlot
from gesturelets.inference.fisheye import FisheyeCalibration

if TYPE_CHECKING:
    from starlette.websockets import WebSocket

    from gesturelets.app.streaming.service import StreamService
    from gesturelets.inference.fisheye import Undistorter

log = logging.getLogger("gesturelets.app.streaming")

#: JPEG quality of the frames sent to viewers that ask for previews (``/ws/sources/{id}?preview=1``)
PREVIEW_JPEG_QUALITY = 70

#: server-side sources at once (each has a reader thread)
MAX_SOURCES = 16

#: server-side sources: reconnect backoff (seconds), doubled after every failed attempt
BACKOFF_INITIAL_S = 0.5
BACKOFF_MAX_S = 30.0


class SourceCreate(BaseModel):
    """``POST /api/sources``: a camera or a video the server reads itself."""

    model_config = ConfigDict(extra="forbid")

    kind: Literal["file", "webcam", "url"]
    uri: str = Field(min_length=1, description="file path on the server, webcam index ('0'), or rtsp:// / "
                                               "http(s):// URL")
    name: str | None = Field(default=None, max_length=200)
    fisheye: FisheyeCalibration | None = Field(
        default=None, description="fish-eye calibration (K 3x3, D k1..k4 at calibration size; balance): frames "
                                  "are undistorted before pose estimation")
    loop: bool = Field(default=False, description="files: start again at the end")
    pose_model: str | None = None
    gestures: list[str] | None = Field(default=None, description="gestures of interest (default: all)")
    min_probability: float = Field(default=0.0, ge=0.0, le=1.0, description="events below are not sent")
    min_probabilities: dict[str, float] | None = Field(
        default=None, description="a gesture's own minimum probability, over min_probability")
    refractory_s: float = Field(default=0.0, ge=0.0, le=3600.0,
                                description="no second event of one gesture for one person within this many "
                                            "seconds (0: off)")


SourceState = Literal["connecting", "running", "retrying", "stopped", "failed"]


class SourceInfo(BaseModel):
    id: str
    name: str
    kind: Literal["file", "webcam", "url"]
    uri: str
    loop: bool
    fisheye: bool
    state: SourceState
    error: str | None = Field(description="the last error (kept while retrying)")
    fps: float = Field(description="processed frames per second over the last few seconds")
    input_fps: float | None = Field(description="the source's nominal frame rate")
    width: int | None
    height: int | None
    frames: int = Field(description="frames processed")
    dropped: int = Field(description="frames read but replaced by a newer one before processing")
    retries: int = Field(description="reconnection attempts since the last good frame")
    next_retry_s: float | None = Field(description="seconds until the next reconnection attempt")
    viewers: int
    model: str | None
    gestures: list[str] | None = Field(None, description="gestures reported (null: all of the model's)")
    min_probability: float = 0.0
    min_probabilities: dict[str, float] | None = None
    refractory_s: float = 0.0
    created_at: float


def _redact(uri: str) -> str:
    """Hide a password in an RTSP/HTTP URL (rtsp://user:pass@host -> rtsp://user:***@host)."""
    from urllib.parse import urlsplit, urlunsplit

    try:
        parts = urlsplit(uri)
        if parts.password:
            netloc = parts.netloc.replace(f":{parts.password}@", ":***@", 1)
            return urlunsplit(parts._replace(netloc=netloc))
    except ValueError:
        pass
    return uri


class Viewer:
    """One viewer socket of a source. Its slot holds the messages of one frame (``[ready?, frame?,
    result]``); newest frame wins, but a replaced frame's events and ``ready`` messages are kept."""

    def __init__(self, websocket: WebSocket, preview: bool = False) -> None:
        self.ws = websocket
        self.preview = preview
        self.sender = Sender(websocket)
        self.slot = LatestSlot(merge=self._merge)

    @staticmethod
    def _merge(old: list[dict], new: list[dict]) -> list[dict]:
        carried = [ev for m in old if m.get("type") == "result" for ev in (m.get("events") or ())]
        out = [m for m in old if m.get("type") not in ("result", "frame")] + list(new)
        if carried:
            for i, m in enumerate(out):
                if m.get("type") == "result":
                    out[i] = {**m, "events": carried + list(m.get("events") or ())}
                    break
        return out


class SourceRunner:
    """One server-side source: a reader thread (paces files at their fps, reconnects cameras with
    exponential backoff) feeding a latest-frame-wins slot, and a task that processes and broadcasts."""

    def __init__(self, service: StreamService, source_id: str, spec: SourceCreate, config: StreamConfig,
                 undistorter: Undistorter | None = None, resize: tuple[int, int] | None = None) -> None:
        self.service = service
        self.id = source_id
        self.spec = spec
        self.name = spec.name or f"{spec.kind} {_redact(spec.uri)}"
        self.created_at = time.time()
        self.resize = resize  # shrink frames early, to fit the pose model's processing size
        self.processor = FrameProcessor(service, config, undistorter=undistorter, origin=f"source:{source_id}")
        self.slot = LatestSlot(on_drop=lambda: metrics.FRAMES_DROPPED.labels(kind="source").inc())
        self.viewers: set[Viewer] = set()
        self.state: SourceState = "connecting"
        self.error: str | None = None
        self.retries = 0
        self.next_retry_at: float | None = None
        self.input_fps: float | None = None
        self.width: int | None = None
        self.height: int | None = None
        self.frames = 0
        self._times: deque[float] = deque(maxlen=60)
        self._stop = threading.Event()
        self._started = False
        self.close_reason: str | None = None
        self._loop: asyncio.AbstractEventLoop | None = None
        self._thread: threading.Thread | None = None
        self._task: asyncio.Task | None = None

    # -- lifecycle --------------------------------------------------------------------------------
    def start(self) -> None:
        """Start reading and processing (again, after :meth:`halt`: a file from its first frame); its
        viewers stay connected across a halt and a start."""
        if self._started:
            return
        self._started = True
        self._loop = asyncio.get_running_loop()
        self._stop = threading.Event()  # each reader thread has its own: an old one never sees a new start
        if self.slot.closed:
            self.slot = LatestSlot(on_drop=lambda: metrics.FRAMES_DROPPED.labels(kind="source").inc())
        self.state, self.error, self.retries, self.next_retry_at = "connecting", None, 0, None
        metrics.ACTIVE_STREAMS.labels(kind="source").inc()
        self._task = asyncio.create_task(self._process_loop(), name=f"source-{self.id}")
        self._thread = threading.Thread(target=self._reader, args=(self._stop,), name=f"source-{self.id}-reader",
                                        daemon=True)
        self._thread.start()
        if self.viewers:
            self.broadcast([{"type": "state", "source": self.id, "state": self.state}])

    @property
    def reading(self) -> bool:
        """Started, and its reader still going (a file without loop stops by itself at its end)."""
        return self._started and self._thread is not None and self._thread.is_alive()

    async def resume(self) -> None:
        """:meth:`start` again, whether it was halted or stopped by itself (a file at its end)."""
        if not self.reading:
            await self.halt()
            self.start()

    async def halt(self) -> None:
        """Stop reading and processing (no CPU, no events); viewers stay connected and are told."""
        if not self._started:
            return
        self._started = False
        self._stop.set()
        if self.state not in ("failed",):
            self.state = "stopped"
        self.slot.close()
        if self._task is not None:
            self._task.cancel()
            await asyncio.gather(self._task, return_exceptions=True)
        metrics.ACTIVE_STREAMS.labels(kind="source").dec()
        if self.viewers:
            self.broadcast([{"type": "state", "source": self.id, "state": self.state}])

    async def stop(self, reason: str = "source deleted") -> None:
        """Halt for good and close the viewers (close code 1001 with ``reason``)."""
        await self.halt()
        self.close_reason = reason
        for viewer in list(self.viewers):
            viewer.slot.close()  # its sender closes the socket (one writer per socket)

    def info(self) -> SourceInfo:
        now = time.monotonic()
        times = [t for t in self._times if now - t < 5.0]
        fps = (len(times) - 1) / (times[-1] - times[0]) if len(times) > 1 and times[-1] > times[0] else 0.0
        ref = self.processor.gesture
        config = self.processor.config
        return SourceInfo(
            id=self.id, name=self.name, kind=self.spec.kind, uri=_redact(self.spec.uri), loop=self.spec.loop,
            fisheye=self.spec.fisheye is not None, state=self.state, error=self.error, fps=round(fps, 2),
            input_fps=self.input_fps, width=self.width, height=self.height, frames=self.frames,
            dropped=self.slot.dropped, retries=self.retries,
            next_retry_s=(None if self.next_retry_at is None or self.state != "retrying"
                          else round(max(0.0, self.next_retry_at - now), 2)),
            viewers=len(self.viewers), model=ref.model_id if ref else None, gestures=config.gestures,
            min_probability=config.min_probability, min_probabilities=config.min_probabilities,
            refractory_s=config.refractory_s, created_at=self.created_at)

    # -- reader thread ----------------------------------------------------------------------------
    def _open_spec(self) -> int | str:
        return int(self.spec.uri) if self.spec.kind == "webcam" else self.spec.uri

    def _hand_over(self, item: WorkItem, stop: threading.Event) -> bool:
        try:
            self._loop.call_soon_threadsafe(self.slot.put, item)
            return True
        except RuntimeError:  # loop closed: the app is gone
            stop.set()
            return False

    def _wait_retry(self, error: BaseException | str, stop: threading.Event) -> bool:
        """Record a failure and sleep the backoff; False if the source should give up now."""
        self.error = str(error) or type(error).__name__
        if self.spec.kind == "file" and self.retries >= 3:  # a file gets a few tries, then fails
            self.state = "failed"
            return False
        delay = min(BACKOFF_MAX_S, BACKOFF_INITIAL_S * (2 ** self.retries))
        self.retries += 1
        self.state = "retrying"
        self.next_retry_at = time.monotonic() + delay
        log.warning("source %s (%s): %s; retry %d in %.1f s", self.id, self.name, self.error, self.retries, delay)
        return not stop.wait(delay)

    def _reader(self, stop: threading.Event) -> None:
        from gesturelets.inference.sources import open_source

        while not stop.is_set():
            self.state = "connecting"
            try:
                source = open_source(self._open_spec(), resize=self.resize)
            except Exception as e:  # noqa: BLE001 - SourceError, or the capture backend's own
                if not self._wait_retry(e, stop):
                    return
                continue
            ended_normally = False
            try:
                with source:
                    fps = float(getattr(source, "fps", 0) or 0)
                    self.input_fps = round(fps, 3) if fps > 0 else None
                    pace = self.spec.kind == "file"
                    period = 1.0 / fps if fps > 0 else 1.0 / 30.0
                    t0 = time.monotonic()
                    n = 0
                    for frame in source:
                        if stop.is_set():
                            return
                        if pace:
                            delay = t0 + n * period - time.monotonic()
                            if delay > 0 and stop.wait(delay):
                                return
                            elif delay < -1.0:  # far behind (slow disk): do not burst to catch up
                                t0 = time.monotonic() - n * period
                        n += 1
                        image = frame.image
                        scale = tuple(getattr(frame, "scale", None) or (1.0, 1.0))
                        self.width = round(image.shape[1] * scale[0])
                        self.height = round(image.shape[0] * scale[1])
                        if self.state != "running":
                            self.state = "running"
                            self.error = None if self.retries == 0 else self.error
                        self.retries = 0
                        self.next_retry_at = None
                        ts = getattr(frame, "timestamp", None)
                        if not self._hand_over(WorkItem("decoded", int(frame.index), ts, time.perf_counter(),
                                                        image, scale), stop):
                            return
                    ended_normally = True
            except Exception as e:  # noqa: BLE001 - a camera that fails mid-stream
                if stop.is_set() or not self._wait_retry(e, stop):
                    return
                continue
            if ended_normally:
                if self.spec.kind == "file":
                    if self.spec.loop and n > 0:
                        continue
                    self.state = "stopped" if n > 0 else "failed"
                    if n == 0:
                        self.error = "the file has no frames"
                    return
                # a camera or a network stream that ends is a failure: reconnect
                if not self._wait_retry("the stream ended", stop):
                    return

    # -- processing task --------------------------------------------------------------------------
    async def _process_loop(self) -> None:
        loop = asyncio.get_running_loop()
        while True:
            item = await self.slot.get()
            if item is None:
                return
            try:
                result, changed = await loop.run_in_executor(self.service.pool, self.processor.process, item)
            except asyncio.CancelledError:
                raise
            except Exception as e:  # noqa: BLE001 - keep the source alive, show the error
                log.exception("source %s: processing failed", self.id)
                self.error = f"processing failed: {e}"
                continue
            self.frames += 1
            self._times.append(time.monotonic())
            result["source"] = self.id
            result["dropped"] = self.slot.dropped
            metrics.FRAMES_PROCESSED.labels(kind="source").inc()
            metrics.FRAME_LATENCY.labels(kind="source").observe(time.perf_counter() - item.received)
            messages = []
            if changed and self.frames > 1:
                info = await loop.run_in_executor(self.service.pool, self.service.describe,
                                                  self.processor.config)
                messages.append({"type": "ready", "source": self.id, "reason": "model_changed", **info})
            while self.processor.warnings:
                messages.append({"type": "error", "source": self.id, "message": self.processor.warnings.pop(0),
                                 "warning": True})
            preview = None
            if item.kind == "decoded" and any(v.preview for v in self.viewers):
                preview = await loop.run_in_executor(self.service.pool, self._preview, item, result)
            self.broadcast(messages + [result], preview)
            if result["events"]:
                self.service.submit_events(result["events"], f"source:{self.id}", result.get("model"))

    def _preview(self, item: WorkItem, result: dict) -> dict:
        """The processed frame as a small JPEG (base64) for viewers that asked for ``?preview=1``
        (undistorted like the frame the pose model saw, so the skeletons fit it)."""
        import base64

        import cv2

        image = item.data
        if self.processor.undistorter is not None:
            image = self.processor.undistorter(image)
        ok, buf = cv2.imencode(".jpg", image, [cv2.IMWRITE_JPEG_QUALITY, PREVIEW_JPEG_QUALITY])
        return {"type": "frame", "source": self.id, "frame_id": result["frame_id"],
                "frame_index": result["frame_index"], "width": result["width"], "height": result["height"],
                "image": base64.b64encode(buf.tobytes()).decode("ascii") if ok else None}

    def broadcast(self, messages: list[dict], preview: dict | None = None) -> None:
        """Hand one frame's messages (the result last) to every viewer."""
        with_preview = messages[:-1] + [preview, messages[-1]] if preview is not None else messages
        for viewer in list(self.viewers):
            viewer.slot.put(with_preview if viewer.preview else messages)

    async def serve_viewer(self, websocket: WebSocket, preview: bool = False) -> None:
        """Send this source's messages to one viewer until either side goes away."""
        viewer = Viewer(websocket, preview)
        self.viewers.add(viewer)
        metrics.ACTIVE_STREAMS.labels(kind="viewer").inc()

        async def drain_incoming() -> None:  # notices a closed socket; viewers send nothing we need
            while True:
                msg = await websocket.receive()
                if msg["type"] == "websocket.disconnect":
                    return

        watcher = asyncio.create_task(drain_incoming())
        try:
            info = await asyncio.get_running_loop().run_in_executor(
                self.service.pool, self.service.describe, self.processor.config)
            await viewer.sender.send({"type": "ready", "source": self.id, "reason": "viewer",
                                      "state": self.info().model_dump(), **info})
            while True:
                getter = asyncio.ensure_future(viewer.slot.get())
                done, _ = await asyncio.wait({getter, watcher}, return_when=asyncio.FIRST_COMPLETED)
                if getter not in done:
                    getter.cancel()
                    return
                batch = getter.result()
                if batch is None:  # the source stopped
                    await websocket.close(code=CLOSE_GOING_AWAY, reason=self.close_reason or "source stopped")
                    return
                for msg in batch:
                    if msg.get("type") == "result":
                        msg = {**msg, "viewer_dropped": viewer.slot.dropped}
                    await viewer.sender.send(msg)
        except Exception as e:  # noqa: BLE001 - a viewer that vanished
            log.debug("viewer of %s gone: %r", self.id, e)
        finally:
            watcher.cancel()
            self.viewers.discard(viewer)
            viewer.slot.close()
            metrics.ACTIVE_STREAMS.labels(kind="viewer").dec()


class TooManySources(RuntimeError):
    pass


class SourceManager:
    def __init__(self, service: StreamService) -> None:
        self.service = service
        self.sources: dict[str, SourceRunner] = {}

    async def create(self, spec: SourceCreate) -> SourceRunner:
        """Validate and start a source; ValueError (400) or TooManySources (409) with a message a person
        can act on."""
        from pathlib import Path

        if len(self.sources) >= MAX_SOURCES:
            raise TooManySources(f"{len(self.sources)} sources are open, the most this server runs at once; "
                                 f"delete one first (DELETE /api/sources/{{id}})")
        if spec.kind == "webcam":
            try:
                index = int(spec.uri)
            except ValueError:
                raise ValueError(f"a webcam uri is a device index such as '0', not {spec.uri!r}") from None
            if index < 0:
                raise ValueError("a webcam index is 0 or more")
        elif spec.kind == "url":
            if not spec.uri.lower().startswith(("rtsp://", "rtsps://", "http://", "https://", "rtmp://",
                                                "udp://", "tcp://")):
                raise ValueError(f"a url source needs an rtsp://, http(s):// (MJPEG/HLS), rtmp:// or udp:// "
                                 f"URL, not {_redact(spec.uri)!r}")
        else:
            path = Path(spec.uri).expanduser()
            if not path.is_file():
                raise ValueError(f"no video file at {spec.uri!r} on the server")
        undistorter = None
        if spec.fisheye is not None:
            from gesturelets.inference.fisheye import Undistorter
            undistorter = Undistorter(spec.fisheye)
        hello = HelloMessage(pose_model=spec.pose_model, gestures=spec.gestures,
                             min_probability=spec.min_probability, min_probabilities=spec.min_probabilities,
                             refractory_s=spec.refractory_s)
        loop = asyncio.get_running_loop()
        config, _ = await loop.run_in_executor(self.service.pool, self.service.resolve_config, hello, None)
        # resize early (the undistorter scales its calibration to whatever size it is given)
        resize = tuple(self.service.pose_model(config.pose_model).size)
        source_id = uuid.uuid4().hex[:12]
        runner = SourceRunner(self.service, source_id, spec, config, undistorter, resize)
        self.sources[source_id] = runner
        runner.start()
        return runner

    def get(self, source_id: str) -> SourceRunner | None:
        return self.sources.get(source_id)

    async def delete(self, source_id: str) -> bool:
        runner = self.sources.pop(source_id, None)
        if runner is None:
            return False
        await runner.stop()
        return True

    async def aclose(self) -> None:
        for source_id in list(self.sources):
            await self.delete(source_id)
