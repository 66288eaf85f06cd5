"""Frames -> tracked skeletons: (fish-eye undistortion) -> pose model -> tracker.

:class:`PosePipeline` handles one frame at a time (live streams, the service); and
:func:`extract_sequence` runs a whole source into a :class:`SkeletonSequence` with one track per
person (the CLI ``extract`` and the service's clip extraction).
"""
from __future__ import annotations

import logging
from typing import Any, Callable

import cv2
import numpy as np

from gesturelets.skeletons.joints import get_joint_set
from gesturelets.skeletons.sequence_file import SkeletonSequence, Track
from gesturelets.inference.geometry import check_frame, fit_frame
from gesturelets.inference.sources import Frame, FrameSource, SourceError, open_source
from gesturelets.inference.tracker import Tracker, TrackerConfig
from gesturelets.inference.types import Person, TrackedPerson

__all__ = ["PosePipeline", "extract_sequence", "scale_person"]

log = logging.getLogger(__name__)


def scale_person(person: Person, sx: float, sy: float) -> Person:
    """A copy of ``person`` with x multiplied by ``sx`` and y by ``sy`` (keypoints and box)."""
    if sx == 1.0 and sy == 1.0:
        return person
    kp = np.array(person.keypoints, dtype=np.float32, copy=True)
    kp[:, 0] *= sx
    kp[:, 1] *= sy
    x0, y0, x1, y1 = person.box
    return Person(keypoints=kp, box=(x0 * sx, y0 * sy, x1 * sx, y1 * sy), score=person.score)


class PosePipeline:
    """``process(image, frame_index) -> list[TrackedPerson]``, keypoints in pixels of ``image``.

    ``tracker``: a :class:`Tracker` (default: a new one for the model's joint set, with
    ``tracker_config``). ``undistorter``: an :class:`~.fisheye.Undistorter` or None; with one, the
    frame is first shrunk to the model's processing size (once) so the remap runs on the small
    frame, and keypoints are mapped back to ``image`` pixels (of the undistorted view).
    """

    def __init__(self, model: Any, tracker: Tracker | None = None, undistorter: Any = None,
                 tracker_config: TrackerConfig | dict | None = None):
        self.model = model
        self.joint_set = get_joint_set(model.joint_set).name
        self.tracker = tracker if tracker is not None else Tracker(tracker_config, joint_set=self.joint_set)
        self.undistorter = undistorter

    def detect(self, image: np.ndarray) -> list[Person]:
        """Undistort (if configured) and run the pose model; no tracking."""
        image = check_frame(image)
        if self.undistorter is None:
            return self.model(image)
        h, w = image.shape[:2]
        size = getattr(self.model, "size", None)
        sx = sy = 1.0
        if size is not None:
            rw, rh = fit_frame(w, h, size)
            if rw < w and rh < h:
                image = cv2.resize(image, (rw, rh), interpolation=cv2.INTER_AREA)
                sx, sy = w / rw, h / rh
        people = self.model(self.undistorter(image))
        return [scale_person(p, sx, sy) for p in people]

    def process(self, image: np.ndarray, frame_index: int) -> list[TrackedPerson]:
        """Detect and track the people in one frame (``frame_index`` must increase)."""
        return self.tracker.update(self.detect(image), frame_index)

    def reset(self) -> None:
        self.tracker.reset()


def _empty_track(frames: int, joints: int) -> np.ndarray:
    k = np.full((frames, joints, 3), np.nan, dtype=np.float32)
    k[..., 2] = 0.0
    return k


