"""Server-side sources (``/api/sources``): a webcam, an RTSP/HTTP stream or a video file the server
reads itself, each a :class:`SourceRunner` that processes its frames and broadcasts the results to
its :class:`Viewer` sockets; the :class:`SourceManager` holds them.

What a source may open is limited: a file only under DATA_DIR/media or GESTURE_SOURCE_ROOTS (and the
refusal never says whether a path elsewhere exists), a URL only with a camera's scheme (rtsp, rtsps,
http, https), no listening options, and only to GESTURE_SOURCE_NETWORKS when that is set. Each source
reads in its own process (:mod:`.reader`), so one that hangs while opening holds up no other."""
from __future__ import annotations

import asyncio
import ipaddress
import logging
import socket
import threading
import time
import uuid
from collections import deque
from pathlib import Path
from typing import TYPE_CHECKING, Literal
from urllib.parse import parse_qsl, urlsplit

from pydantic import BaseModel, ConfigDict, Field

from gesturelets.app import metrics
from gesturelets.app.streaming.processor import FrameProcessor, StreamConfig, WorkItem
from gesturelets.app.streaming.protocol import CLOSE_GOING_AWAY, GestureSettings, HelloMessage
from gesturelets.app.streaming.reader import ReaderProcess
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
#: how long a halt waits for the frame a pose worker is running to finish before it cancels the loop
HALT_WAIT_S = 5.0

#: what a camera speaks; FFmpeg's other protocols (tcp, udp, file, concat, ...) can listen or read files
URL_SCHEMES = ("rtsp", "rtsps", "http", "https")
MAX_URI = 2048


class SourceCreate(GestureSettings):
    """``POST /api/sources``: a camera or a video the server reads itself (and which events it reports)."""

    model_config = ConfigDict(extra="forbid")

    kind: Literal["file", "webcam", "url"]
    uri: str = Field(min_length=1, max_length=MAX_URI,
                     description="file: a path under DATA_DIR/media or GESTURE_SOURCE_ROOTS (relative paths are "
                                 "looked up there); webcam: an index ('0'); url: rtsp://, rtsps://, http:// or "
                                 "https:// (hosts limited by GESTURE_SOURCE_NETWORKS when set)")
    name: str | None = Field(default=None, max_length=200)
    fisheye: FisheyeCalibration | None = Field(
        default=None, description="fish-eye calibration (K 3x3, D k1..k4 at calibration size; balance): frames "
                                  "are undistorted before pose estimation")
    loop: bool = Field(default=False, description="files: start again at the end")
    pose_model: str | None = None


SourceState = Literal["connecting", "running", "retrying", "stopped", "failed"]


class SourceInfo(BaseModel):
    id: str
    name: str
    kind: Literal["file", "webcam", "url"]
    uri: str = Field(description="a URL with its password masked; a file relative to its source folder")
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
    min_probability: float | None = Field(None, description="null: the model's own (its live_defaults)")
    min_probabilities: dict[str, float] | None = None
    refractory_s: float | None = Field(None, description="null: the model's own (its live_defaults)")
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


def check_source_url(uri: str, networks: list[str]) -> None:
    """ValueError unless ``uri`` is a camera URL this server may open (blocking: may resolve the host)."""
    shown = _redact(uri)
    if any(c.isspace() or ord(c) < 32 for c in uri):
        raise ValueError(f"the URL {shown[:200]!r} holds spaces or control characters")
    try:
        parts = urlsplit(uri)
        parts.port  # noqa: B018 - raises ValueError on a bad port
    except ValueError as e:
        raise ValueError(f"not a usable URL ({e}): {shown[:200]!r}") from None
    if parts.scheme.lower() not in URL_SCHEMES:
        raise ValueError(f"a url source needs an rtsp://, rtsps://, http:// or https:// URL (what a camera "
                         f"serves), not {parts.scheme + '://' if parts.scheme else 'no scheme'}")
    host = parts.hostname
    if not host:
        raise ValueError(f"the URL {shown[:200]!r} names no host")
    if any(k.lower() in ("listen", "listen_timeout") for k, _ in parse_qsl(parts.query, keep_blank_values=True)):
        raise ValueError("a source connects to a camera; it may not listen (drop the 'listen' option)")
    try:
        literal = ipaddress.ip_address(host)
    except ValueError:
        literal = None
    if literal is not None and (literal.is_unspecified or literal.is_multicast):
        raise ValueError(f"{host} is not a camera's address (unspecified or multicast)")
    if not networks:
        return
    names = {n.strip().lower() for n in networks}
    if host.lower() in names:
        return
    nets = []
    for n in names:
        try:
            nets.append(ipaddress.ip_network(n, strict=False))
        except ValueError:
            pass  # a host name
    if literal is not None:
        addresses = [literal]
    else:
        try:
            addresses = {ipaddress.ip_address(info[4][0].split("%")[0])
                         for info in socket.getaddrinfo(host, parts.port or 0, proto=socket.IPPROTO_TCP)}
        except (OSError, UnicodeError) as e:
            raise ValueError(f"cannot resolve {host} ({e})") from None
    if not addresses or not all(any(a in net for net in nets) for a in addresses):
        raise ValueError(f"{host} is not among the hosts and networks this server's sources may reach "
                         f"(GESTURE_SOURCE_NETWORKS)")


