"""Live streaming: the tablet's ``/ws/stream`` sessions and the server-side sources with viewers.

One :class:`StreamService` per app (``app.state.streaming``, made on first use by
:func:`get_stream_service`) owns

- a thread pool where all per-frame work runs (JPEG/PNG decode, pose inference, tracking, the online
  gesture detector), so the event loop only moves bytes: one slow client never stalls the others
  (onnxruntime and OpenCV release the GIL);
- one loaded pose model per name, shared by every stream (an onnxruntime session may be run from
  several threads at once);
- the :class:`SourceManager` of server-side sources (webcam, RTSP/HTTP, video file).

Each stream (a tablet connection or a server-side source) has its own :class:`FrameProcessor`: a
pose pipeline with its own tracker and its own online detector. Frames go through a
:class:`LatestSlot`: a frame that arrives while the previous one is being processed waits in the
slot, and a newer frame replaces it (the replaced frame is counted as dropped and reported in each
result), so latency stays bounded by one frame of processing however slow the machine is.

The gesture model follows the app's active model (``app.state.active_model``) unless a stream
pinned one in its ``hello``; a switch takes effect at the next frame and no stream is dropped.
The protocol is documented in ``openapi/websocket.md``.
"""
from __future__ import annotations

import asyncio
import itertools
import json
import logging
import math
import os
import threading
import time
import uuid
from collections import deque
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass
from typing import Any, Callable, Literal

import numpy as np
from pydantic import BaseModel, ConfigDict, Field, ValidationError, field_validator

from gesturelets.inference.fisheye import FisheyeCalibration

from gesturelets.app import metrics
from gesturelets.app.storage import dump_json

log = logging.getLogger(__name__)

#: close codes (application range 4000-4999 plus the standard ones)
CLOSE_UNAUTHORIZED = 4401
CLOSE_NOT_FOUND = 4404
CLOSE_GOING_AWAY = 1001

#: JPEG quality of the frames sent to viewers that ask for previews (``/ws/sources/{id}?preview=1``)
PREVIEW_JPEG_QUALITY = 70

#: server-side sources at once (each has a reader thread)
MAX_SOURCES = 16

#: server-side sources: reconnect backoff (seconds), doubled after every failed attempt
BACKOFF_INITIAL_S = 0.5
BACKOFF_MAX_S = 30.0


# ---------------------------------------------------------------------------------------------
# client messages


class _Message(BaseModel):
    model_config = ConfigDict(extra="allow")


class HelloMessage(_Message):
    """``{"type": "hello"}`` (or ``"config"``, also mid-stream): what this stream wants."""

    type: Literal["hello", "config"] = "hello"
    model: str | None = Field(default=None, description="gesture model id; absent or 'active' = follow the "
                                                        "active model (switches at the next frame)")
    pose_model: str | None = Field(default=None, description="pose model name (default: the server's)")
    gestures: list[str] | None = Field(default=None, description="gestures of interest (default: all)")
    min_probability: float = Field(default=0.0, ge=0.0, le=1.0)


class FrameHeader(_Message):
    """``{"type": "frame"}``: header of the binary JPEG/PNG message that follows it."""

    type: Literal["frame"]
    frame_id: int | str | None = None
    timestamp: float | None = None


class SkeletonPerson(_Message):
    keypoints: list[list[float | None] | None]
    box: list[float] | None = None
    score: float | None = None


class SkeletonsMessage(_Message):
    """``{"type": "skeletons"}``: a frame of poses from the tablet's own pose model."""

    type: Literal["skeletons"]
    frame_id: int | str | None = None
    timestamp: float | None = None
    joint_set: str = "coco17"
    width: int | None = Field(default=None, gt=0)
    height: int | None = Field(default=None, gt=0)
    people: list[SkeletonPerson] = Field(default_factory=list)

    @field_validator("joint_set")
    @classmethod
    def _known_joint_set(cls, v: str) -> str:
        from gesturelets.skeletons.joints import get_joint_set
        get_joint_set(v)  # UnknownJointSetError (a ValueError) names the known sets
        return v


