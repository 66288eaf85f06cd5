"""Live streaming: the tablet's ``/ws/stream`` sessions and the server-side sources with viewers.

One :class:`StreamService` per app (``app.state.streaming``, made on first use by
:func:`get_stream_service`) owns

- the pose workers (a :class:`FrameScheduler`: ``GESTURE_STREAM_WORKERS`` threads, default one per
  core) where all per-frame work runs (JPEG/PNG decode, pose inference, tracking, the online gesture
  detector), so the event loop only moves bytes and frames of several streams run at once
  (onnxruntime and OpenCV release the GIL); a small pool for the other blocking work;
- the pose models, shared by every stream (an onnxruntime session may be run from several threads
  at once): one session per name with the default intra-op threads, and one with a worker's share of
  the cores for the frames that start while others wait for a worker;
- the :class:`SourceManager` of server-side sources (webcam, RTSP/HTTP, video file).

Each stream (a tablet connection or a server-side source) has its own :class:`FrameProcessor`: a
pose pipeline with its own tracker and its own online detector. Frames go through a
:class:`LatestSlot`: a frame that arrives while the previous one is being processed waits in the
slot, and a newer frame replaces it (the replaced frame is counted as dropped and reported in each
result), so latency stays bounded by one frame of processing however slow the machine is. The
scheduler goes round the streams whose slot holds a frame and takes that frame when a worker is
free (the newest one then), one frame of a stream at a time, in order.

The gesture model follows the app's active model (``app.state.active_model``) unless a stream
pinned one in its ``hello``; a switch takes effect at the next frame and no stream is dropped.
The protocol is documented in ``openapi/websocket.md``.

Modules, one role each: :mod:`.protocol` (message schemas, close codes, keypoints as JSON),
:mod:`.frames` (frame decoding), :mod:`.slot` (latest frame wins), :mod:`.scheduler` (the pose
workers and the order frames run in), :mod:`.processor` (a stream's frames -> results),
:mod:`.session` (``/ws/stream`` connections), :mod:`.sources` (server-side sources and their
viewers), :mod:`.service` (the app-wide service).
"""
from gesturelets.app.streaming.frames import FrameDecodeError, decode_frame, jpeg_size
from gesturelets.app.streaming.processor import FrameProcessor, GestureRef, StreamConfig, WorkItem
from gesturelets.app.streaming.protocol import (CLOSE_GOING_AWAY, CLOSE_NOT_FOUND, CLOSE_UNAUTHORIZED, FrameHeader,
                                                HelloMessage, SkeletonPerson, SkeletonsMessage, keypoints_from_json,
                                                keypoints_to_json)
from gesturelets.app.streaming.scheduler import FrameScheduler, Lane, Processed
from gesturelets.app.streaming.service import StreamService, get_stream_service, shutdown_streaming
from gesturelets.app.streaming.session import Sender, StreamSession
from gesturelets.app.streaming.slot import LatestSlot
from gesturelets.app.streaming.sources import SourceCreate, SourceInfo, SourceManager, SourceRunner, TooManySources, Viewer

__all__ = ["CLOSE_GOING_AWAY", "CLOSE_NOT_FOUND", "CLOSE_UNAUTHORIZED", "FrameDecodeError", "FrameHeader",
           "FrameProcessor", "FrameScheduler", "GestureRef", "HelloMessage", "Lane", "LatestSlot", "Processed",
           "Sender", "SkeletonPerson", "SkeletonsMessage", "SourceCreate", "SourceInfo", "SourceManager",
           "SourceRunner", "StreamConfig", "StreamService", "StreamSession", "TooManySources", "Viewer", "WorkItem",
           "decode_frame", "get_stream_service", "jpeg_size", "keypoints_from_json", "keypoints_to_json",
           "shutdown_streaming"]
