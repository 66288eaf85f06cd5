"""Request and response models of the REST API (separate from the storage records they are made
from: ``Model.of(record)``)."""
from __future__ import annotations

from dataclasses import asdict
from datetime import datetime, timezone
from typing import TYPE_CHECKING, Any, Literal

from pydantic import BaseModel, ConfigDict, Field, field_validator

if TYPE_CHECKING:
    from gesturelets.app.storage import (ClipRecord, DatasetRecord, EvaluationRecord, EventRecord, JobRecord,
                                         ModelRecord)

JobKind = Literal["extract", "train", "evaluate"]
JobState = Literal["queued", "running", "succeeded", "failed", "cancelled"]
ClipState = Literal["pending", "extracting", "ready", "failed"]
Split = Literal["train", "test"]
Label = Field(min_length=1, max_length=100, pattern=r"\S")
#: a random seed: numpy takes 0 .. 2**32 - 1
SEED_MAX = 2 ** 32 - 1


def _stripped(v: str | None) -> str | None:
    if isinstance(v, str):
        v = v.strip()
        if not v:
            raise ValueError("must not be blank")
    return v


def _name(default: Any = ..., what: str = "name") -> Any:
    """A display name: 1-200 characters, not all spaces (stored without the spaces around it)."""
    return Field(default, min_length=1, max_length=200, description=f"{what} (not blank; spaces around it are "
                                                                       f"dropped)")


def ts(v: float | None) -> datetime | None:
    return None if v is None else datetime.fromtimestamp(v, tz=timezone.utc)


class Error(BaseModel):
    detail: str = Field(description="what went wrong, in words a person can act on")


class Health(BaseModel):
    status: Literal["ok"] = "ok"
    active_model_id: str | None
    jobs_running: int
    jobs_queued: int


class Info(BaseModel):
    name: str = "gesturelets"
    version: str
    auth_required: bool
    pose_model: str
    active_model_id: str | None
    active_model_name: str | None
    max_upload_bytes: int
    video_extensions: list[str]
    skeleton_formats: dict[str, str]
    default_labels: list[str]
    streaming: bool


class TrackSpan(BaseModel):
    id: int
    start: int
    end: int


class Job(BaseModel):
    id: str
    kind: JobKind
    state: JobState
    progress: float = Field(ge=0, le=1)
    message: str
    error: str | None
    result: dict[str, Any] | None
    target_id: str | None = Field(None, description="the clip, evaluation or model the job works on")
    created_at: datetime
    updated_at: datetime

    @classmethod
    def of(cls, job: JobRecord) -> "Job":
        return cls(id=job.id, kind=job.kind, state=job.state, progress=min(max(job.progress, 0.0), 1.0),
                   message=job.message or "", error=job.error, result=job.result,
                   target_id=job.target_id, created_at=ts(job.created_at), updated_at=ts(job.updated_at))


class Clip(BaseModel):
    id: str
    name: str
    kind: Literal["video", "skeletons"]
    state: ClipState
    progress: float = Field(ge=0, le=1)
    error: str | None
    frames: int | None
    fps: float | None
    width: int | None
    height: int | None
    joint_set: str | None
    tracks: list[TrackSpan]
    has_video: bool
    segments: int = Field(0, description="number of labelled segments")
    fully_labelled: bool = Field(False, description="every gesture in the clip is labelled: its unlabelled time "
                                                    "counts as negative in training and evaluation")
    job_id: str | None
    created_at: datetime

    @classmethod
    def of(cls, clip: ClipRecord) -> "Clip":
        return cls(id=clip.id, name=clip.name, kind=clip.kind, state=clip.state,
                   progress=min(max(clip.progress or 0.0, 0.0), 1.0), error=clip.error, frames=clip.frames,
                   fps=clip.fps, width=clip.width, height=clip.height, joint_set=clip.joint_set,
                   tracks=clip.tracks or [], has_video=clip.has_video, segments=len(clip.segments or []),
                   fully_labelled=clip.fully_labelled, job_id=clip.job_id, created_at=ts(clip.created_at))


