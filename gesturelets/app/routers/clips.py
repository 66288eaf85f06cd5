"""Clips: upload (video or skeleton files) -> extraction job; list, get, skeletons, video, labels, delete."""
from __future__ import annotations

import json
import mimetypes
import os
import shutil
from pathlib import Path

from fastapi import APIRouter, HTTPException, Query, Request, Response
from fastapi.responses import FileResponse
from starlette.responses import MalformedRangeHeader, RangeNotSatisfiable

from gesturelets.app.deps import JobsDep, SettingsDep, StorageDep, TokenGateDep
from gesturelets.app.jobs import JobManager, JobSpec
from gesturelets.app.schemas import Clip, ClipUpload, Job, MediaLink, ts
from gesturelets.app.settings import Settings
from gesturelets.app.storage import ClipRecord, NotFound, Storage, new_id
from gesturelets.app.uploads import multipart_body_schema, receive_upload
from gesturelets.app.worker import SKELETON_FORMATS, VIDEO_EXTENSIONS, upload_format
from gesturelets.app.routers.common import PROTECTED, content_disposition, errors

router = APIRouter(prefix="/api/clips", tags=["clips"], **PROTECTED)

ACCEPTED = (f"upload a video ({', '.join(VIDEO_EXTENSIONS)}) or a skeleton file: "
            + "; ".join(SKELETON_FORMATS.values()))


def _accept(filename: str, content_type: str) -> str | None:
    return upload_format(filename)


def start_extraction(storage: Storage, jobs: JobManager, settings: Settings, clip_id: str, upload_path: Path,
                     fmt: str) -> None:
    work = storage.new_tmp_dir(f"extract-{clip_id}-")
    clip_dir = storage.clip_dir(clip_id)
    job_id = storage.get_clip(clip_id).job_id

    def on_progress(frac: float, message: str) -> None:
        storage.update_clip(clip_id, state="extracting", progress=frac)

    def on_done(summary: dict) -> dict:
        produced = work / "skeletons.json"
        try:
            storage.get_clip(clip_id)
        except NotFound:
            shutil.rmtree(work, ignore_errors=True)
            return {"clip_id": clip_id, "deleted": True}
        os.replace(produced, clip_dir / "skeletons.json")
        browser = summary.pop("browser_video", None)
        if browser and browser.get("file"):
            os.replace(work / browser["file"], clip_dir / browser["file"])
        shutil.rmtree(work, ignore_errors=True)
        meta = {**storage.get_clip(clip_id).meta, **({"browser_video": browser} if browser else {})}
        storage.update_clip(clip_id, state="ready", progress=1.0, error=None, frames=summary["frames"],
                            fps=summary["fps"], width=summary.get("width"), height=summary.get("height"),
                            joint_set=summary["joint_set"], space=summary.get("space", "image"),
                            tracks=summary["tracks"], segments=summary.get("segments", []), meta=meta)
        return {"clip_id": clip_id, "frames": summary["frames"], "tracks": len(summary["tracks"])}

    def on_fail(state: str, error: str) -> None:
        shutil.rmtree(work, ignore_errors=True)
        storage.update_clip(clip_id, state="failed", error=error if state == "failed" else "extraction cancelled")

    jobs.submit(JobSpec(job_id=job_id, task="extract", what=f"reading {upload_path.name}", payload={
        "upload_path": str(upload_path), "skeletons_path": str(work / "skeletons.json"), "work_dir": str(work),
        "format": fmt, "pose_model": settings.pose_model, "max_frames": settings.max_skeleton_upload_frames},
        on_done=on_done, on_fail=on_fail, on_progress=on_progress))


@router.post("", status_code=202, response_model=ClipUpload,
             responses=errors(400, 401, 413, 415),
             openapi_extra=multipart_body_schema(ACCEPTED),
             summary="Upload a video or skeleton file; extraction runs as a background job")
async def upload_clip(request: Request, settings: SettingsDep, storage: StorageDep, jobs: JobsDep) -> ClipUpload:
    up = await receive_upload(request, storage.tmp_dir, settings.max_upload_bytes, _accept, ACCEPTED)
    if up.size == 0:
        up.discard()
        raise HTTPException(400, f"the uploaded file {up.display_name!r} is empty")
    clip_id = new_id("c")
    clip_dir = storage.clip_dir(clip_id)
    try:
        clip_dir.mkdir(parents=True)
        dest = clip_dir / up.filename
        os.replace(up.path, dest)
        kind = "video" if up.kind == "video" else "skeletons"
        _, job = storage.create_clip_with_job(clip_id, Path(up.display_name).stem or up.display_name, kind,
                                              up.filename, up.kind, {"clip_id": clip_id, "format": up.kind})
    except BaseException:
        up.discard()
        shutil.rmtree(clip_dir, ignore_errors=True)
        raise
    start_extraction(storage, jobs, settings, clip_id, dest, up.kind)
    return ClipUpload(clip=Clip.of(storage.get_clip(clip_id)), job=Job.of(storage.get_job(job.id)))


