"""Skeleton streams at the gesture model's frame rate, whatever the camera's.

The descriptor's derivatives are taken over a window of frames, so a model trained at 15 fps reads
a 30-fps stream's motions as half as fast and a 5-fps stream's as three times faster (measured with
the shipped synthetic model on real PKU-MMD streams: 3.7 false events a minute at 30 fps, 0.3 at
5 fps, and recall falling to 0.67 there). A model that says its rate (``BagOfGesturelets(fps=15)``)
has every track re-timed to it before the descriptor, live (:class:`~.online.OnlineDetector`) and
offline (:meth:`~.estimator.BagOfGesturelets.detect`, training) alike, through
:class:`FrameRateAdapter`:

* the model's clock: model frame ``k`` sits at ``origin + k / model_fps`` seconds (``origin`` the
  detector's first frame time, 0 for recordings, whose frame ``f`` is at ``f / fps``), one grid for
  every track, so the people of a frame stay in one batch;
* a source frame comes with its time in seconds (a live stream's timestamps: dropped frames, a
  jittery camera), or its number over the source's rate. When it arrives, each model frame between
  the track's previous frame and it is produced, by linear interpolation between the two (a joint
  missing in one of them takes the nearer one's value, missing included). Nothing waits for future
  frames, so it adds no latency;
* a track's first frame, and its first after a gap of more than :data:`MAX_GAP_S` (nothing is
  invented in between), is the model frame at or before its time; a clock that goes back (a looping
  file, a client whose clock was set back) continues the track at its next model frame;
* the adapter keeps the source frames it was fed (the last ``keep`` of them, live) so that an
  event's model frames map back to the source's frame numbers (:meth:`FrameRateAdapter.source_frames`:
  ``start`` the source frame at or before, ``end`` the one at or after, plus one, ``emitted`` the
  source frame whose arrival produced the model frame).

The offline path (:func:`resample_track`) feeds a whole track through the same adapter, so both give
the same model frames; :func:`retime_sequence` re-times a whole labelled sequence (training).
"""
from __future__ import annotations

import math
from bisect import bisect_left, bisect_right

import numpy as np

__all__ = ["MAX_GAP_S", "FrameRateAdapter", "resample_track", "retime_sequence", "to_source_frames"]

# a gap in a track (time not seen) longer than this restarts it at the next frame instead of
# inventing the motion in between
MAX_GAP_S = 0.5
# model-grid positions closer than this (in model frames) are the same position
_EPS = 1e-6


class FrameRateAdapter:
    """One track's frames in, frames at ``model_fps`` out (see the module doc).

    ``push(frame, pose, time=None)`` takes the source frame number (increasing), its ``(J, C)`` pose
    and its time in seconds (default ``frame / source_fps``), and returns the model frames it
    completes as ``[(model_frame, pose), ...]``. ``keep``: how many source frames the adapter
    remembers for :meth:`source_frames` (None: all; a live track keeps the last ones)."""

    def __init__(self, model_fps: float, source_fps: float | None = None, origin: float = 0.0,
                 keep: int | None = None):
        for name, v in (("model_fps", model_fps), ("source_fps", source_fps)):
            if v is not None and not (isinstance(v, (int, float)) and math.isfinite(v) and v > 0):
                raise ValueError(f"{name} must be a positive number, got {v!r}")
        if not math.isfinite(origin):
            raise ValueError(f"origin must be a finite time, got {origin!r}")
        self.model_fps = float(model_fps)
        self.source_fps = None if source_fps is None else float(source_fps)
        self.origin = float(origin)
        self.keep = None if keep is None else max(8, int(keep))
        self.first_k: int | None = None   # the first model frame produced
        self.last_k: int | None = None    # the last model frame produced
        self._prev: tuple[int, float, np.ndarray] | None = None  # frame, time, pose
        self._frames: list[int] = []      # source frames pushed, oldest first ...
        self._g: list[float] = []         # ... and their positions on the model grid (model frames)

    def position(self, time: float) -> float:
        """A time's position on the model grid, in model frames."""
        return (float(time) - self.origin) * self.model_fps

    def push(self, frame: int, pose: np.ndarray, time: float | None = None) -> list[tuple[int, np.ndarray]]:
        frame = int(frame)
        if time is None:
            if self.source_fps is None:
                raise ValueError("a frame without its time needs the source's frame rate (source_fps)")
            time = frame / self.source_fps
        t = float(time)
        if not math.isfinite(t):
            raise ValueError(f"frame {frame}: its time must be a finite number of seconds, got {time!r}")
        pose = np.asarray(pose, dtype=np.float32)
        prev = self._prev
        if prev is not None and frame <= prev[0]:
            raise ValueError(f"frame {frame} after frame {prev[0]}: frames must increase")
        if prev is not None and t == prev[1]:  # the same instant again: the newer pose stands for it
            self._prev = (prev[0], t, pose)
            return []
        if prev is not None and t < prev[1]:
            # the clock went back: the track goes on at its next model frame, on a grid moved with it
            self.origin = t - (self.last_k + 1) / self.model_fps
        mfps = self.model_fps
        g = (t - self.origin) * mfps
        if prev is None or t < prev[1] or t - prev[1] > MAX_GAP_S:
            k = int(math.floor(g + _EPS))
            if self.last_k is not None and k <= self.last_k:
                k = self.last_k + 1
            out = [(k, pose)]
            g = max(g, float(k))  # positions stay ordered however the grid moved
        else:
            g0 = (prev[1] - self.origin) * mfps
            p0 = prev[2]
            out = []
            k = self.last_k + 1
            while k <= g + _EPS:
                w = (k - g0) / (g - g0)
                out.append((k, pose if w >= 1 - _EPS else p0 if w <= _EPS else _blend(p0, pose, w)))
                k += 1
        if out:
            if self.first_k is None:
                self.first_k = out[0][0]
            self.last_k = out[-1][0]
        self._prev = (frame, t, pose)
        frames = self._frames
        frames.append(frame)
        self._g.append(g)
        if self.keep is not None and len(frames) > 2 * self.keep:
            del frames[:-self.keep], self._g[:-self.keep]
        return out

    def _produced(self, k: int) -> int:
        """Index of the source frame whose arrival produced model frame ``k`` (the first at or after it)."""
        i = bisect_left(self._g, k - _EPS)
        return min(i, len(self._g) - 1)

    def source_frames(self, start: int, end: int, emitted: int) -> tuple[int, int, int]:
        """An event's model frames ``[start, end)`` and ``emitted`` as source frame numbers."""
        if not self._frames:
            raise ValueError("the adapter has been fed no frames")
        i = max(0, bisect_right(self._g, start + _EPS) - 1)
        s = self._frames[i]
        e = self._frames[self._produced(int(end) - 1)] + 1
        return s, max(e, s + 1), self._frames[self._produced(int(emitted))]