def _validation_message(e: ValidationError, what: str) -> str:
    parts = []
    for err in e.errors()[:3]:
        loc = ".".join(str(p) for p in err.get("loc", ())) or what
        parts.append(f"{loc}: {err.get('msg')}")
    return f"invalid {what} message: " + "; ".join(parts)


# ---------------------------------------------------------------------------------------------
# frames


class FrameDecodeError(ValueError):
    """A binary frame that is neither JPEG nor PNG (or is truncated)."""


_SOF_MARKERS = {0xC0, 0xC1, 0xC2, 0xC3, 0xC5, 0xC6, 0xC7, 0xC9, 0xCA, 0xCB, 0xCD, 0xCE, 0xCF}


def jpeg_size(data: bytes) -> tuple[int, int] | None:
    """(width, height) from a JPEG's frame header without decoding it; None if not a JPEG."""
    n = len(data)
    if n < 4 or data[0] != 0xFF or data[1] != 0xD8:
        return None
    i = 2
    while i + 4 <= n:
        if data[i] != 0xFF:
            return None
        marker = data[i + 1]
        if marker == 0xFF:  # fill byte
            i += 1
            continue
        if marker == 0x01 or 0xD0 <= marker <= 0xD8:  # markers without a length
            i += 2
            continue
        length = (data[i + 2] << 8) | data[i + 3]
        if marker in _SOF_MARKERS:
            if i + 9 > n:
                return None
            h = (data[i + 5] << 8) | data[i + 6]
            w = (data[i + 7] << 8) | data[i + 8]
            return (w, h) if w and h else None
        i += 2 + length
    return None


def decode_frame(data: bytes, target: tuple[int, int] | None = None) -> tuple[np.ndarray, tuple[int, int]]:
    """Decode a JPEG/PNG message into BGR; return (image, (original width, original height)).

    Resize early: a JPEG much larger than the pose model's processing size ``target`` (W, H) is
    decoded at 1/2, 1/4 or 1/8 scale by the JPEG decoder itself (never below what the model's
    resize-to-fit would keep), which is far cheaper than decoding 1080p and shrinking it.
    """
    import cv2

    if not data:
        raise FrameDecodeError("empty binary frame: send a JPEG or PNG image")
    buf = np.frombuffer(data, dtype=np.uint8)
    flag = cv2.IMREAD_COLOR
    size = jpeg_size(data)
    if size is not None and target is not None:
        w, h = size
        fit = min(target[0] / w, target[1] / h)
        for factor, reduced in ((8, cv2.IMREAD_REDUCED_COLOR_8), (4, cv2.IMREAD_REDUCED_COLOR_4),
                                (2, cv2.IMREAD_REDUCED_COLOR_2)):
            if factor * fit <= 1.0:
                flag = reduced
                break
    image = cv2.imdecode(buf, flag)
    if image is None or image.size == 0:
        head = data[:4].hex()
        raise FrameDecodeError(
            f"could not decode the binary frame ({len(data)} bytes, starting {head}): send a complete JPEG "
            f"or PNG image")
    if size is None:
        size = (int(image.shape[1]), int(image.shape[0]))
    return image, size


def _round(v: float, nd: int) -> float | None:
    v = float(v)
    return None if not math.isfinite(v) else round(v, nd)


def keypoints_to_json(kp: np.ndarray, sx: float = 1.0, sy: float = 1.0) -> list:
    """(J, 3) keypoints -> ``[[x, y, score], ...]`` with ``null`` for a joint not seen."""
    out: list = []
    for x, y, s in np.asarray(kp, dtype=np.float64)[:, :3]:
        if not (math.isfinite(x) and math.isfinite(y)) or s <= 0:
            out.append(None)
        else:
            out.append([round(x * sx, 1), round(y * sy, 1), round(float(s), 3)])
    return out


def keypoints_from_json(rows: list, joints: int) -> np.ndarray:
    kp = np.full((joints, 3), np.nan, dtype=np.float32)
    kp[:, 2] = 0.0
    if len(rows) != joints:
        raise ValueError(f"a person has {len(rows)} keypoints, the joint set has {joints}")
    for j, row in enumerate(rows):
        if row is None or len(row) < 2 or row[0] is None or row[1] is None:
            continue
        score = 1.0 if len(row) < 3 or row[2] is None else float(row[2])
        if score <= 0:
            continue
        kp[j] = (float(row[0]), float(row[1]), score)
    return kp