class MediaLink(BaseModel):
    url: str = Field(description="path with ?exp=&sig=: plays without the token until expires_at")
    expires_at: datetime


class ClipUpload(BaseModel):
    clip: Clip
    job: Job


class SegmentModel(BaseModel):
    model_config = ConfigDict(extra="forbid")
    track: int = Field(ge=0, le=2 ** 31)
    label: str = Label
    start: int = Field(ge=0, le=2 ** 31, description="first frame (absolute, inclusive)")
    end: int = Field(ge=0, le=2 ** 31, description="frame after the last one (absolute, exclusive)")

    @field_validator("label")
    @classmethod
    def _strip(cls, v: str) -> str:
        return v.strip()


class Labels(BaseModel):
    model_config = ConfigDict(extra="forbid")
    segments: list[SegmentModel] = Field(max_length=100_000)


class FullyLabelled(BaseModel):
    model_config = ConfigDict(extra="forbid")
    fully_labelled: bool = Field(description="true: every gesture in the clip is labelled, so its time outside "
                                             "the segments (other motion, idling, other people) is negative "
                                             "material for training and evaluation")


class DatasetClip(BaseModel):
    model_config = ConfigDict(extra="forbid")
    clip_id: str = Field(min_length=1, max_length=64)
    split: Split = "train"


class DatasetIn(BaseModel):
    model_config = ConfigDict(extra="forbid")
    name: str = _name(what="the dataset's name")
    clips: list[DatasetClip] = Field(default_factory=list, max_length=100_000)

    _strip = field_validator("name")(_stripped)


class DatasetUpdate(BaseModel):
    model_config = ConfigDict(extra="forbid")
    name: str | None = _name(None, what="the dataset's new name")
    clips: list[DatasetClip] | None = Field(None, max_length=100_000)

    _strip = field_validator("name")(_stripped)


class Dataset(BaseModel):
    id: str
    name: str
    clips: list[DatasetClip]
    created_at: datetime
    updated_at: datetime

    @classmethod
    def of(cls, dataset: DatasetRecord) -> "Dataset":
        return cls(id=dataset.id, name=dataset.name,
                   clips=[DatasetClip(clip_id=c.clip_id, split=c.split) for c in dataset.clips],
                   created_at=ts(dataset.created_at), updated_at=ts(dataset.updated_at))


class DatasetImport(BaseModel):
    model_config = ConfigDict(extra="forbid")
    path: str = Field(min_length=1, max_length=4096,
                      description="a folder (or an MSR Action3D .tar.gz, a PKU-MMD .tar.xz) on the server, under "
                                  "DATA_DIR/import or GESTURE_IMPORT_ROOTS")
    name: str | None = _name(None, what="the dataset's name (default: the folder's)")
    format: Literal["auto", "skeleton-sequence", "msr-action3d", "ntu", "pku-mmd", "openpose-json"] = "auto"
    split: Literal["cross-subject", "random"] = Field(
        "cross-subject", description="cross-subject: every second subject is test (falls back to random when "
                                     "subjects are unknown); random: test_fraction of the clips")
    test_fraction: float = Field(0.3, ge=0, le=1)
    seed: int = Field(0, ge=0, le=SEED_MAX)

    _strip = field_validator("name")(_stripped)


class DatasetImportStarted(BaseModel):
    job: Job


