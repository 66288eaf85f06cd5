"""Training jobs: train a gesture model on a dataset's train split (result: {"model_id"})."""
from __future__ import annotations

import os
import shutil

from fastapi import APIRouter, HTTPException

from gesturelets.app.deps import JobsDep, StorageDep
from gesturelets.app.jobs import JobSpec
from gesturelets.app.schemas import Job, TrainingIn
from gesturelets.app.storage import DatasetRecord, Storage, new_id
from gesturelets.app.routers.common import PROTECTED, errors

router = APIRouter(prefix="/api/training", tags=["training"], **PROTECTED)


def labelled_clips(storage: Storage, dataset: DatasetRecord, split: str) -> list[dict]:
    """[{path, segments, fully_labelled}] of the dataset's ready clips of one split that are labelled or
    marked fully labelled (one without segments is all negative time) (a worker's payload)."""
    out, unready, unlabelled = [], [], []
    for entry in dataset.clips:
        if entry.split != split:
            continue
        clip = storage.get_clip(entry.clip_id)
        if clip.state != "ready":
            unready.append(clip.id)
        elif not clip.segments and not clip.fully_labelled:
            unlabelled.append(clip.id)
        else:
            out.append({"clip_id": clip.id, "path": str(storage.clip_dir(clip.id) / "skeletons.json"),
                        "segments": clip.segments, "fully_labelled": clip.fully_labelled})
    if unready:
        raise HTTPException(409, f"dataset {dataset.id}: {split} clips not ready yet: {', '.join(unready[:10])}; "
                                 f"wait for their extraction jobs (or remove failed ones from the dataset)")
    if not out:
        why = f" ({len(unlabelled)} {split} clips have no labels: label their segments first)" if unlabelled else ""
        raise HTTPException(422, f"dataset {dataset.id} has no labelled {split} clips{why}")
    return out


@router.post("", status_code=202, response_model=Job, responses=errors(401, 404, 409, 422),
             summary="Train a model on the dataset's train split")
def start_training(body: TrainingIn, storage: StorageDep, jobs: JobsDep) -> Job:
    dataset = storage.get_dataset(body.dataset_id)
    clips = labelled_clips(storage, dataset, "train")
    labels = sorted({s["label"] for c in clips for s in c["segments"]})
    # a fully labelled clip's unlabelled time is neutral material: one gesture and it make two classes
    kinds = set(labels) | ({"neutral"} if any(c["fully_labelled"] for c in clips) else set())
    if len(kinds) < 2:
        raise HTTPException(422, f"dataset {dataset.id}: training needs at least two labels in the train split "
                                 f"(or one and a clip marked fully labelled), found {labels}")
    params = body.model_dump(exclude={"dataset_id", "name"})
    model_id = new_id("m")
    job_id = storage.create_job("train", {"dataset_id": dataset.id, "name": body.name, "params": params,
                                          "model_id": model_id}, target_id=model_id,
                                message=f"training {body.name!r} on {len(clips)} clips")
    work = storage.new_tmp_dir(f"train-{model_id}-")

    def on_done(result: dict) -> dict:
        dest = storage.model_dir(model_id)
        try:
            os.replace(result["model_dir"], dest)
            info = dict(result.get("info") or {})
            info.setdefault("params", params)
            info.setdefault("labels", labels)
            storage.insert_model(model_id, body.name, "trained", info, dataset_id=dataset.id, job_id=job_id)
        except BaseException:
            shutil.rmtree(dest, ignore_errors=True)
            raise
        finally:
            shutil.rmtree(work, ignore_errors=True)
        return {"model_id": model_id}

    def on_fail(state: str, error: str) -> None:
        shutil.rmtree(work, ignore_errors=True)

    jobs.submit(JobSpec(job_id=job_id, task="train", what="training", payload={
        "clips": clips, "params": params, "name": body.name, "out_dir": str(work / "model")}, on_done=on_done, on_fail=on_fail))
    return Job.of(storage.get_job(job_id))
