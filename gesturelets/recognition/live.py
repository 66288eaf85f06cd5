"""Gesture detection on tracked people whose poses come in some joint set: the one place that
decides how a gesture model meets tracked poses.

* :func:`estimator_of` is how a :class:`~.model_io.GestureModel` (or a fitted estimator, taken as it
  is) gives its estimator; :func:`model_labels` and :func:`model_joint_set` read it.
* A live stream (the tablet's frames or skeletons, a server-side camera) feeds a
  :class:`LiveDetector` one frame at a time. Poses of the model's joint set go in as they are; a set
  that has every joint of the model's by name gives those joints (OpenPose's 18 joints -> the 17
  COCO joints of the model, which then reads what it was trained on); a model of canonical joints
  gets canonical poses; any other set gets a warning and no gestures (:func:`stream_mapping`).
* A recording (``gesturelets detect``, the evaluation protocols) from another skeleton source than
  the model's is read with model and data both through the canonical joints
  (:func:`recording_reader`); :func:`detect_sequence` runs a :class:`LiveDetector` over every track
  of a skeleton sequence.

numpy and the recogniser only: no FastAPI, OpenCV or onnxruntime here.
"""
from __future__ import annotations

import logging
from typing import Callable, Iterable, Mapping

import numpy as np

from gesturelets.recognition.estimator import BagOfGesturelets
from gesturelets.recognition.model_io import GestureModel, estimator_of, live_defaults_of
from gesturelets.recognition.online import Detection, OnlineDetector
from gesturelets.skeletons.joints import get_joint_set, joint_order, to_canonical
from gesturelets.skeletons.sequence_file import SkeletonSequence

__all__ = ["TRACK_TIMEOUT_FRAMES", "LiveDetector", "live_settings", "PoseMapping", "detect_sequence", "estimator_of",
           "live_problem", "model_joint_set", "model_labels", "recording_reader", "stream_mapping"]

log = logging.getLogger(__name__)

#: a track not reported for this many frames is dropped (a gesture it had armed is emitted then)
TRACK_TIMEOUT_FRAMES = 90


def model_labels(model: GestureModel | BagOfGesturelets) -> list[str]:
    return [str(c) for c in estimator_of(model).classes_]


def model_joint_set(model: GestureModel | BagOfGesturelets) -> str:
    return get_joint_set(estimator_of(model).joint_set).name


class PoseMapping:
    """How one frame's ``(J, C)`` pose of joint set ``source`` becomes a pose the model reads: as it
    is, the model's joints picked by name (``order``), or the canonical joints (``canonical``)."""

    __slots__ = ("source", "order", "canonical")

    def __init__(self, source: str, order: tuple[int, ...] | None = None, canonical: bool = False) -> None:
        self.source = source
        self.order = None if order is None else np.array(order)
        self.canonical = canonical

    @property
    def identity(self) -> bool:
        return self.order is None and not self.canonical

    def __call__(self, pose: np.ndarray) -> np.ndarray:
        if self.order is not None:
            return pose[self.order]
        if self.canonical:
            return to_canonical(pose[None], self.source)[0]
        return pose


def stream_mapping(source: str, target: str) -> PoseMapping | None:
    """How a stream's poses of joint set ``source`` reach a model of joint set ``target``; None when
    they cannot (``target`` has a joint ``source`` lacks, and is not the canonical set)."""
    source, target = get_joint_set(source).name, get_joint_set(target).name
    if source == target:
        return PoseMapping(source)
    if target == "canonical":
        return PoseMapping(source, canonical=True)
    order = joint_order(source, target)
    return None if order is None else PoseMapping(source, order=order)


def live_problem(model_joint_set: str, stream_joint_set: str) -> str | None:
    """Why a model of ``model_joint_set`` cannot detect anything on a stream of ``stream_joint_set``
    poses (what :class:`LiveDetector` would warn about); None when it can."""
    if stream_mapping(stream_joint_set, model_joint_set) is not None:
        return None
    model_js, stream_js = get_joint_set(model_joint_set), get_joint_set(stream_joint_set)
    missing = [j for j in model_js.joints if j not in stream_js.joints]
    return (f"the model reads {model_js.name} joints and the live poses are {stream_js.name}, which lack "
            f"{', '.join(missing[:4])}{' and more' if len(missing) > 4 else ''}: it would detect no gesture")


def recording_reader(model: GestureModel | BagOfGesturelets,
                     joint_sets: Iterable[str]) -> tuple[BagOfGesturelets, bool]:
    """The estimator that reads recordings of ``joint_sets``, and whether their poses go through the
    canonical joints first: when one is another skeleton source than the model's, model and data
    are both read through them."""
    est = estimator_of(model)
    canonical = bool(set(joint_sets) - {est.joint_set})
    return (est.with_joint_set("canonical") if canonical else est), canonical