def extract_sequence(source: "FrameSource | str | int", model: Any = None, *, tracker: Tracker | None = None,
                     tracker_config: TrackerConfig | dict | None = None, undistorter: Any = None,
                     progress: Callable[[int, int | None], Any] | None = None,
                     on_frame: Callable[[Frame, list[TrackedPerson]], Any] | None = None,
                     max_frames: int | None = None, backfill: bool = True,
                     interruptible: bool = False) -> SkeletonSequence:
    """Run ``model`` over every frame of ``source`` and return the tracks as a sequence.

    - ``source``: a :class:`FrameSource` (left open) or anything :func:`open_source` takes (opened
      and closed here). Frames shrunk at the source are mapped back: keypoints are in ORIGINAL
      frame pixels, ``width``/``height`` are the original frame size, ``fps`` the source's.
    - ``model``: a loaded pose model, or a name / config for ``load_pose_model`` (default MoveNet).
    - Each confirmed track becomes one :class:`Track` with a stable id (0 upward, in order of
      confirmation); frames inside its span where it was not matched have NaN keypoints and score 0.
      With ``backfill`` the frames before confirmation (the tracker's ``min_hits``) are filled in;
      a single image is tracked with ``min_hits`` 1 (every person found counts). A tracker made
      here (``tracker`` None) smooths on the source's frame rate. Tentative tracks
      still unconfirmed when the source ends are dropped.
    - ``progress(done, total)`` after every frame (total None for live sources); an exception it
      raises (e.g. a cancellation) stops the extraction. ``on_frame(frame, tracked)`` sees each
      frame's tracked people (in pixels of ``frame.image``). ``max_frames`` stops early; with
      ``interruptible`` (live sources) Ctrl-C ends the extraction and keeps what was seen.
    """
    if model is None or isinstance(model, (str, dict)):
        from gesturelets.inference.models import load_pose_model

        model = load_pose_model(model)
    opened = not isinstance(source, FrameSource)
    src = open_source(source) if opened else source
    try:
        if tracker is None:
            cfg = tracker_config if isinstance(tracker_config, TrackerConfig) else TrackerConfig(**(tracker_config or {}))
            update: dict[str, Any] = {}
            if src.fps:
                update["fps"] = float(src.fps)  # the smoothing filter's time base: the source's
            if src.frame_count == 1:
                # A single image: every person found is a person; no frames to confirm them over.
                update["min_hits"] = 1
            tracker_config = cfg.model_copy(update=update)
        pipeline = PosePipeline(model, tracker=tracker, undistorter=undistorter, tracker_config=tracker_config)
        js = get_joint_set(pipeline.joint_set)
        per_track: dict[int, dict[int, np.ndarray]] = {}
        total = src.frame_count
        done = 0
        try:
            for frame in src:
                tracked = pipeline.process(frame.image, frame.index)
                sx, sy = frame.scale
                for tp in tracked:
                    per_track.setdefault(tp.track_id, {})[frame.index] = scale_person(tp.person, sx, sy).keypoints
                if backfill:
                    for track_id, history in pipeline.tracker.births.items():
                        frames = per_track.setdefault(track_id, {})
                        for f, person in history:
                            frames.setdefault(f, scale_person(person, sx, sy).keypoints)
                if on_frame is not None:
                    on_frame(frame, tracked)
                done += 1
                if progress is not None:
                    progress(done, total)
                if max_frames is not None and done >= max_frames:
                    break
        except KeyboardInterrupt:
            if not interruptible:
                raise
            log.warning("interrupted after %d frames", done)
        if done == 0:
            raise SourceError(f"{getattr(src, 'name', source)}: no frames")
        tracks = []
        for track_id in sorted(per_track):
            frames = per_track[track_id]
            start, end = min(frames), max(frames) + 1
            k = _empty_track(end - start, js.size)
            for f, kp in frames.items():
                k[f - start] = kp
            # A joint without coordinates is missing whatever its score said.
            missing = ~np.isfinite(k[..., :2]).all(-1)
            k[missing, :2] = np.nan
            k[missing, 2] = 0.0
            tracks.append(Track(id=int(track_id), start=int(start), keypoints=k))
        width, height = src.width, src.height
        meta = {"source": getattr(src, "name", str(source)), "pose_model": getattr(model, "name", None),
                "pose_size": list(getattr(model, "size", ()) or ()), "frames": done}
        return SkeletonSequence(joint_set=js.name, space="image", fps=float(src.fps or 30.0), width=int(width),
                                height=int(height), tracks=tracks, meta=meta).validate()
    finally:
        if opened:
            src.close()
