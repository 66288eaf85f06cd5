"""The FastAPI application: ``create_app(settings=None)``.

Every request passes the :class:`~gesturelets.app.security.Guard` first (Host, Origin, the token, the
JSON body limit; see ``app/security.py``). Startup (lifespan): lock the data folder (a second server
on it refuses to start), open storage (SQLite WAL under ``GESTURE_DATA_DIR``), mark jobs interrupted by a
restart failed, start the job runners, install the shipped default gesture model on first run and
load the active model into ``app.state.active_model`` (streams read it per frame) and compile the online
detector's kernels for it in a background thread (a first stream would otherwise wait for the
compiler, seconds once per installation; later starts load them from numba's cache). Every router in
``app/routers/`` is included (``ROUTERS``).
The dashboard (``static/``) is served at ``/``.
"""
from __future__ import annotations

import logging
import os
import shutil
import threading
from contextlib import asynccontextmanager
from pathlib import Path
from typing import Any

from fastapi import FastAPI, Request
from fastapi.exceptions import RequestValidationError
from fastapi.middleware.cors import CORSMiddleware
from fastapi.openapi.utils import get_openapi
from fastapi.responses import JSONResponse
from fastapi.staticfiles import StaticFiles
from starlette.exceptions import HTTPException as StarletteHTTPException

from gesturelets.app import metrics
from gesturelets.app.routers import ROUTERS
from gesturelets.app.active_model import ActiveModel
from gesturelets.app.errors import UserError
from gesturelets.app.jobs import JobHub, JobManager
from gesturelets.app.security import Guard, TokenGate, install_log_redaction
from gesturelets.app.settings import Settings
from gesturelets.app.storage import DataDirLock, NotFound, Storage, new_id
from gesturelets.app.streaming.service import shutdown_streaming

log = logging.getLogger("gesturelets.app")

STATIC_DIR = Path(__file__).resolve().parents[2] / "static"
API_DESCRIPTION = (
    "Camera frames in; people's skeletons, track ids and gesture events out. Upload and label clips, train and "
    "evaluate gesture models, switch the live model.\n\n"
    "Auth: when the server has GESTURE_API_TOKEN, every `/api/` endpoint (reads too: the service holds videos "
    "of people) and `/metrics` (unless GESTURE_METRICS_PUBLIC) need `Authorization: Bearer TOKEN`; `/healthz`, "
    "this document and the dashboard's files are open. A missing or wrong token is 401, checked before the body "
    "is read; after GESTURE_AUTH_FREE_FAILURES wrong tokens (default 5) an address gets 429 with Retry-After "
    "(1 s, doubling up to 60 s) until it sends the right one. A `<video>` element plays a clip through "
    "GET /api/clips/{id}/video-link: a signed link to the video that expires (GESTURE_MEDIA_LINK_TTL_S); never "
    "put the token itself in a URL. WebSockets take the token as a bearer header or as their first message "
    "`{\"type\": \"auth\", \"token\": TOKEN}` (`?token=` still works and is blanked in the logs). Without a "
    "token the server answers on loopback only. Every request must name an allowed Host (GESTURE_ALLOWED_HOSTS; "
    "for a loopback bind the loopback names) and, when it carries Origin (browsers), come from this server's "
    "own origin or GESTURE_CORS_ORIGINS, else 403.\n\n"
    "Limits: a JSON body at most GESTURE_MAX_JSON_BYTES (default 1 MiB; 413), an upload at most "
    "GESTURE_MAX_UPLOAD_BYTES (512 MiB; 413), a request's headers within GESTURE_HEADER_TIMEOUT_S (10 s; 408). "
    "Errors: every error is JSON `{\"detail\": \"...\"}` saying what to do.\n\n"
    "Jobs (clip extraction, dataset import, training, evaluation) run in worker processes; follow them with "
    "GET /api/jobs/{id} or the WebSocket `/ws/jobs`, which sends `{\"type\": \"jobs\", \"jobs\": [Job, ...]}` "
    "(the queued and running ones) on connect, then `{\"type\": \"job\", \"job\": Job}` on every change "
    "(state, progress, message); a wrong or missing token closes it with code 4401. The streaming WebSockets "
    "(/ws/stream, /ws/sources/{id}) and their limits are documented in openapi/websocket.md.\n\n"
    "This document is generated from the app: `gesturelets openapi --out openapi/openapi.json`.")


def _version() -> str:
    from importlib.metadata import PackageNotFoundError, version
    try:
        return version("gesturelets")
    except PackageNotFoundError:
        return "0"


def _install_model(storage: Storage, src: Path, name: str) -> str | None:
    """Copy the model folder ``src`` into models/ as a model of origin "default"; its id, or None
    (logged) when it cannot be read."""
    from gesturelets.app.worker import model_info
    from gesturelets.recognition.model_io import load_model

    model_id = new_id("m")
    work = storage.new_tmp_dir("default-model-")
    try:
        shutil.copytree(src, work / "model")
        model = load_model(work / "model")
        info = model_info(model)
        os.replace(work / "model", storage.model_dir(model_id))
        storage.insert_model(model_id, name, "default", info)
    except Exception as e:
        log.error("could not install the gesture model from %s: %s", src, e)
        shutil.rmtree(storage.model_dir(model_id), ignore_errors=True)
        return None
    finally:
        shutil.rmtree(work, ignore_errors=True)
    return model_id