@router.get("", response_model=list[Clip], summary="List clips (newest first)")
def list_clips(storage: StorageDep, state: str | None = Query(None, pattern="^(pending|extracting|ready|failed)$"),
               limit: int = Query(1000, ge=1, le=10000), offset: int = Query(0, ge=0, le=10 ** 9)) -> list[Clip]:
    return [Clip.of(r) for r in storage.list_clips(state, limit, offset)]


@router.get("/{clip_id}", response_model=Clip, responses=errors(404))
def get_clip(clip_id: str, storage: StorageDep) -> Clip:
    return Clip.of(storage.get_clip(clip_id))


@router.delete("/{clip_id}", status_code=204, responses=errors(401, 404),
               summary="Delete a clip, its files and labels (its extraction job is cancelled)")
def delete_clip(clip_id: str, storage: StorageDep, jobs: JobsDep) -> Response:
    clip = storage.get_clip(clip_id)
    if clip.state in ("pending", "extracting") and clip.job_id:
        jobs.cancel(clip.job_id)
    storage.delete_clip(clip_id)
    return Response(status_code=204)


def ensure_ready(clip: ClipRecord) -> None:
    if clip.state != "ready":
        extra = f": {clip.error}" if clip.state == "failed" and clip.error else \
            "; wait for its extraction job to finish" if clip.state != "failed" else ""
        raise HTTPException(409, f"clip {clip.id} is {clip.state}, not ready{extra}")


@router.get("/{clip_id}/skeletons", responses={**errors(404, 409), 200: {
    "description": "skeleton-sequence/1 JSON document (segments = the clip's current labels)",
    "content": {"application/json": {"schema": {"type": "object"}}}}},
    summary="Download the skeletons as a skeleton-sequence file")
def get_skeletons(clip_id: str, storage: StorageDep) -> Response:
    clip = storage.get_clip(clip_id)
    ensure_ready(clip)
    path = storage.clip_dir(clip_id) / "skeletons.json"
    try:
        doc = json.loads(path.read_text(encoding="utf-8"))
    except FileNotFoundError:
        raise HTTPException(404, f"clip {clip_id} has no skeleton file on disk; upload it again") from None
    doc["segments"] = clip.segments
    name = Path(clip.name).stem or clip_id
    return Response(json.dumps(doc, separators=(",", ":")), media_type="application/json",
                    headers={"Content-Disposition": content_disposition("inline", f"{name}.skeletons.json")})


@router.get("/{clip_id}/video-link", response_model=MediaLink, responses=errors(404),
            summary="A signed link to the clip's video for a <video> element (works without the token until it "
                    "expires)")
def get_video_link(clip_id: str, storage: StorageDep, gate: TokenGateDep) -> MediaLink:
    clip = storage.get_clip(clip_id)
    if not clip.has_video or not clip.upload_file:
        raise HTTPException(404, f"clip {clip_id} has no video (it was uploaded as {clip.upload_format})")
    url, expires = gate.media_link(router.url_path_for("get_video", clip_id=clip_id))
    return MediaLink(url=url, expires_at=ts(expires))


@router.get("/{clip_id}/video", responses={**errors(400, 404, 416), 200: {
            "description": "the clip's video as the browsers play it: the upload itself (H.264 MP4, WebM), or a "
                           "VP9 WebM copy made at extraction of one they cannot play (AVI, MKV, ...)",
            "content": {"video/mp4": {}, "video/webm": {}}}, 206: {"description": "the requested byte range"}},
            summary="Download the clip's video, browser-playable (HTTP Range requests supported for seeking); "
                    "the token, or a link from /video-link")
def get_video(clip_id: str, request: Request, storage: StorageDep) -> Response:
    clip = storage.get_clip(clip_id)
    if not clip.has_video or not clip.upload_file:
        raise HTTPException(404, f"clip {clip_id} has no video (it was uploaded as {clip.upload_format})")
    browser = (clip.meta or {}).get("browser_video") or {}
    path = storage.clip_dir(clip_id) / (browser.get("file") or clip.upload_file)
    if not path.is_file():
        raise HTTPException(404, f"the video of clip {clip_id} is missing on disk")
    media = browser.get("media_type") or mimetypes.guess_type(path.name)[0] or "application/octet-stream"
    if not browser and path.suffix.lower() == ".mkv":
        media = "video/x-matroska"
    resp = FileResponse(path, media_type=media, filename=None)
    rng = request.headers.get("range")
    if rng is not None:
        size = path.stat().st_size
        try:
            resp._parse_range_header(rng, size)
        except MalformedRangeHeader as e:
            raise HTTPException(400, f"malformed Range header {rng!r}: {e.content}; use e.g. 'bytes=0-1023'")
        except RangeNotSatisfiable:
            raise HTTPException(416, f"range {rng!r} is outside the video's {size} bytes",
                                headers={"Content-Range": f"bytes */{size}"})
    return resp
