"""Gesture models: list, inspect, activate (live streams switch at their next frame), export/import
(zip of npz + JSON, validated; never pickle), delete (never the active one)."""
from __future__ import annotations

import asyncio
import logging
import shutil
import zipfile
from pathlib import Path

from fastapi import APIRouter, HTTPException, Query, Request, Response
from starlette.concurrency import run_in_threadpool

from gesturelets.app.active_model import ActiveModel
from gesturelets.app.deps import ActiveModelDep, SettingsDep, StorageDep
from gesturelets.app.jobs import WorkerFailed, run_in_worker
from gesturelets.app.schemas import Model
from gesturelets.app.settings import Settings
from gesturelets.app.storage import ModelRecord, Storage, new_id
from gesturelets.app.uploads import multipart_body_schema, receive_upload
from gesturelets.app.routers.common import PROTECTED, content_disposition, errors

log = logging.getLogger("gesturelets.models")
router = APIRouter(prefix="/api/models", tags=["models"], **PROTECTED)
_activate_lock = asyncio.Lock()
IMPORT_TIMEOUT_S = 120.0


def model_format_errors() -> tuple[type[BaseException], ...]:
    from gesturelets.recognition.model_io import ModelFormatError
    return (ModelFormatError,)


def live_joint_set(settings: Settings) -> str:
    """The joint set of the poses live streams and sources give (the server's pose model)."""
    from gesturelets.inference.models import pose_joint_set
    return pose_joint_set(settings.pose_model)


def activate_model(storage: Storage, holder: ActiveModel, model_id: str, live_joint_set: str | None = None,
                   force: bool = False) -> ModelRecord:
    """Load the model from disk and make it the live one (blocking; call from a thread). A model that
    cannot read the live pose model's joints is refused (409) unless ``force``."""
    from gesturelets.recognition.live import live_problem
    from gesturelets.recognition.model_io import load_model

    record = storage.get_model(model_id)
    problem = live_problem(record.joint_set, live_joint_set) if live_joint_set and record.joint_set else None
    if problem and not force:
        raise HTTPException(409, f"model {record.name!r} cannot run on the camera: {problem} on the live "
                                 f"streams. Train it on clips extracted by this server (their joints are "
                                 f"{live_joint_set}), or activate with ?force=true for clients that send "
                                 f"{record.joint_set} skeletons themselves")
    try:
        model = load_model(storage.model_dir(model_id))
    except model_format_errors() as e:
        raise HTTPException(422, f"model {model_id} cannot be loaded: {e}") from None
    except FileNotFoundError:
        raise HTTPException(409, f"model {model_id}'s files are missing on disk; import it again") from None
    storage.set_active_model(model_id)
    holder.set(model_id, record.name, model)
    return storage.get_model(model_id)


@router.get("", response_model=list[Model])
def list_models(storage: StorageDep, settings: SettingsDep) -> list[Model]:
    live = live_joint_set(settings)
    return [Model.of(r, live) for r in storage.list_models()]


@router.get("/{model_id}", response_model=Model, responses=errors(404))
def get_model(model_id: str, storage: StorageDep, settings: SettingsDep) -> Model:
    return Model.of(storage.get_model(model_id), live_joint_set(settings))


@router.post("/{model_id}/activate", response_model=Model, responses=errors(401, 404, 409, 422),
             summary="Make this the live model; open streams switch at their next frame (409 for a model that "
                     "cannot read the live pose model's joints, unless force)")
async def activate(model_id: str, storage: StorageDep, holder: ActiveModelDep, settings: SettingsDep,
                   force: bool = Query(False, description="activate a model that cannot read the live pose "
                                                          "model's joints (for clients that send their own "
                                                          "skeletons of its joint set)")) -> Model:
    live = live_joint_set(settings)
    async with _activate_lock:
        record = await run_in_threadpool(activate_model, storage, holder, model_id, live, force)
    return Model.of(record, live)


@router.get("/{model_id}/export", responses={**errors(404), 200: {
    "description": "zip archive of the model (npz + JSON)", "content": {"application/zip": {}}}},
    summary="Download the model as a zip (import it on another server)")
def export(model_id: str, storage: StorageDep) -> Response:
    from gesturelets.recognition.model_io import export_model_archive

    record = storage.get_model(model_id)
    try:
        data = export_model_archive(storage.model_dir(model_id))
    except FileNotFoundError:
        raise HTTPException(409, f"model {model_id}'s files are missing on disk") from None
    name = "".join(c if c.isalnum() or c in "-_. " else "_" for c in record.name).strip() or model_id
    return Response(data, media_type="application/zip",
                    headers={"Content-Disposition": content_disposition("attachment", f"{name}.gesturelets-model.zip")})


@router.post("/import", status_code=201, response_model=Model,
             responses=errors(400, 401, 413, 415, 422),
             openapi_extra=multipart_body_schema("a zip exported by GET /api/models/{id}/export"),
             summary="Import a model zip (validated in a worker process under GESTURE_IMPORT_MEMORY_BYTES: our "
                     "format only, npz + JSON, no pickle, array sizes checked against model.json first)")
async def import_model(request: Request, settings: SettingsDep, storage: StorageDep) -> Model:
    up = await receive_upload(request, storage.tmp_dir, settings.max_upload_bytes,
                              lambda name, ctype: "zip" if name.lower().endswith(".zip") else None,
                              "upload a .zip exported by GET /api/models/{id}/export")
    try:
        record = await run_in_threadpool(_import_file, storage, settings, up.path, up.display_name)
    finally:
        up.discard()
    return Model.of(record, live_joint_set(settings))


def _import_file(storage: Storage, settings: Settings, path: Path, filename: str) -> ModelRecord:
    """Check and unpack the archive in a worker process under GESTURE_IMPORT_MEMORY_BYTES (an archive
    that inflates to gigabytes fails there, not in the server), then install it."""
    if not zipfile.is_zipfile(path):
        raise HTTPException(400, f"{filename} is not a zip archive; upload a file exported by "
                                 f"GET /api/models/{{id}}/export")
    model_id = new_id("m")
    work = storage.new_tmp_dir(f"import-{model_id}-")
    dest = work / "model"
    try:
        try:
            result = run_in_worker("import_model", {"archive_path": str(path), "dest_dir": str(dest),
                                                    "work_dir": str(work)},
                                   timeout_s=IMPORT_TIMEOUT_S, memory_bytes=settings.import_memory_bytes)
        except WorkerFailed as e:
            raise HTTPException(422, f"{filename} is not a gesturelets model archive: {e}") from None
        name = filename[:-len(".gesturelets-model.zip")] if filename.endswith(".gesturelets-model.zip") \
            else Path(filename).stem
        final = storage.model_dir(model_id)
        shutil.move(str(dest), final)
        try:
            storage.insert_model(model_id, name or model_id, "imported", result["info"])
        except BaseException:
            shutil.rmtree(final, ignore_errors=True)
            raise
    finally:
        shutil.rmtree(work, ignore_errors=True)
    return storage.get_model(model_id)


@router.delete("/{model_id}", status_code=204, responses=errors(401, 404, 409))
def delete(model_id: str, storage: StorageDep, holder: ActiveModelDep) -> Response:
    record = storage.get_model(model_id)
    if record.active or holder.model_id == model_id:
        raise HTTPException(409, f"model {model_id} is the active model; activate another one before deleting it")
    try:
        storage.delete_model(model_id)
    except ValueError:
        raise HTTPException(409, f"model {model_id} is the active model; activate another one before deleting it")
    return Response(status_code=204)