# ---------------------------------------------------------------------------------------------
# per-stream processing (runs in the pool; one call at a time per processor)


@dataclass
class StreamConfig:
    """A validated, resolved stream configuration."""

    pose_model: str
    model_id: str | None = None  # pinned gesture model; None = follow the active model
    gestures: list[str] | None = None
    min_probability: float = 0.0


@dataclass
class WorkItem:
    kind: Literal["image", "skeletons", "decoded"]
    frame_id: Any
    timestamp: float | None
    received: float  # time.perf_counter() at arrival
    data: Any = None  # bytes (image), SkeletonsMessage, or np.ndarray (decoded)
    scale: tuple[float, float] = (1.0, 1.0)  # decoded: original pixels per image pixel (x, y)


@dataclass
class _GestureRef:
    model_id: str | None
    name: str | None
    model: Any
    version: Any


class FrameProcessor:
    """Pose pipeline + tracker + online detector of ONE stream. Not thread-safe by design: the owner
    runs one :meth:`process` at a time (in the service's pool)."""

    def __init__(self, service: "StreamService", config: StreamConfig, undistorter: Any = None,
                 origin: str = "stream") -> None:
        self.service = service
        self.origin = origin
        self.undistorter = undistorter
        self._config = config
        self._wanted: StreamConfig | None = None
        self._pose_name: str | None = None
        self.pose_model: Any = None
        self.pipeline: Any = None
        self.tracker: Any = None
        self._skeleton_tracker: Any = None
        self._skeleton_joint_set: str | None = None
        self._gesture: _GestureRef | None = None
        self._gesture_key: Any = object()
        self.frame_index = 0
        self.warnings: list[str] = []  # to send to the client (drained by the owner)
        from gesturelets.recognition.live import LiveDetector
        self.live = LiveDetector(warn=self.warnings.append)
        self._deferred = False  # the detector waits for the kernels' warm-up

    # -- configuration ------------------------------------------------------------------------
    def request_config(self, config: StreamConfig) -> None:
        """Apply ``config`` at the next frame (called from the event loop)."""
        self._wanted = config

    @property
    def config(self) -> StreamConfig:
        return self._wanted or self._config

    @property
    def gesture(self) -> _GestureRef | None:
        return self._gesture

    def _ensure_pose(self) -> None:
        if self._pose_name == self._config.pose_model and self.pipeline is not None:
            return
        from gesturelets.inference.pipeline import PosePipeline
        from gesturelets.inference.tracker import Tracker

        model = self.service.pose_model(self._config.pose_model)
        self.pose_model = model
        self.tracker = Tracker(joint_set=model.joint_set)
        self.pipeline = PosePipeline(model, self.tracker, self.undistorter)
        self._pose_name = self._config.pose_model
        self._reset_tracks()

    def _reset_tracks(self) -> None:
        self.live.reset()

    def _ensure_detector(self) -> bool:
        """(Re)build the online detector if the config or the active model changed; True if it did."""
        ref = self.service.gesture_model(self._config.model_id)
        gestures = None if self._config.gestures is None else tuple(self._config.gestures)
        key = (None if ref is None else (ref.model_id, ref.version), gestures, self._config.min_probability)
        if key == self._gesture_key:
            return False
        from gesturelets.recognition.live import model_labels
        from gesturelets.recognition.online import warming_up

        if self.live.detector is None and ref is not None and warming_up():
            # the service is compiling the detector's kernels (the first start after an install):
            # skeletons flow meanwhile, gestures are detected from the frame it is done
            if not self._deferred:
                self._deferred = True
                self.warnings.append("gesture detection starts in a few seconds: the online detector is "
                                     "being compiled (once after an installation); skeletons are sent meanwhile")
            return False
        deferred, self._deferred = self._deferred, False
        changed = not deferred  # detection starting late is not a model switch
        self._gesture_key = key
        self._gesture = ref
        model = None if ref is None else ref.model
        labels = self._config.gestures
        if model is not None and labels is not None:
            # the gestures of interest were checked against the model of the time: the one it follows
            # now may lack some
            known = set(model_labels(model))
            kept = [g for g in labels if g in known]
            if len(kept) < len(labels):
                self.warnings.append(f"model {ref.model_id} does not know "
                                     f"{', '.join(sorted(set(labels) - known))}; detecting "
                                     f"{', '.join(kept) if kept else 'nothing'}")
            labels = kept
        self.live.set_model(model, labels, self._config.min_probability)
        return changed

    def prepare(self) -> bool:
        """Apply a requested config, load what it needs; True if the gesture model changed."""
        if self._wanted is not None:
            self._config, self._wanted = self._wanted, None
        self._ensure_pose()
        return self._ensure_detector()

    # -- frames ---------------------------------------------------------------------------------
    def process(self, item: WorkItem) -> tuple[dict, bool]:
        """Process one frame; return (result message, gesture model changed before it)."""
        start = time.perf_counter()
        changed = self.prepare()
        index = self.frame_index
        if item.kind == "skeletons":
            people, width, height, joint_set = self._track_skeletons(item.data, index)
            tracker = self._skeleton_tracker
            sx = sy = 1.0
        else:
            if item.kind == "image":
                image, (width, height) = decode_frame(item.data, tuple(self.pose_model.size))
                sx, sy = width / image.shape[1], height / image.shape[0]
            else:
                image = item.data
                sx, sy = item.scale
                width, height = round(image.shape[1] * sx), round(image.shape[0] * sy)
            people = self.pipeline.process(image, index)
            joint_set = self.pose_model.joint_set
            tracker = self.tracker
        self.frame_index += 1
        events = self._detect(index, people, joint_set, list(getattr(tracker, "ended", None) or ()))
        done = time.perf_counter()
        result = {
            "type": "result",
            "frame_id": item.frame_id,
            "frame_index": index,
            "timestamp": item.timestamp,
            "server_ms": round((done - start) * 1000.0, 2),
            "queue_ms": round((start - item.received) * 1000.0, 2),
            "width": int(width) if width else None,
            "height": int(height) if height else None,
            "joint_set": joint_set,
            "people": [
                {"track": int(tp.track_id),
                 "keypoints": keypoints_to_json(tp.person.keypoints, sx, sy),
                 "box": [_round(tp.person.box[0] * sx, 1), _round(tp.person.box[1] * sy, 1),
                         _round(tp.person.box[2] * sx, 1), _round(tp.person.box[3] * sy, 1)],
                 "score": _round(tp.person.score, 3)}
                for tp in people],
            "events": events,
            "model": self._gesture.model_id if self._gesture else None,
        }
        return result, changed

    def _track_skeletons(self, msg: SkeletonsMessage, index: int):
        from gesturelets.inference.tracker import Tracker
        from gesturelets.inference.types import Person
        from gesturelets.skeletons.joints import get_joint_set

        js = get_joint_set(msg.joint_set)
        if self._skeleton_tracker is None or self._skeleton_joint_set != js.name:
            self._skeleton_tracker = Tracker(joint_set=js.name)
            self._skeleton_joint_set = js.name
            self._reset_tracks()
        people = []
        for p in msg.people:
            kp = keypoints_from_json(p.keypoints, js.size)
            seen = kp[:, 2] > 0
            if p.box is not None and len(p.box) == 4:
                box = tuple(float(v) for v in p.box)
            elif seen.any():
                xs, ys = kp[seen, 0], kp[seen, 1]
                box = (float(xs.min()), float(ys.min()), float(xs.max()), float(ys.max()))
            else:
                continue
            score = float(p.score) if p.score is not None else float(kp[seen, 2].mean()) if seen.any() else 0.0
            people.append(Person(keypoints=kp, box=box, score=score))
        tracked = self._skeleton_tracker.update(people, index)
        return tracked, msg.width, msg.height, js.name

    def _detect(self, index: int, people: list, joint_set: str, ended: list[int]) -> list[dict]:
        poses = {int(tp.track_id): np.asarray(tp.person.keypoints, dtype=np.float32) for tp in people}
        return [d.to_dict() for d in self.live.update(index, poses, joint_set, ended)]


