"""Gesture models: list, inspect, activate (live streams switch at their next frame), export/import
(zip of npz + JSON, validated; never pickle), delete (never the active one)."""
from __future__ import annotations

import asyncio
import logging
import shutil
import zipfile
from pathlib import Path

from fastapi import APIRouter, Depends, HTTPException, Request, Response
from starlette.concurrency import run_in_threadpool

from gesturelets.app.active_model import ActiveModel
from gesturelets.app.deps import Auth, get_active_model, get_settings, get_storage
from gesturelets.app.schemas import Model
from gesturelets.app.settings import Settings
from gesturelets.app.storage import Storage, new_id
from gesturelets.app.uploads import multipart_body_schema, receive_upload
from gesturelets.app.worker import model_info
from gesturelets.app.routers.common import errors

log = logging.getLogger("gesturelets.models")
router = APIRouter(prefix="/api/models", tags=["models"])
_activate_lock = asyncio.Lock()


def model_format_errors() -> tuple[type[BaseException], ...]:
    from gesturelets.recognition.model_io import ModelFormatError
    return (ModelFormatError,)


def activate_model(storage: Storage, holder: ActiveModel, model_id: str) -> dict:
    """Load the model from disk and make it the live one (blocking; call from a thread)."""
    from gesturelets.recognition.model_io import load_model

    row = storage.get_model(model_id)
    try:
        model = load_model(storage.model_dir(model_id))
    except model_format_errors() as e:
        raise HTTPException(422, f"model {model_id} cannot be loaded: {e}") from None
    except FileNotFoundError:
        raise HTTPException(409, f"model {model_id}'s files are missing on disk; import it again") from None
    storage.set_active_model(model_id)
    holder.set(model_id, row["name"], model)
    return storage.get_model(model_id)


@router.get("", response_model=list[Model])
def list_models(storage: Storage = Depends(get_storage)) -> list[Model]:
    return [Model.of(r) for r in storage.list_models()]


@router.get("/{model_id}", response_model=Model, responses=errors(404))
def get_model(model_id: str, storage: Storage = Depends(get_storage)) -> Model:
    return Model.of(storage.get_model(model_id))


@router.post("/{model_id}/activate", response_model=Model, dependencies=[Auth], responses=errors(401, 404, 409, 422),
             summary="Make this the live model; open streams switch at their next frame")
async def activate(model_id: str, storage: Storage = Depends(get_storage),
                   holder: ActiveModel = Depends(get_active_model)) -> Model:
    async with _activate_lock:
        row = await run_in_threadpool(activate_model, storage, holder, model_id)
    return Model.of(row)


@router.get("/{model_id}/export", responses={**errors(404), 200: {
    "description": "zip archive of the model (npz + JSON)", "content": {"application/zip": {}}}},
    summary="Download the model as a zip (import it on another server)")
def export(model_id: str, storage: Storage = Depends(get_storage)) -> Response:
    from gesturelets.recognition.model_io import export_model_archive

    row = storage.get_model(model_id)
    try:
        data = export_model_archive(storage.model_dir(model_id))
    except FileNotFoundError:
        raise HTTPException(409, f"model {model_id}'s files are missing on disk") from None
    safe = "".join(c if c.isalnum() or c in "-_." else "_" for c in row["name"]) or model_id
    return Response(data, media_type="application/zip",
                    headers={"Content-Disposition": f'attachment; filename="{safe}.gesturelets-model.zip"'})


@router.post("/import", status_code=201, response_model=Model, dependencies=[Auth],
             responses=errors(400, 401, 413, 415, 422),
             openapi_extra=multipart_body_schema("a zip exported by GET /api/models/{id}/export"),
             summary="Import a model zip (validated: our format only, npz + JSON, no pickle)")
async def import_model(request: Request, settings: Settings = Depends(get_settings),
                       storage: Storage = Depends(get_storage)) -> Model:
    up = await receive_upload(request, storage.tmp_dir, settings.max_upload_bytes,
                              lambda name, ctype: "zip" if name.lower().endswith(".zip") else None,
                              "upload a .zip exported by GET /api/models/{id}/export")
    try:
        row = await run_in_threadpool(_import_file, storage, up.path, Path(up.filename).name)
    finally:
        up.discard()
    return Model.of(row)


def _import_file(storage: Storage, path: Path, filename: str) -> dict:
    from gesturelets.recognition.model_io import import_model_archive, load_model

    data = path.read_bytes()
    if not zipfile.is_zipfile(path):
        raise HTTPException(400, f"{filename} is not a zip archive; upload a file exported by "
                                 f"GET /api/models/{{id}}/export")
    model_id = new_id("m")
    work = storage.new_tmp_dir(f"import-{model_id}-")
    dest = work / "model"
    try:
        try:
            import_model_archive(data, dest)
            model = load_model(dest)
        except model_format_errors() as e:
            raise HTTPException(422, f"{filename} is not a gesturelets model archive: {e}") from None
        except (zipfile.BadZipFile, ValueError, KeyError, OSError) as e:
            raise HTTPException(422, f"{filename} is not a gesturelets model archive: {e}") from None
        info = model_info(model)
        name = filename[:-len(".gesturelets-model.zip")] if filename.endswith(".gesturelets-model.zip") \
            else Path(filename).stem
        final = storage.model_dir(model_id)
        shutil.move(str(dest), final)
        try:
            storage.insert_model(model_id, name or model_id, "imported", info)
        except BaseException:
            shutil.rmtree(final, ignore_errors=True)
            raise
    finally:
        shutil.rmtree(work, ignore_errors=True)
    return storage.get_model(model_id)


@router.delete("/{model_id}", status_code=204, dependencies=[Auth], responses=errors(401, 404, 409))
def delete(model_id: str, storage: Storage = Depends(get_storage),
           holder: ActiveModel = Depends(get_active_model)) -> Response:
    row = storage.get_model(model_id)
    if row["active"] or holder.model_id == model_id:
        raise HTTPException(409, f"model {model_id} is the active model; activate another one before deleting it")
    try:
        storage.delete_model(model_id)
    except ValueError:
        raise HTTPException(409, f"model {model_id} is the active model; activate another one before deleting it")
    return Response(status_code=204)
