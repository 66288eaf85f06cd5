"""Skeleton streams at the gesture model's frame rate, whatever the camera's.

The descriptor's derivatives are taken over a window of frames, so a model trained at 15 fps reads
a 30-fps stream's motions as half as fast and a 5-fps stream's as three times faster (measured with
the shipped model on real PKU-MMD streams: 3.7 false events a minute at 30 fps, 0.3 at 5 fps, and
recall falling to 0.67 there). :class:`FrameRateAdapter` re-times one track to the model's rate
before the descriptor: model frame k sits at time ``t0 + k / model_fps`` (``t0`` the track's first
frame) and is produced as soon as a source frame at or after that time has arrived, by linear
interpolation between the two source frames around it (a joint missing in one of them takes the
nearer one's value, missing included). Nothing waits for future frames, so it adds no latency.

The live path feeds frames one by one; the offline path (:func:`resample_track`) feeds a whole
track through the same adapter, so both give the same model frames. :func:`to_source_frames` maps
the model frames of an event back to the source's frame numbers (``start`` the source frame at or
before, ``end`` the one at or after, ``emitted`` the source frame that produced the model frame).
"""
from __future__ import annotations

import math

import numpy as np

__all__ = ["FrameRateAdapter", "resample_track", "to_source_frames"]

# a gap in a track (frames not seen) longer than this restarts the model clock at the next frame
# instead of inventing the motion in between
MAX_GAP_S = 0.5
_EPS = 1e-9


class FrameRateAdapter:
    """One track's frames at ``source_fps`` in, frames at ``model_fps`` out (see the module doc).

    ``push(frame, pose)`` takes the source frame number (increasing) and its ``(J, C)`` pose and
    returns the model frames it completes as ``[(model_frame, pose), ...]``; model frames are
    numbered 0, 1, ... from the track's first frame. ``produced_by[k]`` is the source frame whose
    arrival produced model frame k, ``model_time[k]`` its time in source frames."""

    def __init__(self, source_fps: float, model_fps: float):
        if not (source_fps > 0 and model_fps > 0 and math.isfinite(source_fps) and math.isfinite(model_fps)):
            raise ValueError(f"frame rates must be positive, got {source_fps!r} and {model_fps!r}")
        self.source_fps = float(source_fps)
        self.model_fps = float(model_fps)
        self.step = self.source_fps / self.model_fps  # source frames per model frame
        self.produced_by: list[int] = []
        self.model_time: list[float] = []
        self._prev: tuple[int, np.ndarray] | None = None
        self._origin = 0.0      # source time (frames) of model frame ``_base``
        self._base = 0          # the first model frame of the current clock

    def _time(self, k: int) -> float:
        return self._origin + (k - self._base) * self.step

    def push(self, frame: int, pose: np.ndarray) -> list[tuple[int, np.ndarray]]:
        frame = int(frame)
        pose = np.asarray(pose, dtype=np.float32)
        out = []
        k = len(self.produced_by)
        if self._prev is None or (frame - self._prev[0]) / self.source_fps > MAX_GAP_S:
            if self._prev is not None and frame <= self._prev[0]:
                raise ValueError(f"frame {frame} after frame {self._prev[0]}: frames must increase")
            self._origin, self._base = float(frame), k
            out.append(self._emit(k, frame, pose))
            self._prev = (frame, pose)
            return out
        f0, p0 = self._prev
        if frame <= f0:
            raise ValueError(f"frame {frame} after frame {f0}: frames must increase")
        while self._time(k) <= frame + _EPS:
            t = self._time(k)
            w = (t - f0) / (frame - f0)
            if w >= 1 - _EPS:
                p = pose
            elif w <= _EPS:
                p = p0
            else:
                p = _blend(p0, pose, w)
            out.append(self._emit(k, frame, p))
            k += 1
        self._prev = (frame, pose)
        return out

    def _emit(self, k: int, frame: int, pose: np.ndarray) -> tuple[int, np.ndarray]:
        self.produced_by.append(frame)
        self.model_time.append(self._time(k))
        return k, pose


def _blend(p0: np.ndarray, p1: np.ndarray, w: float) -> np.ndarray:
    """Linear interpolation of two poses at ``w``; a joint missing in either takes the nearer pose's."""
    near = p1 if w >= 0.5 else p0
    both = (p0[:, -1] > 0) & (p1[:, -1] > 0)
    out = near.copy()
    out[both] = ((1 - w) * p0[both] + w * p1[both]).astype(np.float32)
    return out


def resample_track(keypoints: np.ndarray, start: int, source_fps: float, model_fps: float):
    """A whole track ``(T, J, C)`` from absolute frame ``start`` through a :class:`FrameRateAdapter`:
    returns ``(model keypoints (K, J, C), adapter)`` (the adapter maps frames back). A frame whose
    joints are all missing is not a frame the track was seen in: it is skipped."""
    ad = FrameRateAdapter(source_fps, model_fps)
    rows = []
    seen = (np.asarray(keypoints)[..., -1] > 0).any(axis=1)
    for i in np.flatnonzero(seen):
        rows += [p for _, p in ad.push(start + int(i), keypoints[i])]
    J, C = keypoints.shape[1:]
    return (np.stack(rows) if rows else np.zeros((0, J, C), np.float32)), ad


def to_source_frames(adapter: FrameRateAdapter, start: int, end: int, emitted: int) -> tuple[int, int, int]:
    """An event's model frames ``[start, end)`` and ``emitted`` as source frame numbers."""
    n = len(adapter.produced_by)
    if n == 0:
        raise ValueError("the adapter has produced no frames")
    clip = (lambda k: min(max(int(k), 0), n - 1))
    s = int(math.floor(adapter.model_time[clip(start)] + _EPS))
    last = adapter.model_time[clip(end - 1)]
    e = int(math.ceil(last - _EPS)) + 1
    return s, max(e, s + 1), int(adapter.produced_by[clip(emitted)])
