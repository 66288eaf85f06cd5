"""Evaluation jobs (protocols "recognition": trimmed segments -> accuracy + confusion matrix;
"streams": test segments concatenated into long streams -> Ward rates + Annex 1 table; "continuous":
each test clip's labelled tracks as recorded -> the same rates)."""
from __future__ import annotations

from fastapi import APIRouter, HTTPException, Query

from gesturelets.app.deps import JobsDep, StorageDep
from gesturelets.app.jobs import JobSpec
from gesturelets.app.schemas import Evaluation, EvaluationIn, Job
from gesturelets.app.routers.common import PROTECTED, errors
from gesturelets.app.routers.training import labelled_clips

router = APIRouter(prefix="/api/evaluations", tags=["evaluations"], **PROTECTED)


@router.post("", status_code=202, response_model=Job, responses=errors(401, 404, 409, 422),
             summary="Evaluate a model on the dataset's test split (the job's target_id is the evaluation id)")
def start_evaluation(body: EvaluationIn, storage: StorageDep, jobs: JobsDep) -> Job:
    storage.get_model(body.model_id)
    dataset = storage.get_dataset(body.dataset_id)
    clips = labelled_clips(storage, dataset, "test")
    check_shared_labels(storage, body.model_id, dataset.id, clips)
    params = {"repeats": body.repeats, "seed": body.seed}
    ev, job = storage.create_evaluation_with_job(body.model_id, dataset.id, body.protocol, params, {
        "model_id": body.model_id, "dataset_id": dataset.id, "protocol": body.protocol, **params})
    ev_id = ev.id

    def on_done(result: dict) -> dict:
        storage.set_evaluation_result(ev_id, result)
        try:
            model = storage.get_model(body.model_id)
            metrics = dict(model.metrics or {})
            summary = {"evaluation_id": ev_id, "dataset_id": dataset.id}
            if body.protocol == "recognition":
                summary["accuracy"] = result.get("accuracy")
            else:
                summary["latency_s"] = result.get("latency_s")
            metrics[body.protocol] = summary
            storage.update_model_metrics(body.model_id, metrics)
        except KeyError:
            pass  # the model was deleted meanwhile
        return {"evaluation_id": ev_id}

    jobs.submit(JobSpec(job_id=job.id, task="evaluate", what="evaluating", payload={
        "model_dir": str(storage.model_dir(body.model_id)), "clips": clips, "protocol": body.protocol, **params},
        on_done=on_done))
    return Job.of(job)


def check_shared_labels(storage, model_id: str, dataset_id: str, clips: list[dict]) -> None:
    """422 before any job starts when the test split shares no gesture with the model (the job would
    fail with the same message)."""
    from gesturelets.recognition.evaluation import check_labels
    from gesturelets.recognition.model_io import ModelFormatError, load_model

    try:
        model = load_model(storage.model_dir(model_id))
    except (ModelFormatError, FileNotFoundError):
        return  # the job says what is wrong with the model's files
    try:
        check_labels(model, [s["label"] for c in clips for s in c["segments"]],
                     negative_time=any(c.get("fully_labelled") for c in clips))
    except ValueError as e:
        raise HTTPException(422, f"dataset {dataset_id}'s test split: {e}") from None


@router.get("", response_model=list[Evaluation])
def list_evaluations(storage: StorageDep, model_id: str | None = Query(None, max_length=64),
                     dataset_id: str | None = Query(None, max_length=64)) -> list[Evaluation]:
    return [Evaluation.of(r) for r in storage.list_evaluations(model_id, dataset_id)]


@router.get("/{evaluation_id}", response_model=Evaluation, responses=errors(404))
def get_evaluation(evaluation_id: str, storage: StorageDep) -> Evaluation:
    return Evaluation.of(storage.get_evaluation(evaluation_id))