# ---------------------------------------------------------------------------------------------
# latest frame wins


class LatestSlot:
    """At most one pending item: :meth:`put` replaces a waiting item (counted in :attr:`dropped`).

    Event-loop only; a thread hands items over with ``loop.call_soon_threadsafe(slot.put, item)``.
    ``merge(old, new)`` may carry something of a replaced item into its replacement.
    """

    def __init__(self, merge: Callable[[Any, Any], Any] | None = None,
                 on_drop: Callable[[], None] | None = None) -> None:
        self._item: Any = None
        self._closed = False
        self._event = asyncio.Event()
        self._merge = merge
        self._on_drop = on_drop
        self.dropped = 0

    def put(self, item: Any) -> bool:
        if self._closed:
            return False
        replaced = self._item is not None
        if replaced:
            self.dropped += 1
            if self._merge is not None:
                item = self._merge(self._item, item)
            if self._on_drop is not None:
                self._on_drop()
        self._item = item
        self._event.set()
        return replaced

    async def get(self) -> Any:
        """The next item, or None once closed."""
        while self._item is None:
            if self._closed:
                return None
            self._event.clear()
            await self._event.wait()
        item, self._item = self._item, None
        return item

    def close(self) -> None:
        self._closed = True
        self._item = None
        self._event.set()

    @property
    def closed(self) -> bool:
        return self._closed