def live_settings(model, min_probability: float | None = None, min_probabilities: Mapping[str, float] | None = None,
                  refractory_s: float | None = None) -> tuple[float, dict[str, float], float]:
    """(minimum probability, per-gesture minimums, refractory seconds): those given, the model's own
    (``model.json`` ``live_defaults``) for each one that is None."""
    own = live_defaults_of(model)
    per = own["min_probabilities"] if min_probabilities is None else min_probabilities
    return (float(own["min_probability"] if min_probability is None else min_probability),
            {str(k): float(v) for k, v in per.items()},
            max(0.0, float(own["refractory_s"] if refractory_s is None else refractory_s)))

class LiveDetector:
    """The online detector of one stream of tracked people, across gesture-model switches.

    :meth:`update` takes one frame's poses by track id, in the stream's joint set, and the ids the
    tracker reports ended: a track that ended or has not been seen for ``track_timeout`` frames is
    dropped, and a gesture it had armed is emitted then. :meth:`set_model` switches the model: the
    events the old detector still held (armed, or widened past the frames it had seen) come out
    with the next update instead of being lost. ``warn`` receives what the stream's client should
    be told (each message once). Not thread-safe: one call at a time.

    What is reported (:meth:`set_model`): the gestures in ``labels``, each event at least
    ``min_probability`` likely (or its gesture's own minimum in ``min_probabilities``), and, with a
    ``refractory_s`` above 0, no second event of one gesture for one person (track) within that
    many seconds of the last one sent. Seconds are the frames' ``time`` given to :meth:`update`
    (a clock that goes back, a looping file, starts the wait again), else ``frame_index / fps``.
    A model with its own frame rate re-times every track to it (:mod:`.frame_rate`) by the same
    times (a live stream's timestamps, so dropped frames keep their place in time).
    """

    def __init__(self, track_timeout: int = TRACK_TIMEOUT_FRAMES,
                 warn: Callable[[str], None] | None = None, fps: float = 30.0) -> None:
        self.track_timeout = int(track_timeout)
        self.fps = float(fps)
        self._warn = warn if warn is not None else log.warning
        self._warned: set[str] = set()
        self.detector: OnlineDetector | None = None
        self._target: str | None = None  # the model's joint set
        self._mappings: dict[str, PoseMapping | None] = {}
        self._last_seen: dict[int, int] = {}
        self._carried: list[Detection] = []
        self._min_p = 0.0                      # the minimum probability of gestures not in _min_per
        self._min_per: dict[str, float] = {}   # gesture -> its own minimum
        self._filter_p = False                 # some minimum lies above the detector's own
        self.refractory_s = 0.0                # off until set_model gives the stream's or the model's
        self._last_sent: dict[tuple[int, str], float] = {}  # (track, label) -> time of its last event
        self._now = 0.0

    def set_model(self, model: GestureModel | BagOfGesturelets | None, labels: list[str] | None = None,
                  min_probability: float | None = None, min_probabilities: Mapping[str, float] | None = None,
                  refractory_s: float | None = None) -> None:
        """Detect with ``model`` from the next update on (None, or ``labels`` empty: detect nothing);
        ``labels`` restricts the gestures reported (ValueError for one the model does not know);
        ``min_probabilities`` (gesture -> minimum) overrides ``min_probability`` per gesture;
        ``refractory_s`` (seconds, 0: off) per person and gesture. Each of the three None: the
        model's own (``model.json`` ``live_defaults``)."""
        if self.detector is not None:
            self._carried += self.detector.flush()
        self.detector = None
        self._min_p, self._min_per, self.refractory_s = live_settings(model, min_probability, min_probabilities,
                                                                      refractory_s)
        if model is None or (labels is not None and not labels):
            return
        est = estimator_of(model)
        # the detector drops what is below every minimum; the higher ones filter after it
        floor = min([self._min_p, *self._min_per.values()])
        self._filter_p = floor < max([self._min_p, *self._min_per.values()])
        self.detector = OnlineDetector(est, labels=labels, min_probability=floor, source_fps=self.fps)
        self._target = model_joint_set(est)
        self._mappings.clear()
        self._last_seen.clear()

    def _admit(self, found: list[Detection]) -> list[Detection]:
        """The events that pass the per-gesture minimum probabilities and the refractory time."""
        if not found or (not self._filter_p and not self.refractory_s):
            return found
        out = []
        now, wait = self._now, self.refractory_s
        for d in found:
            if self._filter_p and d.probability < self._min_per.get(d.label, self._min_p):
                continue
            if wait:
                key = (int(d.track), d.label)
                last = self._last_sent.get(key)
                if last is not None and 0.0 <= now - last < wait:
                    continue
                self._last_sent[key] = now
            out.append(d)
        return out

    def reset(self) -> None:
        """Forget every track (the tracker started again: its ids will be reused)."""
        if self.detector is not None:
            self.detector.reset()
        self._last_seen.clear()

    def _mapping(self, joint_set: str) -> PoseMapping | None:
        if joint_set not in self._mappings:
            self._mappings[joint_set] = stream_mapping(joint_set, self._target)
        return self._mappings[joint_set]

    def update(self, frame_index: int, poses: Mapping[int, np.ndarray], joint_set: str,
               ended: Iterable[int] = (), time: float | None = None) -> list[Detection]:
        """Feed one frame: ``poses`` maps track id -> ``(J, C)`` pose of ``joint_set``; ``ended``: tracks
        the tracker reports gone; ``time``: the frame's time in seconds (default ``frame_index / fps``).
        Returns the detections emitted now (those carried over a model switch and those of dropped
        tracks first)."""
        index = int(frame_index)
        self._now = index / self.fps if time is None else float(time)
        return self._admit(self._update(index, poses, joint_set, ended, time))

    def _update(self, index: int, poses: Mapping[int, np.ndarray], joint_set: str,
                ended: Iterable[int], time: float | None) -> list[Detection]:
        seen = self._last_seen
        for t in poses:
            seen[int(t)] = index
        oldest = index - self.track_timeout
        if ended:
            gone = {int(t) for t in ended}
            stale = [t for t, last in seen.items() if t in gone or last < oldest]
        else:
            stale = [t for t, last in seen.items() if last < oldest]
        out: list[Detection] = []
        if self._carried:
            out, self._carried = self._carried, []
        detector = self.detector
        # a person who leaves mid-gesture: the detector emits an armed gesture now
        for t in stale:
            del seen[t]
            if detector is not None:
                out += detector.drop_track(t)
        if detector is None:
            return out
        if poses:
            mapping = self._mapping(joint_set)
            if mapping is None:
                self._warn_once(f"the gesture model expects {self._target} joints, the stream gives {joint_set}: "
                                f"no gestures detected")
                return out
            if not mapping.identity:
                poses = {t: mapping(p) for t, p in poses.items()}
        found = detector.update(index, poses, time)
        return out + found if out else found

    def drop_tracks(self, tracks: Iterable[int]) -> list[Detection]:
        """Tracks that ended now (a recording's track at its last frame): their last detections."""
        out: list[Detection] = []
        for t in tracks:
            self._last_seen.pop(int(t), None)
            if self.detector is not None:
                out += self.detector.drop_track(int(t))
        return self._admit(out)

    def flush(self) -> list[Detection]:
        """End of stream: every track's last detections (and any carried over a model switch)."""
        out, self._carried = self._carried, []
        self._last_seen.clear()
        return self._admit(out + (self.detector.flush() if self.detector is not None else []))

    def _warn_once(self, message: str) -> None:
        if message not in self._warned:
            self._warned.add(message)
            self._warn(message)


