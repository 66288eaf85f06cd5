"""Health (open: a load balancer or a robot's supervisor asks it), info and Prometheus metrics (behind the
token unless GESTURE_METRICS_PUBLIC)."""
from __future__ import annotations

from fastapi import APIRouter, Request, Response

from gesturelets.app import metrics
from gesturelets.app.deps import ActiveModelDep, Auth, SettingsDep, StorageDep
from gesturelets.app.jobs import refresh_job_metrics
from gesturelets.app.routers.common import PROTECTED, errors
from gesturelets.app.schemas import Health, Info
from gesturelets.app.worker import SKELETON_FORMATS, VIDEO_EXTENSIONS

router = APIRouter(tags=["health"])
DEFAULT_LABELS = ["bowing", "clapping", "drinking", "jumping", "waving", "neutral"]


@router.get("/healthz", response_model=Health, summary="200 once the service is ready")
def healthz(storage: StorageDep, active: ActiveModelDep) -> Health:
    counts = {state: 0 for state in ("queued", "running")}
    for _, state, n in storage.job_counts():
        if state in counts:
            counts[state] += n
    return Health(active_model_id=active.model_id, jobs_running=counts["running"],
                  jobs_queued=counts["queued"])


@router.get("/api/info", response_model=Info, **PROTECTED)
def info(request: Request, settings: SettingsDep, active: ActiveModelDep) -> Info:
    from importlib.metadata import PackageNotFoundError, version
    try:
        ver = version("gesturelets")
    except PackageNotFoundError:
        ver = "0"
    cur = active.current
    from gesturelets.inference.models import pose_joint_set

    return Info(version=ver, auth_required=settings.auth_required, pose_model=settings.pose_model,
                live_joint_set=pose_joint_set(settings.pose_model),
                active_model_id=cur.model_id if cur else None, active_model_name=cur.name if cur else None,
                max_upload_bytes=settings.max_upload_bytes, video_extensions=list(VIDEO_EXTENSIONS),
                skeleton_formats=SKELETON_FORMATS, default_labels=DEFAULT_LABELS,
                streaming=bool(getattr(request.app.state, "streaming_enabled", False)))


@router.get("/metrics", response_class=Response, dependencies=[Auth], responses={**errors(401, 429), 200: {
            "description": "Prometheus text format", "content": {"text/plain": {}}}},
            summary="Prometheus metrics (needs the token unless the server has GESTURE_METRICS_PUBLIC)")
def prometheus(storage: StorageDep) -> Response:
    refresh_job_metrics(storage)
    return Response(metrics.render(), media_type=metrics.CONTENT_TYPE)