# ---------------------------------------------------------------------------------------------
# the app-wide service


class StreamService:
    def __init__(self, settings: Any, state: Any = None, workers: int | None = None) -> None:
        self.settings = settings
        self.state = state  # app.state: active_model, storage (read on use; the app may set them later)
        if workers is None:
            workers = int(getattr(settings, "stream_workers", 0) or 0) or max(2, min(4, os.cpu_count() or 2))
        self.workers = workers
        self.pool = ThreadPoolExecutor(max_workers=workers, thread_name_prefix="gesturelets-stream")
        self._pose_models: dict[str, Any] = {}
        self._pose_lock = threading.Lock()
        self._gesture_cache: dict[str, _GestureRef] = {}
        self._gesture_lock = threading.Lock()
        self._default_ref: _GestureRef | None = None
        self.sessions: set[StreamSession] = set()
        self.sources = SourceManager(self)
        self._closed = False

    # -- models (blocking; call from the pool) -------------------------------------------------
    @property
    def default_pose_model(self) -> str:
        return str(getattr(self.settings, "pose_model", None) or "movenet")

    def pose_model(self, name: str) -> Any:
        with self._pose_lock:
            model = self._pose_models.get(name)
            if model is None:
                from gesturelets.inference.models import load_pose_model
                model = load_pose_model(name)
                w, h = model.size
                model(np.zeros((h, w, 3), dtype=np.uint8))  # warm up: the first run is several times slower
                self._pose_models[name] = model
            return model

    def gesture_model(self, model_id: str | None) -> _GestureRef | None:
        """The pinned model ``model_id``, or the app's active one (None: no gesture model at all)."""
        holder = getattr(self.state, "active_model", None) if self.state is not None else None
        cur = holder.current if holder is not None else None
        if model_id is None or (cur is not None and cur.model_id == model_id):
            if cur is not None:
                return _GestureRef(cur.model_id, cur.name, cur.model, cur.version)
            if holder is not None:
                return None
            return self._shipped_model()
        with self._gesture_lock:
            ref = self._gesture_cache.get(model_id)
            if ref is None:
                ref = _GestureRef(model_id, model_id, self._load_stored_model(model_id), "pinned")
                self._gesture_cache[model_id] = ref
            return ref

    def _shipped_model(self) -> _GestureRef | None:
        """Without an active-model holder (a bare app): the shipped default model, if there is one."""
        with self._gesture_lock:
            if self._default_ref is None:
                try:
                    from gesturelets.recognition.model_io import load_default_model
                    model = load_default_model()
                except Exception as e:  # noqa: BLE001 - no default model: poses only
                    log.warning("no default gesture model (%s): streams report poses only", e)
                    model = None
                self._default_ref = _GestureRef("default" if model is not None else None, "default", model, 0)
            return self._default_ref if self._default_ref.model is not None else None

    def _load_stored_model(self, model_id: str) -> Any:
        storage = getattr(self.state, "storage", None) if self.state is not None else None
        if storage is None:
            raise LookupError(f"unknown gesture model {model_id!r}")
        from gesturelets.recognition.model_io import load_model
        try:
            storage.get_model(model_id)  # a known id (never a path from the client)
        except Exception:  # noqa: BLE001 - NotFound
            raise LookupError(f"unknown gesture model {model_id!r}: see GET /api/models") from None
        return load_model(storage.model_dir(model_id))

    def resolve_config(self, hello: HelloMessage, base: StreamConfig | None = None) -> tuple[StreamConfig, list]:
        """Validate a hello/config message (blocking: may load models); raise ValueError with a message."""
        from gesturelets.inference.models import POSE_MODEL_NAMES

        fields = hello.model_fields_set
        pose = hello.pose_model if "pose_model" in fields else (base.pose_model if base else None)
        pose = pose or self.default_pose_model
        if pose not in POSE_MODEL_NAMES:
            raise ValueError(f"unknown pose model {pose!r}; known: {', '.join(POSE_MODEL_NAMES)}")
        model_id = hello.model if "model" in fields else (base.model_id if base else None)
        if model_id in ("active", ""):
            model_id = None
        gestures = hello.gestures if "gestures" in fields else (base.gestures if base else None)
        min_p = hello.min_probability if "min_probability" in fields else (base.min_probability if base else 0.0)
        try:
            ref = self.gesture_model(model_id)
        except LookupError as e:
            raise ValueError(str(e)) from None
        if gestures is not None:
            if ref is None:
                raise ValueError("no gesture model is active: activate one (POST /api/models/{id}/activate) "
                                 "before asking for gestures")
            from gesturelets.recognition.live import model_labels
            known = model_labels(ref.model)
            unknown = [g for g in gestures if g not in known]
            if unknown:
                raise ValueError(f"unknown gesture(s) {', '.join(map(repr, unknown))}; model "
                                 f"{ref.model_id} knows: {', '.join(known)}")
        self.pose_model(pose)  # load now: a bad weights file is an error here, not at the first frame
        ignored = sorted(set(hello.model_extra or {}))
        return StreamConfig(pose_model=pose, model_id=model_id, gestures=gestures, min_probability=min_p), ignored

    def describe(self, config: StreamConfig) -> dict:
        """The config part of a ``ready`` message (blocking-safe: models already loaded)."""
        from gesturelets.recognition.live import model_labels

        pose = self.pose_model(config.pose_model)
        ref = self.gesture_model(config.model_id)
        return {
            "pose_model": config.pose_model,
            "joint_set": pose.joint_set,
            "size": list(pose.size),
            "model": None if ref is None else {"id": ref.model_id, "name": ref.name,
                                               "labels": model_labels(ref.model),
                                               "follows_active": config.model_id is None},
            "gestures": config.gestures,
            "min_probability": config.min_probability,
        }

    # -- event log --------------------------------------------------------------------------------
    def record_events(self, events: list[dict], origin: str, model_id: str | None = None) -> None:
        """Count the events and write them to the event log (blocking; runs in the pool)."""
        for ev in events:
            metrics.GESTURE_EVENTS.labels(label=str(ev.get("label"))).inc()
        storage = getattr(self.state, "storage", None) if self.state is not None else None
        add = getattr(storage, "add_events", None)
        if add is None or not events:
            return
        try:
            add(events, source=origin, model_id=model_id)
        except Exception:  # noqa: BLE001 - the event log must never break a stream
            log.exception("could not write %d gesture events to the event log", len(events))

    def submit_events(self, events: list[dict], origin: str, model_id: str | None = None) -> None:
        if events and not self._closed:
            try:
                self.pool.submit(self.record_events, events, origin, model_id)
            except RuntimeError:  # pool shut down
                pass

    # -- lifecycle ----------------------------------------------------------------------------------
    async def aclose(self) -> None:
        self._closed = True
        await self.sources.aclose()
        for session in list(self.sessions):
            session.stop()
        self.pool.shutdown(wait=False, cancel_futures=True)


