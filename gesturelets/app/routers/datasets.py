"""Datasets: named sets of clips with a train/test split; import of a server folder of skeleton files."""
from __future__ import annotations

import os
import random
import shutil
from pathlib import Path

from fastapi import APIRouter, HTTPException, Response

from gesturelets.app.deps import JobsDep, SettingsDep, StorageDep
from gesturelets.app.jobs import JobSpec
from gesturelets.app.schemas import Dataset, DatasetClip, DatasetImport, DatasetImportStarted, DatasetIn, DatasetUpdate, Job
from gesturelets.app.settings import Settings
from gesturelets.app.storage import Storage, new_id
from gesturelets.app.routers.common import PROTECTED, errors

router = APIRouter(prefix="/api/datasets", tags=["datasets"], **PROTECTED)


def _check_clips(storage: Storage, clips: list[DatasetClip]) -> list[dict]:
    ids = [c.clip_id for c in clips]
    dup = sorted({i for i in ids if ids.count(i) > 1}) if len(set(ids)) != len(ids) else []
    if dup:
        raise HTTPException(422, f"clips: listed more than once: {', '.join(dup[:10])}")
    missing = storage.clips_exist(ids)
    if missing:
        raise HTTPException(422, f"clips: no clip with id {', '.join(missing[:10])}"
                                 f"{' (and more)' if len(missing) > 10 else ''}")
    return [c.model_dump() for c in clips]


@router.get("", response_model=list[Dataset])
def list_datasets(storage: StorageDep) -> list[Dataset]:
    return [Dataset.of(r) for r in storage.list_datasets()]


@router.post("", status_code=201, response_model=Dataset, responses=errors(401, 422))
def create_dataset(body: DatasetIn, storage: StorageDep) -> Dataset:
    clips = _check_clips(storage, body.clips)
    return Dataset.of(storage.get_dataset(storage.create_dataset(body.name.strip(), clips)))


@router.get("/{dataset_id}", response_model=Dataset, responses=errors(404))
def get_dataset(dataset_id: str, storage: StorageDep) -> Dataset:
    return Dataset.of(storage.get_dataset(dataset_id))


@router.put("/{dataset_id}", response_model=Dataset, responses=errors(401, 404, 422),
            summary="Rename and/or replace the clip list (each clip with its split)")
def update_dataset(dataset_id: str, body: DatasetUpdate, storage: StorageDep) -> Dataset:
    storage.get_dataset(dataset_id)
    clips = _check_clips(storage, body.clips) if body.clips is not None else None
    return Dataset.of(storage.replace_dataset(dataset_id, body.name.strip() if body.name else None, clips))


@router.delete("/{dataset_id}", status_code=204, responses=errors(401, 404),
               summary="Delete the dataset (its clips stay)")
def delete_dataset(dataset_id: str, storage: StorageDep) -> Response:
    storage.delete_dataset(dataset_id)
    return Response(status_code=204)


def _resolve_import_path(settings: Settings, raw: str) -> Path:
    """The folder (or archive) to import. Whether a path exists is said only inside the import folders."""
    roots = []
    for r in settings.import_dirs:
        try:
            roots.append(Path(r).expanduser().resolve())
        except (OSError, RuntimeError, ValueError):
            pass
    if "\x00" in raw:
        raise HTTPException(422, "path: must not contain a NUL character")
    p = Path(raw).expanduser()
    if not p.is_absolute():
        p = settings.data_dir / "import" / p
    try:
        p = p.resolve()
    except (OSError, RuntimeError, ValueError):
        p = None
    if p is None or not any(p == r or r in p.parents for r in roots):
        raise HTTPException(403, f"path {raw!r} is outside the folders this server may import from: copy the "
                                 f"files under DATA_DIR/import (a relative path is looked up there) or add the "
                                 f"folder to GESTURE_IMPORT_ROOTS")
    try:
        exists = p.exists()
    except OSError:  # a name too long for the file system
        exists = False
    if not exists:
        raise HTTPException(404, f"path {raw!r} does not exist in the import folders")
    return p


