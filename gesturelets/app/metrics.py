"""Prometheus metric objects of the service: defined once here, imported by whoever updates them.

The streaming side (``app/streaming/``) updates the frame metrics; the job runner keeps the job
gauge current; ``GET /metrics`` renders :data:`REGISTRY` in the Prometheus text format.

Usage from the streaming code::

    from gesturelets.app import metrics
    metrics.FRAMES_PROCESSED.labels(kind="stream").inc()     # kind: "stream" (/ws/stream) | "source"
    metrics.FRAMES_DROPPED.labels(kind="stream").inc(n)
    metrics.FRAME_LATENCY.labels(kind="stream").observe(seconds)   # receive -> result sent
    metrics.ACTIVE_STREAMS.labels(kind="stream").inc() / .dec()   # or "source" / "viewer"
    metrics.GESTURE_EVENTS.labels(label="waving").inc()
    metrics.POSE_WORKER_FRAMES.labels(worker="0").inc()          # by the scheduler, per frame
"""
from __future__ import annotations

from prometheus_client import CollectorRegistry, Counter, Gauge, Histogram, generate_latest
from prometheus_client import CONTENT_TYPE_LATEST

__all__ = [
    "REGISTRY", "CONTENT_TYPE", "FRAMES_PROCESSED", "FRAMES_DROPPED", "FRAME_LATENCY", "ACTIVE_STREAMS",
    "GESTURE_EVENTS", "POSE_WORKER_FRAMES", "JOBS", "HTTP_REQUESTS", "render",
]

#: A registry of our own (not the process-global default), so importing twice or creating many apps in
#: one test process never raises "Duplicated timeseries".
REGISTRY = CollectorRegistry(auto_describe=True)
CONTENT_TYPE = CONTENT_TYPE_LATEST

FRAMES_PROCESSED = Counter(
    "gesturelets_frames_processed_total", "Frames run through pose + tracking + gesture detection.",
    ["kind"], registry=REGISTRY)
FRAMES_DROPPED = Counter(
    "gesturelets_frames_dropped_total", "Frames dropped because a newer frame arrived first (latest frame wins).",
    ["kind"], registry=REGISTRY)
FRAME_LATENCY = Histogram(
    "gesturelets_frame_latency_seconds", "Server time per processed frame, frame received to result sent.",
    ["kind"], registry=REGISTRY,
    buckets=(0.005, 0.01, 0.02, 0.03, 0.05, 0.075, 0.1, 0.15, 0.2, 0.3, 0.5, 1.0, 2.5))
ACTIVE_STREAMS = Gauge(
    "gesturelets_active_streams", "Open streams: tablet WebSockets, server-side sources, viewers.",
    ["kind"], registry=REGISTRY)
GESTURE_EVENTS = Counter(
    "gesturelets_gesture_events_total", "Gesture events emitted by the online detector.", ["label"],
    registry=REGISTRY)
POSE_WORKER_FRAMES = Counter(
    "gesturelets_pose_worker_frames_total", "Frames of streams and sources each pose worker ran (its index).",
    ["worker"], registry=REGISTRY)
JOBS = Gauge(
    "gesturelets_jobs", "Background jobs by kind and state (refreshed at each scrape).", ["kind", "state"],
    registry=REGISTRY)
HTTP_REQUESTS = Counter(
    "gesturelets_http_requests_total", "REST requests answered, by method and status class.",
    ["method", "status"], registry=REGISTRY)


#: process_resident_memory_bytes, process_cpu_seconds_total, ... of the server (the soak test reads RSS
#: from /metrics); added by the streaming helper.
from prometheus_client import ProcessCollector  # noqa: E402

PROCESS = ProcessCollector(registry=REGISTRY)


def render() -> bytes:
    return generate_latest(REGISTRY)


# every series exists from the start (a scrape before the first frame shows zeros, not nothing)
for _kind in ("stream", "source"):
    FRAMES_PROCESSED.labels(kind=_kind)
    FRAMES_DROPPED.labels(kind=_kind)
    FRAME_LATENCY.labels(kind=_kind)
for _kind in ("stream", "source", "viewer"):
    ACTIVE_STREAMS.labels(kind=_kind)