def get_stream_service(app: Any) -> StreamService:
    """The app's :class:`StreamService`, made on first use from ``app.state.settings``."""
    svc = getattr(app.state, "streaming", None)
    if svc is None:
        settings = getattr(app.state, "settings", None)
        if settings is None:
            from gesturelets.app.settings import Settings
            settings = Settings()
        svc = StreamService(settings, state=app.state)
        app.state.streaming = svc
    return svc


async def shutdown_streaming(app: Any) -> None:
    """Stop every source and stream of ``app`` (call from the app's lifespan on shutdown)."""
    svc = getattr(app.state, "streaming", None)
    if svc is not None:
        await svc.aclose()
        app.state.streaming = None


# ---------------------------------------------------------------------------------------------
# WebSocket helpers


async def authorize_websocket(websocket: Any, settings: Any = None) -> bool:
    """Accept the socket; when the token (``?token=`` or a bearer header) is missing or wrong, close it
    with 4401 and a reason (accepting first, so that every client library sees the code and reason)."""
    from gesturelets.app.deps import websocket_authorised

    await websocket.accept()
    if websocket_authorised(websocket):
        return True
    given = websocket.query_params.get("token") or websocket.headers.get("authorization")
    reason = "missing token: connect with ?token=TOKEN" if not given else "wrong token"
    await websocket.close(code=CLOSE_UNAUTHORIZED, reason=reason)
    return False