def _detect_format(p: Path) -> str:
    from gesturelets.recognition.datasets import PKU_TAKE

    if p.is_file():
        n = p.name.lower()
        if ".tar" in n and "pku" in n:
            return "pku-mmd"
        if n.endswith((".tar.gz", ".tgz", ".tar")):
            return "msr-action3d"
        if n.endswith(".json"):
            return "skeleton-sequence"
        raise HTTPException(422, f"{p.name}: give a folder of skeleton files (or an MSR Action3D .tar.gz, "
                                 f"a PKU-MMD .tar.xz)")
    seen = {"msr-action3d": 0, "ntu": 0, "pku-mmd": 0, "openpose-json": 0, "skeleton-sequence": 0}
    for i, f in enumerate(p.rglob("*")):
        if i > 20000:
            break
        n = f.name.lower()
        if n.endswith("_skeleton.txt"):
            seen["msr-action3d"] += 1
        elif PKU_TAKE.search(f.name) and "label" in f.parent.name.lower():
            seen["pku-mmd"] += 1
        elif n.endswith(".skeleton"):
            seen["ntu"] += 1
        elif n.endswith("_keypoints.json"):
            seen["openpose-json"] += 1
        elif n.endswith(".json"):
            seen["skeleton-sequence"] += 1
    best = max(seen, key=seen.get)
    if not seen[best]:
        raise HTTPException(422, f"{p}: no skeleton files found (skeleton-sequence .json, NTU .skeleton, "
                                 f"MSR *_skeleton.txt, PKU-MMD NNNN-V.txt beside a label folder or OpenPose "
                                 f"*_keypoints.json)")
    return best


def _split(items: list[dict], how: str, test_fraction: float, seed: int) -> list[str]:
    subjects = [it.get("subject") for it in items]
    if how == "cross-subject" and all(s is not None for s in subjects) and len(set(map(str, subjects))) >= 2:
        uniq = sorted(set(subjects), key=lambda s: (not isinstance(s, (int, float)), s if isinstance(s, (int, float)) else str(s)))
        test = {str(s) for s in uniq[1::2]}
        return ["test" if str(s) in test else "train" for s in subjects]
    rng = random.Random(seed)
    order = list(range(len(items)))
    rng.shuffle(order)
    n_test = int(round(test_fraction * len(items)))
    test = set(order[:n_test])
    return ["test" if i in test else "train" for i in range(len(items))]


@router.post("/import", status_code=202, response_model=DatasetImportStarted,
             responses=errors(401, 403, 404, 422),
             summary="Import a server folder of skeleton files as clips + a dataset (background job; its result "
                     "holds dataset_id)")
def import_dataset(body: DatasetImport, settings: SettingsDep, storage: StorageDep, jobs: JobsDep) -> DatasetImportStarted:
    path = _resolve_import_path(settings, body.path)
    fmt = _detect_format(path) if body.format == "auto" else body.format
    spec = str(path) if fmt == "skeleton-sequence" else f"{fmt}:{path}"
    name = body.name or path.name
    dataset_id = new_id("d")
    job_id = storage.create_job("extract", {"import": str(path), "format": fmt, "dataset_id": dataset_id},
                                target_id=dataset_id, message=f"importing {path.name}")
    work = storage.new_tmp_dir("import-")

    def on_done(result: dict) -> dict:
        items = result["items"]
        splits = _split(items, body.split, body.test_fraction, body.seed)
        moved = []
        try:
            clip_rows = []
            for it, split in zip(items, splits):
                clip_id = new_id("c")
                d = storage.clip_dir(clip_id)
                d.mkdir(parents=True)
                os.replace(work / it["dir"] / "skeletons.json", d / "skeletons.json")
                moved.append(d)
                clip_rows.append((clip_id, it, split))
            with storage.tx() as c:
                for clip_id, it, split in clip_rows:
                    summary = it["summary"]
                    storage.insert_ready_clip(c, clip_id, it["name"], summary, summary.get("segments", []),
                                              meta={"subject": it.get("subject"), "imported_from": str(path)},
                                              upload_format=fmt, job_id=job_id)
                storage.create_dataset(name, [{"clip_id": cid, "split": s} for cid, _, s in clip_rows], c=c,
                                       dataset_id=dataset_id)
        except BaseException:
            for d in moved:
                shutil.rmtree(d, ignore_errors=True)
            raise
        finally:
            shutil.rmtree(work, ignore_errors=True)
        return {"dataset_id": dataset_id, "clips": len(items), "test": splits.count("test"), "format": fmt}

    def on_fail(state: str, error: str) -> None:
        shutil.rmtree(work, ignore_errors=True)

    jobs.submit(JobSpec(job_id=job_id, task="import", what=f"importing {path}", payload={
        "spec": spec, "path": str(path), "out_dir": str(work)}, on_done=on_done, on_fail=on_fail))
    return DatasetImportStarted(job=Job.of(storage.get_job(job_id)))