def install_default_model(storage: Storage, settings: Settings) -> str | None:
    """Every shipped gesture model not installed yet goes into models/ under its name (a new
    installation's shipped model appears on the next start); on first run, GESTURE_GESTURE_MODEL as a
    folder too. Activated: the shipped model GESTURE_GESTURE_MODEL names, at every start; else, on
    first run, that folder or the default shipped model. Returns the id activated now, if any."""
    try:
        from gesturelets.recognition.model_io import SHIPPED_MODELS, default_model_name, shipped_model_dir, \
            shipped_models
    except ImportError as e:
        log.warning("no gesture model installed: recognition.model_io is unavailable (%s)", e)
        return None
    first_run = not storage.list_models()
    wanted = str(settings.gesture_model) if settings.gesture_model else None
    installed = {m.name: m.id for m in storage.list_models() if m.origin == "default"}
    for name in reversed(shipped_models()):  # the default last: newest in the list, shown first
        if name not in installed:
            model_id = _install_model(storage, shipped_model_dir(name), name)
            if model_id:
                installed[name] = model_id
    activate = None
    if wanted in SHIPPED_MODELS:
        activate = installed.get(wanted)
        if activate is None:
            log.error("GESTURE_GESTURE_MODEL=%s: that shipped model is not built in this installation (shipped "
                      "here: %s)", wanted, ", ".join(shipped_models()) or "none")
    elif first_run and wanted:
        src = Path(wanted).expanduser()
        if not src.is_dir():
            log.warning("GESTURE_GESTURE_MODEL=%s is neither a shipped model's name (%s) nor a folder", wanted,
                        ", ".join(SHIPPED_MODELS))
        else:
            activate = _install_model(storage, src, src.name)
    elif first_run and installed:
        activate = installed.get(default_model_name())
    if activate is not None:
        storage.set_active_model(activate)
    return activate


def load_active_model(storage: Storage, holder: ActiveModel) -> None:
    active = storage.active_model()
    if active is None:
        return
    try:
        from gesturelets.recognition.model_io import load_model
        holder.set(active.id, active.name, load_model(storage.model_dir(active.id)))
        log.info("active gesture model: %s (%s)", active.name, active.id)
    except Exception as e:  # keep serving: streams run without gesture detection, the dashboard shows why
        log.error("could not load the active gesture model %s: %s; activate another one", active.id, e)


def warm_up_detector(holder: ActiveModel) -> threading.Thread | None:
    """Compile the online detector's kernels for the active model in a background thread (streams
    meanwhile send skeletons and start detecting gestures when it is done)."""
    ref = holder.current
    if ref is None:
        return None
    from gesturelets.recognition.online import warm_up_in_background

    def done(seconds: float, error: Exception | None) -> None:
        if error is not None:
            log.error("warming up the online detector failed (%s: %s); the first stream compiles it",
                      type(error).__name__, error)
        else:
            log.info("online detector ready in %.2f s", seconds)
    return warm_up_in_background(ref.model, done)


@asynccontextmanager
async def lifespan(app: FastAPI):
    settings: Settings = app.state.settings
    install_log_redaction()  # after the server configured its logging
    lock = DataDirLock(settings.data_dir).acquire()  # before recovery touches another server's jobs
    storage = Storage(settings.data_dir)
    recovered = storage.startup_recovery()
    if recovered["jobs_failed"]:
        log.warning("marked %d jobs interrupted by the restart as failed", recovered["jobs_failed"])
    hub = JobHub()
    jobs = JobManager(storage, hub, max_jobs=settings.max_jobs, cancel_grace_s=settings.job_cancel_grace_s)
    app.state.storage, app.state.job_hub, app.state.jobs = storage, hub, jobs
    install_default_model(storage, settings)
    load_active_model(storage, app.state.active_model)
    warm_up_detector(app.state.active_model)
    app.state.streaming_enabled = True
    try:
        yield
    finally:
        try:
            await shutdown_streaming(app)
        except Exception:
            log.exception("stopping the streaming service failed")
        jobs.shutdown()
        storage.close()
        lock.release()
        app.state.storage = app.state.jobs = None


def _validation_message(exc: RequestValidationError) -> str:
    parts = []
    for err in exc.errors()[:5]:
        loc = [str(x) for x in err.get("loc", ()) if x not in ("body",)]
        where = ".".join(loc[1:] if loc and loc[0] in ("query", "path", "header") else loc) or "body"
        msg = err.get("msg", "invalid")
        if err.get("type") == "json_invalid":
            msg = "the body is not valid JSON"
            where = "body"
        parts.append(f"{where}: {msg}")
    more = len(exc.errors()) - 5
    return "; ".join(parts) + (f" (and {more} more)" if more > 0 else "")