class _Sender:
    """Serialises sends on one socket (results and replies come from two tasks)."""

    def __init__(self, websocket: Any) -> None:
        self.ws = websocket
        self._lock = asyncio.Lock()

    async def send(self, msg: dict) -> None:
        text = dump_json(msg)
        async with self._lock:
            await self.ws.send_text(text)


# ---------------------------------------------------------------------------------------------
# /ws/stream


class StreamSession:
    """One tablet connection: a receive task (fills the slot) and a process task (drains it)."""

    _ids = itertools.count(1)

    def __init__(self, service: StreamService, websocket: Any) -> None:
        self.service = service
        self.ws = websocket
        self.id = f"stream-{next(self._ids)}"
        self.sender = _Sender(websocket)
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
        if not await self._ensure_configured():
            return
        self.slot.put(WorkItem("image", header.frame_id if header and header.frame_id is not None else index,
                               header.timestamp if header else None, time.perf_counter(), data))

    async def _on_text(self, text: str) -> None:
        try:
            obj = json.loads(text)
        except ValueError:
            await self._error("a text message must be JSON: {\"type\": \"hello\" | \"config\" | \"frame\" | "
                              "\"skeletons\" | \"ping\", ...}")
            return
        kind = obj.get("type") if isinstance(obj, dict) else None
        try:
            if kind in ("hello", "config"):
                hello = HelloMessage.model_validate(obj)
                await self._configure(hello, reason=kind)
            elif kind == "frame":
                self._header = FrameHeader.model_validate(obj)
            elif kind == "skeletons":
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
            await self._error(_validation_message(e, str(kind)), frame_id=obj.get("frame_id"))

    async def _process_loop(self) -> None:
        loop = asyncio.get_running_loop()
        while True:
            item = await self.slot.get()
            if item is None:
                return
            processor = self.processor
            try:
                result, changed = await loop.run_in_executor(self.service.pool, processor.process, item)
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