class TrainingIn(BaseModel):
    model_config = ConfigDict(extra="forbid")
    dataset_id: str = Field(min_length=1, max_length=64)
    name: str = _name("model", what="the model's name")
    variant: Literal["neutral", "vanilla", "generated"] = "neutral"
    alpha: float = Field(0.8, ge=0, le=100)
    beta: float = Field(0.4, ge=0, le=100)
    gamma: float = Field(1.0, ge=0, le=100)
    codebook_size: int = Field(500, ge=2, le=5000)
    neighbours: int = Field(2, ge=1, le=20)
    weight_factor: float = Field(3.0, gt=0, le=1000)
    arm_weight: float = Field(1.5, ge=0, le=100, description="weight of the arm block (elbows and wrists "
                              "relative to their shoulder); 0 gives the paper's descriptor")
    max_false_rate: float = Field(0.02, ge=0, lt=1, description="the most false-alarm time a gesture may add, "
                                  "over the untuned detector's, for more detected time when the "
                                  "detector is tuned")
    part_histograms: int = Field(3, ge=0, le=20, description="histograms of short stretches of each clip "
                                 "(10-30% of its frames) the detector also trains on, so its frame scores "
                                 "rise over every part of a gesture; 0 trains on whole clips only (the paper)")
    posture_words: int = Field(128, ge=0, le=2000, description="words of a second, small codebook of the "
                               "body's shape alone (the neck over the shoulder width: a bow seen from the "
                               "front); 0 gives the paper's single codebook")
    posture_weight: float = Field(0.15, ge=0, lt=1, description="the share of each frame's vote that goes to its "
                                  "posture words")
    seed: int = Field(0, ge=0, le=SEED_MAX)

    _strip = field_validator("name")(_stripped)


EvaluationProtocol = Literal["recognition", "streams", "continuous"]


class EvaluationIn(BaseModel):
    model_config = ConfigDict(extra="forbid")
    model_id: str = Field(min_length=1, max_length=64)
    dataset_id: str = Field(min_length=1, max_length=64)
    protocol: EvaluationProtocol = Field(
        "recognition", description="recognition: each test segment classified alone; streams: the paper's protocol "
                                   "(test segments joined at random, `repeats` times); continuous: each test clip's "
                                   "labelled tracks run as recorded, time outside segments negative")
    repeats: int = Field(10, ge=1, le=1000)
    seed: int = Field(0, ge=0, le=SEED_MAX)


class Evaluation(BaseModel):
    id: str
    model_id: str
    dataset_id: str
    protocol: EvaluationProtocol
    state: JobState
    progress: float
    error: str | None
    job_id: str
    params: dict[str, Any]
    result: dict[str, Any] | None = Field(
        None, description="recognition: accuracy, per_class, confusion {labels, matrix}; streams and continuous: "
                          "per_class Ward rates (tpr, uer, usr, fr, dr, tnr, oer, osr, mr, ir), latency_s, events, "
                          "intervals (95 % bootstrap intervals of each tpr and tnr and of false_alarms_per_min), "
                          "table (Annex 1 text)")
    created_at: datetime

    @classmethod
    def of(cls, ev: EvaluationRecord) -> "Evaluation":
        return cls(id=ev.id, model_id=ev.model_id, dataset_id=ev.dataset_id, protocol=ev.protocol,
                   state=ev.state, progress=min(max(ev.progress, 0.0), 1.0), error=ev.error,
                   job_id=ev.job_id, params=ev.params or {}, result=ev.result,
                   created_at=ts(ev.created_at))


class Model(BaseModel):
    id: str
    name: str
    origin: Literal["default", "trained", "imported"]
    active: bool
    labels: list[str]
    joint_set: str | None
    params: dict[str, Any]
    summary: dict[str, Any]
    metrics: dict[str, Any]
    dataset_id: str | None
    job_id: str | None
    created_at: datetime

    @classmethod
    def of(cls, model: ModelRecord) -> "Model":
        return cls(id=model.id, name=model.name, origin=model.origin, active=model.active,
                   labels=[str(x) for x in model.labels or []], joint_set=model.joint_set,
                   params=model.params or {}, summary=model.summary or {}, metrics=model.metrics or {},
                   dataset_id=model.dataset_id, job_id=model.job_id, created_at=ts(model.created_at))


class Event(BaseModel):
    id: int
    time: datetime
    source: str | None
    model_id: str | None
    track: int
    label: str
    start: int
    end: int
    emitted: int
    score: float | None
    probability: float | None

    @classmethod
    def of(cls, event: EventRecord) -> "Event":
        return cls(**{**asdict(event), "time": ts(event.time)})
