"""The per-stream work: one :class:`FrameProcessor` per stream (a tablet connection or a
server-side source) turns each frame (a JPEG/PNG, a decoded image, or the tablet's own skeletons)
into a ``result`` message: pose model, tracker, and the stream's :class:`~gesturelets.recognition.live.LiveDetector`.
It runs on the service's pose workers (:mod:`.scheduler`), one call at a time per processor."""
from __future__ import annotations

import time
from dataclasses import dataclass
from typing import TYPE_CHECKING, Literal

import numpy as np

from gesturelets.app.streaming.frames import decode_frame
from gesturelets.app.streaming.protocol import SkeletonsMessage, keypoints_from_json, person_to_json

if TYPE_CHECKING:
    from gesturelets.app.streaming.service import StreamService
    from gesturelets.inference.fisheye import Undistorter
    from gesturelets.inference.models import PoseModel
    from gesturelets.inference.pipeline import PosePipeline
    from gesturelets.inference.tracker import Tracker
    from gesturelets.inference.types import TrackedPerson
    from gesturelets.recognition.model_io import GestureModel


@dataclass
class StreamConfig:
    """A validated, resolved stream configuration."""

    pose_model: str
    model_id: str | None = None  # pinned gesture model; None = follow the active model
    gestures: list[str] | None = None
    # None: the model's own (its live_defaults)
    min_probability: float | None = None
    min_probabilities: dict[str, float] | None = None  # per gesture, over min_probability
    refractory_s: float | None = None


@dataclass
class WorkItem:
    kind: Literal["image", "skeletons", "decoded"]
    frame_id: int | str
    timestamp: float | None
    received: float  # time.perf_counter() at arrival
    data: bytes | SkeletonsMessage | np.ndarray | None = None  # by kind: bytes, SkeletonsMessage, np.ndarray
    scale: tuple[float, float] = (1.0, 1.0)  # decoded: original pixels per image pixel (x, y)


@dataclass
class GestureRef:
    """The gesture model a stream detects with, and which version of it."""

    model_id: str | None
    name: str | None
    model: GestureModel | None
    version: int | str