def detect_sequence(model: GestureModel | BagOfGesturelets, seq: SkeletonSequence, labels: list[str] | None = None,
                    min_probability: float | None = None, min_probabilities: Mapping[str, float] | None = None,
                    refractory_s: float | None = None) -> list[Detection]:
    """Run the online detector frame by frame over every track of ``seq``, each track dropped at its
    last frame (its gesture ends with it); seconds are frames over ``seq.fps``."""
    est, canonical = recording_reader(model, [seq.joint_set])
    live = LiveDetector(fps=seq.fps or 30.0)
    live.set_model(est, labels, *live_settings(model, min_probability, min_probabilities, refractory_s))
    tracks = [(t.id, t.start, to_canonical(t.keypoints, seq.joint_set) if canonical else t.keypoints)
              for t in seq.tracks]
    last_frame: dict[int, list[int]] = {}
    for tid, start, kp in tracks:
        last_frame.setdefault(start + len(kp) - 1, []).append(tid)
    events = []
    for f in range(seq.num_frames):
        poses = {tid: kp[f - start] for tid, start, kp in tracks if start <= f < start + len(kp)}
        events += live.update(f, poses, est.joint_set)
        if f in last_frame:
            events += live.drop_tracks(last_frame[f])
    events += live.flush()
    return events