def _install_error_handlers(app: FastAPI) -> None:
    @app.exception_handler(StarletteHTTPException)
    async def http_error(request: Request, exc: StarletteHTTPException) -> JSONResponse:
        detail = exc.detail if isinstance(exc.detail, str) else str(exc.detail)
        if exc.status_code == 404 and detail == "Not Found":
            detail = f"no such endpoint or file: {request.url.path}"
        elif exc.status_code == 405 and detail == "Method Not Allowed":
            detail = f"{request.method} is not allowed on {request.url.path}"
        elif exc.status_code == 400 and isinstance(exc.__cause__, RecursionError):
            detail = "the JSON body is nested too deeply to be a request of this API"
        return JSONResponse({"detail": detail}, status_code=exc.status_code, headers=getattr(exc, "headers", None))

    @app.exception_handler(RequestValidationError)
    async def validation_error(request: Request, exc: RequestValidationError) -> JSONResponse:
        return JSONResponse({"detail": _validation_message(exc)}, status_code=422)

    @app.exception_handler(NotFound)
    async def not_found(request: Request, exc: NotFound) -> JSONResponse:
        return JSONResponse({"detail": str(exc)}, status_code=404)

    @app.exception_handler(UserError)
    async def user_error(request: Request, exc: UserError) -> JSONResponse:
        return JSONResponse({"detail": str(exc)}, status_code=400)

    @app.exception_handler(Exception)
    async def internal_error(request: Request, exc: Exception) -> JSONResponse:
        log.exception("unhandled error on %s %s", request.method, request.url.path)
        return JSONResponse({"detail": f"internal server error ({type(exc).__name__}); the server log has the "
                                       f"details"}, status_code=500)


class _RequestCounter:
    """Pure ASGI middleware counting answered requests by method and status class."""

    def __init__(self, app: Any):
        self.app = app

    async def __call__(self, scope, receive, send):
        if scope["type"] != "http":
            return await self.app(scope, receive, send)
        status = {"code": 500}

        async def wrapped(message):
            if message["type"] == "http.response.start":
                status["code"] = message["status"]
            await send(message)
        try:
            await self.app(scope, receive, wrapped)
        finally:
            metrics.HTTP_REQUESTS.labels(method=scope.get("method", "?"), status=f"{status['code'] // 100}xx").inc()


def _custom_openapi(app: FastAPI):
    def build() -> dict:
        if app.openapi_schema:
            return app.openapi_schema
        doc = get_openapi(title=app.title, version=app.version, description=app.description, routes=app.routes)
        schemas = doc.setdefault("components", {}).setdefault("schemas", {})
        schemas.pop("HTTPValidationError", None)
        schemas.pop("ValidationError", None)
        if "Error" not in schemas:
            from gesturelets.app.schemas import Error
            schemas["Error"] = Error.model_json_schema()

        def fix(node: Any) -> None:
            if isinstance(node, dict):
                if node.get("$ref") == "#/components/schemas/HTTPValidationError":
                    node["$ref"] = "#/components/schemas/Error"
                for k, v in node.items():
                    if k == "422" and isinstance(v, dict):
                        v["description"] = "invalid input (the detail names the field)"
                    fix(v)
            elif isinstance(node, list):
                for v in node:
                    fix(v)
        fix(doc["paths"])
        for operations in doc["paths"].values():
            for op in operations.values():
                if "application/json" in op.get("requestBody", {}).get("content", {}):
                    op.setdefault("responses", {}).setdefault("413", {
                        "description": "JSON body larger than GESTURE_MAX_JSON_BYTES",
                        "content": {"application/json": {"schema": {"$ref": "#/components/schemas/Error"}}}})
        app.openapi_schema = doc
        return doc
    return build


def create_app(settings: Settings | None = None) -> FastAPI:
    settings = settings or Settings()
    app = FastAPI(title="gesturelets", version=_version(), description=API_DESCRIPTION, lifespan=lifespan)
    app.state.settings = settings
    app.state.token_gate = gate = TokenGate(settings)
    app.state.active_model = ActiveModel()
    app.state.storage = app.state.jobs = None
    app.state.streaming_enabled = False
    _install_error_handlers(app)
    # the last added runs first: count every request, answer CORS (refusals included), then the Guard
    app.add_middleware(Guard, settings=settings, gate=gate)
    app.add_middleware(CORSMiddleware, allow_origins=list(settings.cors_origins), allow_credentials=False,
                       allow_methods=["GET", "POST", "PUT", "DELETE", "OPTIONS"],
                       allow_headers=["Authorization", "Content-Type", "Range"],
                       expose_headers=["Content-Range", "Accept-Ranges", "Content-Length", "Content-Disposition"])
    app.add_middleware(_RequestCounter)
    for router in ROUTERS:
        app.include_router(router)
    app.openapi = _custom_openapi(app)
    if STATIC_DIR.is_dir():
        app.mount("/", StaticFiles(directory=STATIC_DIR, html=True), name="static")
    return app


def openapi_document() -> dict:
    """The OpenAPI document of the app (what ``gesturelets openapi`` writes to openapi/openapi.json)."""
    return create_app(Settings(_env_file=None)).openapi()