class FrameProcessor:
    """Pose pipeline + tracker + online detector of ONE stream. Not thread-safe by design: the owner
    runs one :meth:`process` at a time (on a pose worker, through its lane)."""

    def __init__(self, service: StreamService, config: StreamConfig, undistorter: Undistorter | None = None,
                 origin: str = "stream") -> None:
        from gesturelets.recognition.live import LiveDetector

        self.service = service
        self.origin = origin
        self.undistorter = undistorter
        self._config = config
        self._wanted: StreamConfig | None = None
        self._pose_name: str | None = None
        self.pose_model: PoseModel | None = None
        self.pipeline: PosePipeline | None = None
        self.tracker: Tracker | None = None
        self._skeleton_tracker: Tracker | None = None
        self._skeleton_joint_set: str | None = None
        self._gesture: GestureRef | None = None
        # what the detector was built for: (model id and version, gestures, min probability)
        self._gesture_key: tuple | None = None
        self.frame_index = 0
        self.warnings: list[str] = []  # to send to the client (drained by the owner)
        self.live: LiveDetector = LiveDetector(warn=self.warnings.append)
        self._deferred = False  # the detector waits for the kernels' warm-up

    # -- configuration ------------------------------------------------------------------------
    def request_config(self, config: StreamConfig) -> None:
        """Apply ``config`` at the next frame (called from the event loop)."""
        self._wanted = config

    @property
    def config(self) -> StreamConfig:
        return self._wanted or self._config

    @property
    def gesture(self) -> GestureRef | None:
        return self._gesture

    def _ensure_pose(self) -> None:
        if self._pose_name == self._config.pose_model and self.pipeline is not None:
            return
        from gesturelets.inference.pipeline import PosePipeline
        from gesturelets.inference.tracker import Tracker

        model = self.service.pose_model(self._config.pose_model)
        self.pose_model = model
        self.tracker = Tracker(joint_set=model.joint_set)
        self.pipeline = PosePipeline(model, self.tracker, self.undistorter)
        self._pose_name = self._config.pose_model
        self.live.reset()  # a new tracker: its ids start again

    def _ensure_detector(self) -> bool:
        """(Re)build the online detector if the config or the active model changed; True if it did."""
        ref = self.service.gesture_model(self._config.model_id)
        gestures = None if self._config.gestures is None else tuple(self._config.gestures)
        per = None if self._config.min_probabilities is None else tuple(sorted(self._config.min_probabilities.items()))
        key = (None if ref is None else (ref.model_id, ref.version), gestures, self._config.min_probability, per,
               self._config.refractory_s)
        if key == self._gesture_key:
            return False
        from gesturelets.recognition.live import model_labels
        from gesturelets.recognition.online import warming_up

        if self.live.detector is None and ref is not None and warming_up():
            # the service is compiling the detector's kernels (the first start after an install):
            # skeletons flow meanwhile, gestures are detected from the frame it is done
            if not self._deferred:
                self._deferred = True
                self.warnings.append("gesture detection starts in a few seconds: the online detector is "
                                     "being compiled (once after an installation); skeletons are sent meanwhile")
            return False
        deferred, self._deferred = self._deferred, False
        changed = not deferred  # detection starting late is not a model switch
        self._gesture_key = key
        self._gesture = ref
        model = None if ref is None else ref.model
        labels = self._config.gestures
        if model is not None and labels is not None:
            # the gestures of interest were checked against the model of the time: the one it follows
            # now may lack some
            known = set(model_labels(model))
            kept = [g for g in labels if g in known]
            if len(kept) < len(labels):
                self.warnings.append(f"model {ref.model_id} does not know "
                                     f"{', '.join(sorted(set(labels) - known))}; detecting "
                                     f"{', '.join(kept) if kept else 'nothing'}")
            labels = kept
        self.live.set_model(model, labels, self._config.min_probability, self._config.min_probabilities,
                            self._config.refractory_s)
        return changed

    def prepare(self) -> bool:
        """Apply a requested config, load what it needs; True if the gesture model changed."""
        if self._wanted is not None:
            self._config, self._wanted = self._wanted, None
        self._ensure_pose()
        return self._ensure_detector()

    # -- frames ---------------------------------------------------------------------------------
    def process(self, item: WorkItem, crowded: bool = False) -> tuple[dict, bool]:
        """Process one frame; return (result message, gesture model changed before it). ``crowded``:
        frames of other streams wait for a worker, so the pose network keeps to its share of the cores."""
        start = time.perf_counter()
        changed = self.prepare()
        index = self.frame_index
        if item.kind == "skeletons":
            people, width, height, joint_set = self._track_skeletons(item.data, index)
            tracker = self._skeleton_tracker
            sx = sy = 1.0
        else:
            if item.kind == "image":
                image, (width, height) = decode_frame(item.data, tuple(self.pose_model.size),
                                                      self.service.settings.max_frame_pixels)
                sx, sy = width / image.shape[1], height / image.shape[0]
            else:
                image = item.data
                sx, sy = item.scale
                width, height = round(image.shape[1] * sx), round(image.shape[0] * sy)
            # the same network in a session with the threads this frame may use (the tracker is the stream's)
            self.pipeline.model = self.service.pose_model(self._config.pose_model, crowded)
            people = self.pipeline.process(image, index)
            joint_set = self.pose_model.joint_set
            tracker = self.tracker
        self.frame_index += 1
        # the refractory time's clock: the frame's own time (the client's, a file's position), else arrival
        events = self._detect(index, people, joint_set, list(tracker.ended),
                              item.timestamp if item.timestamp is not None else item.received)
        done = time.perf_counter()
        result = {
            "type": "result",
            "frame_id": item.frame_id,
            "frame_index": index,
            "timestamp": item.timestamp,
            "server_ms": round((done - start) * 1000.0, 2),
            "queue_ms": round((start - item.received) * 1000.0, 2),
            "width": int(width) if width else None,
            "height": int(height) if height else None,
            "joint_set": joint_set,
            "people": [person_to_json(tp.track_id, tp.person, sx, sy) for tp in people],
            "events": events,
            "model": self._gesture.model_id if self._gesture else None,
        }
        return result, changed

    def _track_skeletons(self, msg: SkeletonsMessage, index: int) -> tuple[list[TrackedPerson], int | None,
                                                                            int | None, str]:
        from gesturelets.inference.tracker import Tracker
        from gesturelets.inference.types import Person
        from gesturelets.skeletons.joints import get_joint_set

        js = get_joint_set(msg.joint_set)
        if self._skeleton_tracker is None or self._skeleton_joint_set != js.name:
            self._skeleton_tracker = Tracker(joint_set=js.name)
            self._skeleton_joint_set = js.name
            self.live.reset()  # a new tracker: its ids start again
        people = []
        for p in msg.people:
            kp = keypoints_from_json(p.keypoints, js.size)
            seen = kp[:, 2] > 0
            if p.box is not None and len(p.box) == 4:
                box = tuple(float(v) for v in p.box)
            elif seen.any():
                xs, ys = kp[seen, 0], kp[seen, 1]
                box = (float(xs.min()), float(ys.min()), float(xs.max()), float(ys.max()))
            else:
                continue
            score = float(p.score) if p.score is not None else float(kp[seen, 2].mean()) if seen.any() else 0.0
            people.append(Person(keypoints=kp, box=box, score=score))
        tracked = self._skeleton_tracker.update(people, index)
        return tracked, msg.width, msg.height, js.name

    def _detect(self, index: int, people: list[TrackedPerson], joint_set: str, ended: list[int],
                time_s: float | None = None) -> list[dict]:
        poses = {int(tp.track_id): np.asarray(tp.person.keypoints, dtype=np.float32) for tp in people}
        return [d.to_dict() for d in self.live.update(index, poses, joint_set, ended, time=time_s)]
