"""The app-wide :class:`StreamService` (``app.state.streaming``, made on first use by
:func:`get_stream_service`): the pose workers every stream's frames run on (its
:class:`~gesturelets.app.streaming.scheduler.FrameScheduler`), a small pool for the rest of the
blocking work, the pose models shared by every stream, the gesture model each stream detects with,
the event log, the open sessions and the server-side sources."""
from __future__ import annotations

import asyncio
import logging
import threading
from concurrent.futures import ThreadPoolExecutor
from typing import TYPE_CHECKING


from gesturelets.app import metrics
from gesturelets.app.streaming.processor import GestureRef, StreamConfig
from gesturelets.app.streaming.protocol import HelloMessage
from gesturelets.app.streaming.scheduler import FrameScheduler
from gesturelets.app.streaming.sources import SourceManager
from gesturelets.inference.sessions import ExecutionConfig, cpu_cores, env_threads

if TYPE_CHECKING:
    from fastapi import FastAPI
    from starlette.datastructures import State

    from gesturelets.app.settings import Settings
    from gesturelets.app.streaming.session import StreamSession
    from gesturelets.inference.models import PoseModel
    from gesturelets.recognition.model_io import GestureModel

log = logging.getLogger("gesturelets.app.streaming")


class StreamService:
    def __init__(self, settings: Settings, state: State | None = None, workers: int | None = None) -> None:
        self.settings = settings
        self.state = state  # app.state: active_model, storage (read on use; the app may set them later)
        if workers is None:
            workers = int(getattr(settings, "stream_workers", None) or 0) or cpu_cores()
        self.workers = workers
        shared = env_threads() or max(1, cpu_cores() // workers)
        self._pose_threads = {True: shared, False: max(shared, ExecutionConfig().threads)}
        #: every stream's frames: ``workers`` pose workers going round the streams that have a frame
        self.scheduler = FrameScheduler(workers)
        #: everything else that blocks (loading models, the event log, previews), off the pose workers
        self.pool = ThreadPoolExecutor(max_workers=4, thread_name_prefix="gesturelets-stream")
        self._pose_models: dict[tuple[str, int], PoseModel] = {}  # (name, intra-op threads) -> model
        self._pose_lock = threading.Lock()
        self._gesture_cache: dict[str, GestureRef] = {}
        self._gesture_lock = threading.Lock()
        self._default_ref: GestureRef | None = None
        self.sessions: set[StreamSession] = set()
        self.sources = SourceManager(self)
        self._closed = False

    # -- models (blocking; call from the pool) -------------------------------------------------
    @property
    def default_pose_model(self) -> str:
        return str(getattr(self.settings, "pose_model", None) or "movenet")

    def pose_threads(self, crowded: bool = False) -> int:
        """Intra-op threads of the streams' pose sessions (``GESTURE_INTRA_OP_THREADS`` overrides
        both): the sessions' default (every core, up to 4), or while frames wait for a worker
        (``crowded``), a worker's share of the cores. One session per model and thread count serves
        every worker at once."""
        return self._pose_threads[crowded]

    def pose_model(self, name: str, crowded: bool = False) -> PoseModel:
        """The pose model ``name`` in a session of :meth:`pose_threads` threads (the same network
        either way; a second session only where the thread counts differ)."""
        key = (name, self.pose_threads(crowded))
        model = self._pose_models.get(key)
        if model is not None:  # the path of every frame: no lock
            return model
        with self._pose_lock:
            model = self._pose_models.get(key)
            if model is None:
                from gesturelets.inference.models import load_pose_model

                model = load_pose_model(name, ExecutionConfig(intra_op_threads=key[1]))
                model.warm_up()  # a landscape and a portrait frame
                self._pose_models[key] = model
            return model

    def gesture_model(self, model_id: str | None) -> GestureRef | None:
        """The pinned model ``model_id``, or the app's active one (None: no gesture model at all)."""
        holder = getattr(self.state, "active_model", None) if self.state is not None else None
        cur = holder.current if holder is not None else None
        if model_id is None or (cur is not None and cur.model_id == model_id):
            if cur is not None:
                return GestureRef(cur.model_id, cur.name, cur.model, cur.version)
            if holder is not None:
                return None
            return self._shipped_model()
        with self._gesture_lock:
            ref = self._gesture_cache.get(model_id)
            if ref is None:
                ref = GestureRef(model_id, model_id, self._load_stored_model(model_id), "pinned")
                self._gesture_cache[model_id] = ref
            return ref

    def _shipped_model(self) -> GestureRef | None:
        """Without an active-model holder (a bare app): the shipped default model, if there is one."""
        with self._gesture_lock:
            if self._default_ref is None:
                try:
                    from gesturelets.recognition.model_io import load_default_model
                    model = load_default_model()
                except Exception as e:  # noqa: BLE001 - no default model: poses only
                    log.warning("no default gesture model (%s): streams report poses only", e)
                    model = None
                self._default_ref = GestureRef("default" if model is not None else None, "default", model, 0)
            return self._default_ref if self._default_ref.model is not None else None

    def _load_stored_model(self, model_id: str) -> GestureModel:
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
        min_p = hello.min_probability if "min_probability" in fields else (base.min_probability if base else None)
        per_p = hello.min_probabilities if "min_probabilities" in fields else (base.min_probabilities if base else None)
        refractory = hello.refractory_s if "refractory_s" in fields else (base.refractory_s if base else None)
        try:
            ref = self.gesture_model(model_id)
        except LookupError as e:
            raise ValueError(str(e)) from None
        for what, named in (("gestures", gestures), ("min_probabilities", per_p)):
            if named is None:
                continue
            if ref is None:
                raise ValueError(f"no gesture model is active: activate one (POST /api/models/{{id}}/activate) "
                                 f"before asking for {what}")
            from gesturelets.recognition.live import model_labels
            known = model_labels(ref.model)
            unknown = [g for g in named if g not in known]
            if unknown:
                raise ValueError(f"{what}: unknown gesture(s) {', '.join(map(repr, unknown))}; model "
                                 f"{ref.model_id} knows: {', '.join(known)}")
        self.pose_model(pose)  # load now: a bad weights file is an error here, not at the first frame
        self.pose_model(pose, crowded=True)
        ignored = sorted(set(hello.model_extra or {}))
        return StreamConfig(pose_model=pose, model_id=model_id, gestures=gestures, min_probability=min_p,
                            min_probabilities=per_p, refractory_s=refractory), ignored

    def describe(self, config: StreamConfig) -> dict:
        """The config part of a ``ready`` message (blocking-safe: models already loaded)."""
        from gesturelets.recognition.live import live_settings, model_labels

        pose = self.pose_model(config.pose_model)
        ref = self.gesture_model(config.model_id)
        # what applies: the stream's settings, the model's own (live_defaults) for those it left out
        min_p, per_p, refractory = live_settings(None if ref is None else ref.model, config.min_probability,
                                                 config.min_probabilities, config.refractory_s)
        return {
            "pose_model": config.pose_model,
            "joint_set": pose.joint_set,
            "size": list(pose.size),
            "model": None if ref is None else {"id": ref.model_id, "name": ref.name,
                                               "labels": model_labels(ref.model),
                                               "follows_active": config.model_id is None},
            "gestures": config.gestures,
            "min_probability": min_p,
            "min_probabilities": per_p or None,
            "refractory_s": refractory,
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
        self.scheduler.close()
        self.pool.shutdown(wait=False, cancel_futures=True)
        # each worker ends after its current frame (tens of milliseconds)
        if not await asyncio.to_thread(self.scheduler.join, 5.0):
            log.warning("a pose worker was still running a frame 5 s after shutdown")


def get_stream_service(app: FastAPI) -> StreamService:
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


async def shutdown_streaming(app: FastAPI) -> None:
    """Stop every source and stream of ``app`` (call from the app's lifespan on shutdown)."""
    svc = getattr(app.state, "streaming", None)
    if svc is not None:
        await svc.aclose()
        app.state.streaming = None