def resolve_source_file(uri: str, roots: list[Path]) -> tuple[Path, str]:
    """(the file, its path relative to its source folder) for a file source. The same refusal for a
    file that is missing and one outside the folders: a client learns nothing about the rest of the disk."""
    resolved = []
    for r in roots:
        try:
            resolved.append(Path(r).expanduser().resolve())
        except (OSError, RuntimeError, ValueError):
            pass
    refusal = ValueError(f"no video file {uri[:200]!r} in the folders file sources may read: put it under "
                         f"DATA_DIR/media (a relative path is looked up there) or add its folder to "
                         f"GESTURE_SOURCE_ROOTS")
    if "\x00" in uri:
        raise refusal
    given = Path(uri).expanduser()
    candidates = [given] if given.is_absolute() else [r / given for r in resolved]
    for c in candidates:
        try:
            real = c.resolve()
            inside = next((r for r in resolved if r in real.parents), None)
            if inside is not None and real.is_file():
                return real, str(real.relative_to(inside))
        except (OSError, RuntimeError, ValueError):  # a loop of links, a name too long
            continue
    raise refusal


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
                 undistorter: Undistorter | None = None, resize: tuple[int, int] | None = None,
                 open_spec: int | str | None = None, shown_uri: str | None = None) -> None:
        self.service = service
        self.id = source_id
        self.spec = spec
        self.open_spec = open_spec if open_spec is not None else spec.uri  # what the reader opens
        self.shown_uri = shown_uri if shown_uri is not None else _redact(spec.uri)  # what clients see
        self.name = spec.name or f"{spec.kind} {self.shown_uri}"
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
        self._reader_process: ReaderProcess | None = None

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
        reader = self._reader_process
        if reader is not None:
            reader.kill()  # the reader thread sees the pipe close and ends
        if self.state not in ("failed",):
            self.state = "stopped"
        self.slot.close()
        if self._task is not None:
            # the closed slot ends the processing loop once a frame already on a pose worker is done: a
            # start right after must not run a second frame through the same processor alongside it
            done, _ = await asyncio.wait({self._task}, timeout=HALT_WAIT_S)
            if not done:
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
            id=self.id, name=self.name, kind=self.spec.kind, uri=self.shown_uri, loop=self.spec.loop,
            fisheye=self.spec.fisheye is not None, state=self.state, error=self.error, fps=round(fps, 2),
            input_fps=self.input_fps, width=self.width, height=self.height, frames=self.frames,
            dropped=self.slot.dropped, retries=self.retries,
            next_retry_s=(None if self.next_retry_at is None or self.state != "retrying"
                          else round(max(0.0, self.next_retry_at - now), 2)),
            viewers=len(self.viewers), model=ref.model_id if ref else None, gestures=config.gestures,
            min_probability=config.min_probability, min_probabilities=config.min_probabilities,
            refractory_s=config.refractory_s, created_at=self.created_at)

    # -- reader thread ----------------------------------------------------------------------------
    def _hand_over(self, item: WorkItem, stop: threading.Event) -> bool:
        try:
            self._loop.call_soon_threadsafe(self.slot.put, item)
            return True
        except RuntimeError:  # loop closed: the app is gone
            stop.set()
            return False

    def _wait_retry(self, error: BaseException | str, stop: threading.Event) -> bool:
        """Record a failure and sleep the backoff; False if the source should give up now."""
        self.error = (str(error) or type(error).__name__).replace(str(self.open_spec), self.shown_uri)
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
        timeout = float(self.service.settings.source_open_timeout_s)
        while not stop.is_set():
            self.state = "connecting"
            reader = ReaderProcess(self.open_spec, self.resize, timeout, name=f"gesturelets-source-{self.id}")
            self._reader_process = reader
            n = 0
            try:
                if stop.is_set():
                    return
                try:
                    # the capture's own open timeout is 10 s; give the process that and its start-up
                    fps = reader.open(timeout + 10.0)
                except Exception as e:  # noqa: BLE001 - cannot open, timed out, reader gone
                    if stop.is_set() or not self._wait_retry(e, stop):
                        return
                    continue
                self.input_fps = round(fps, 3) if fps > 0 else None
                pace = self.spec.kind == "file"
                period = 1.0 / fps if fps > 0 else 1.0 / 30.0
                t0 = time.monotonic()
                try:
                    for index, ts, scale, image in reader.frames():
                        if stop.is_set():
                            return
                        if pace:
                            delay = t0 + n * period - time.monotonic()
                            if delay > 0 and stop.wait(delay):
                                return
                            elif delay < -1.0:  # far behind (slow disk): do not burst to catch up
                                t0 = time.monotonic() - n * period
                        n += 1
                        self.width = round(image.shape[1] * scale[0])
                        self.height = round(image.shape[0] * scale[1])
                        if self.state != "running":
                            self.state = "running"
                            self.error = None if self.retries == 0 else self.error
                        self.retries = 0
                        self.next_retry_at = None
                        if not self._hand_over(WorkItem("decoded", int(index), ts, time.perf_counter(), image,
                                                        tuple(scale)), stop):
                            return
                except Exception as e:  # noqa: BLE001 - a camera that fails mid-stream, or stalls
                    if stop.is_set() or not self._wait_retry(e, stop):
                        return
                    continue
            finally:
                reader.close()
                if self._reader_process is reader:  # a start after a halt may have its own already
                    self._reader_process = None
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
        lane = self.service.scheduler.lane(self.slot)
        while True:
            done = await lane.next(self.processor.process)
            if done is None:
                return
            item = done.item
            try:
                result, changed = done.result()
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
        settings = self.service.settings
        loop = asyncio.get_running_loop()
        open_spec: int | str = spec.uri
        shown_uri = _redact(spec.uri)
        if len(self.sources) >= MAX_SOURCES:
            raise TooManySources(f"{len(self.sources)} sources are open, the most this server runs at once; "
                                 f"delete one first (DELETE /api/sources/{{id}})")
        if spec.kind == "webcam":
            try:
                index = int(spec.uri)
            except ValueError:
                raise ValueError(f"a webcam uri is a device index such as '0', not {spec.uri!r}") from None
            if not 0 <= index < 1000:
                raise ValueError("a webcam index is a small number: 0 for the first camera")
            open_spec = index
        elif spec.kind == "url":
            await loop.run_in_executor(None, check_source_url, spec.uri, list(settings.source_networks))
        else:
            path, shown_uri = resolve_source_file(spec.uri, list(settings.source_dirs))
            open_spec = str(path)
        undistorter = None
        if spec.fisheye is not None:
            from gesturelets.inference.fisheye import Undistorter
            undistorter = Undistorter(spec.fisheye)
        hello = HelloMessage(pose_model=spec.pose_model, gestures=spec.gestures,
                             min_probability=spec.min_probability, min_probabilities=spec.min_probabilities,
                             refractory_s=spec.refractory_s)
        config, _ = await loop.run_in_executor(self.service.pool, self.service.resolve_config, hello, None)
        # resize early (the undistorter scales its calibration to whatever size it is given)
        resize = tuple(self.service.pose_model(config.pose_model).size)
        source_id = uuid.uuid4().hex[:12]
        runner = SourceRunner(self.service, source_id, spec, config, undistorter, resize, open_spec, shown_uri)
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