# ---------------------------------------------------------------------------------------------
# server-side sources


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
    gestures: list[str] | None = None
    min_probability: float = Field(default=0.0, ge=0.0, le=1.0)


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

    def __init__(self, websocket: Any, preview: bool = False) -> None:
        self.ws = websocket
        self.preview = preview
        self.sender = _Sender(websocket)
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
                 undistorter: Any = None, resize: tuple[int, int] | None = None) -> None:
        self.service = service
        self.id = source_id
        self.spec = spec
        self.name = spec.name or f"{spec.kind} {_redact(spec.uri)}"
        self.created_at = time.time()
        self.resize = resize  # shrink frames early, to fit the pose model's processing size
        self.processor = FrameProcessor(service, config, undistorter=undistorter, origin=f"source:{source_id}")
        self.slot = LatestSlot(on_drop=lambda: metrics.FRAMES_DROPPED.labels(kind="source").inc())
        self.viewers: set[Viewer] = set()
        self.state: str = "connecting"
        self.error: str | None = None
        self.retries = 0
        self.next_retry_at: float | None = None
        self.input_fps: float | None = None
        self.width: int | None = None
        self.height: int | None = None
        self.frames = 0
        self._times: deque[float] = deque(maxlen=60)
        self._stop = threading.Event()
        self.close_reason: str | None = None
        self._loop: asyncio.AbstractEventLoop | None = None
        self._thread: threading.Thread | None = None
        self._task: asyncio.Task | None = None

    # -- lifecycle --------------------------------------------------------------------------------
    def start(self) -> None:
        self._loop = asyncio.get_running_loop()
        metrics.ACTIVE_STREAMS.labels(kind="source").inc()
        self._task = asyncio.create_task(self._process_loop(), name=f"source-{self.id}")
        self._thread = threading.Thread(target=self._reader, name=f"source-{self.id}-reader", daemon=True)
        self._thread.start()

    async def stop(self, reason: str = "source deleted") -> None:
        if self._stop.is_set():
            return
        self._stop.set()
        if self.state not in ("failed",):
            self.state = "stopped"
        self.slot.close()
        if self._task is not None:
            self._task.cancel()
            await asyncio.gather(self._task, return_exceptions=True)
        metrics.ACTIVE_STREAMS.labels(kind="source").dec()
        self.close_reason = reason
        for viewer in list(self.viewers):
            viewer.slot.close()  # its sender closes the socket (one writer per socket)

    def info(self) -> SourceInfo:
        now = time.monotonic()
        times = [t for t in self._times if now - t < 5.0]
        fps = (len(times) - 1) / (times[-1] - times[0]) if len(times) > 1 and times[-1] > times[0] else 0.0
        ref = self.processor.gesture
        return SourceInfo(
            id=self.id, name=self.name, kind=self.spec.kind, uri=_redact(self.spec.uri), loop=self.spec.loop,
            fisheye=self.spec.fisheye is not None, state=self.state, error=self.error, fps=round(fps, 2),
            input_fps=self.input_fps, width=self.width, height=self.height, frames=self.frames,
            dropped=self.slot.dropped, retries=self.retries,
            next_retry_s=(None if self.next_retry_at is None or self.state != "retrying"
                          else round(max(0.0, self.next_retry_at - now), 2)),
            viewers=len(self.viewers), model=ref.model_id if ref else None, created_at=self.created_at)

    # -- reader thread ----------------------------------------------------------------------------
    def _open_spec(self) -> Any:
        return int(self.spec.uri) if self.spec.kind == "webcam" else self.spec.uri

    def _hand_over(self, item: WorkItem) -> bool:
        try:
            self._loop.call_soon_threadsafe(self.slot.put, item)
            return True
        except RuntimeError:  # loop closed: the app is gone
            self._stop.set()
            return False

    def _wait_retry(self, error: BaseException | str) -> bool:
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
        return not self._stop.wait(delay)

    def _reader(self) -> None:
        from gesturelets.inference.sources import open_source

        while not self._stop.is_set():
            self.state = "connecting"
            try:
                source = open_source(self._open_spec(), resize=self.resize)
            except Exception as e:  # noqa: BLE001 - SourceError, or the capture backend's own
                if not self._wait_retry(e):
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
                        if self._stop.is_set():
                            return
                        if pace:
                            delay = t0 + n * period - time.monotonic()
                            if delay > 0 and self._stop.wait(delay):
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
                                                        image, scale)):
                            return
                    ended_normally = True
            except Exception as e:  # noqa: BLE001 - a camera that fails mid-stream
                if self._stop.is_set() or not self._wait_retry(e):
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
                if not self._wait_retry("the stream ended"):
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

    async def serve_viewer(self, websocket: Any, preview: bool = False) -> None:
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
                             min_probability=spec.min_probability)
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