def _blend(p0: np.ndarray, p1: np.ndarray, w: float) -> np.ndarray:
    """Linear interpolation of two poses at ``w``; a joint missing in either takes the nearer pose's."""
    near = p1 if w >= 0.5 else p0
    both = (p0[:, -1] > 0) & (p1[:, -1] > 0)
    out = near.copy()
    out[both] = ((1 - w) * p0[both] + w * p1[both]).astype(np.float32)
    return out


def resample_track(keypoints: np.ndarray, start: int, source_fps: float, model_fps: float,
                   times: np.ndarray | None = None, origin: float = 0.0):
    """A whole track ``(T, J, C)`` from absolute frame ``start`` through a :class:`FrameRateAdapter`
    (``times``: each frame's time in seconds, default frame / ``source_fps``). Returns ``(model
    keypoints (K, J, C), adapter)``: the model frames ``adapter.first_k`` .. ``adapter.last_k``, those
    the adapter skipped (gaps) all-missing. A frame whose joints are all missing is not a frame the
    track was seen in: it is not fed."""
    keypoints = np.asarray(keypoints)
    ad = FrameRateAdapter(model_fps, source_fps, origin=origin)
    J, C = keypoints.shape[1:]
    seen = (keypoints[..., -1] > 0).any(axis=1)
    produced = []
    for i in np.flatnonzero(seen).tolist():
        produced += ad.push(start + i, keypoints[i], None if times is None else float(times[i]))
    if not produced:
        return np.zeros((0, J, C), np.float32), ad
    out = np.full((ad.last_k - ad.first_k + 1, J, C), np.nan, np.float32)
    out[..., -1] = 0.0
    for k, p in produced:
        out[k - ad.first_k] = p
    return out, ad


def to_source_frames(adapter: FrameRateAdapter, start: int, end: int, emitted: int) -> tuple[int, int, int]:
    """An event's model frames ``[start, end)`` and ``emitted`` as source frame numbers
    (:meth:`FrameRateAdapter.source_frames`)."""
    return adapter.source_frames(start, end, emitted)


def retime_sequence(seq, model_fps: float):
    """A :class:`~gesturelets.skeletons.sequence_file.SkeletonSequence` at ``model_fps``: every track
    through :func:`resample_track` (frame ``f`` at ``f / seq.fps`` seconds), every segment ``[a, b)``
    the model frames whose time lies in it (at least one, within its track). The same sequence when
    the rates are equal and no track has a gap to fill."""
    from gesturelets.skeletons.sequence_file import Segment, SkeletonSequence, Track

    model_fps = float(model_fps)
    if abs(seq.fps - model_fps) < 1e-9 and all((t.keypoints[..., -1] > 0).any(axis=1).all() for t in seq.tracks):
        return seq
    tracks, spans = [], {}
    for t in seq.tracks:
        kp, ad = resample_track(t.keypoints, t.start, seq.fps, model_fps)
        if len(kp):
            tracks.append(Track(t.id, int(ad.first_k), kp))
            spans[t.id] = (int(ad.first_k), int(ad.last_k) + 1)
    ratio = model_fps / seq.fps
    segments = []
    for s in seq.segments:
        if s.track not in spans:
            continue
        lo, hi = spans[s.track]
        a = max(lo, int(math.ceil(s.start * ratio - _EPS)))
        b = min(hi, int(math.ceil(s.end * ratio - _EPS)))
        if b <= a:
            a = min(max(lo, a), hi - 1)
            b = a + 1
        segments.append(Segment(s.track, s.label, a, b))
    # neighbours squeezed onto one model frame: each keeps its own frames
    segments.sort(key=lambda s: (s.track, s.start))
    kept: list = []
    for s in segments:
        if kept and kept[-1].track == s.track and s.start < kept[-1].end:
            if s.end <= kept[-1].end:
                continue
            s = Segment(s.track, s.label, kept[-1].end, s.end)
        kept.append(s)
    return SkeletonSequence(joint_set=seq.joint_set, space=seq.space, fps=model_fps, width=seq.width,
                            height=seq.height, tracks=tracks, segments=kept,
                            meta={**seq.meta, "retimed_from_fps": seq.fps}).validate()
