"""Draw skeletons and track ids over frames; write a PNG (one frame) or an MP4 (the whole video).

Bones come from the joint-set module (``recognition/joints.py``); each track id gets its own
colour (hues spaced by the golden angle, so neighbouring ids never look alike).
"""
from __future__ import annotations

import colorsys
import logging
import os
from pathlib import Path
from typing import Any, Callable, Iterable

import cv2
import numpy as np

from gesturelets.skeletons.joints import get_joint_set
from gesturelets.skeletons.sequence_file import SkeletonSequence
from gesturelets.inference.sources import FrameSource, SourceError, open_source
from gesturelets.inference.types import TrackedPerson

__all__ = ["track_colour", "draw_skeletons", "render_sequence", "best_frame", "IMAGE_OUTPUTS", "VIDEO_OUTPUTS"]

log = logging.getLogger(__name__)

IMAGE_OUTPUTS = (".png", ".jpg", ".jpeg", ".bmp", ".webp")
VIDEO_OUTPUTS = (".mp4", ".avi", ".mkv", ".mov")


def track_colour(track_id: int) -> tuple[int, int, int]:
    """A distinct BGR colour per id."""
    hue = (int(track_id) * 0.618033988749895) % 1.0
    r, g, b = colorsys.hsv_to_rgb(hue, 0.85, 1.0)
    return int(b * 255), int(g * 255), int(r * 255)


def _as_pairs(people: Iterable[Any]) -> list[tuple[int, np.ndarray]]:
    out = []
    for p in people:
        if isinstance(p, TrackedPerson):
            out.append((p.track_id, np.asarray(p.person.keypoints)))
        else:
            track_id, kp = p
            out.append((int(track_id), np.asarray(kp)))
    return out


def draw_skeletons(image: np.ndarray, people: Iterable[Any], joint_set: str, copy: bool = True,
                   min_score: float = 0.0) -> np.ndarray:
    """Draw ``people`` — TrackedPerson objects or (track_id, (J, 3) keypoints) pairs, in pixels of
    ``image`` — with bones, joints and an id label above each head. Returns the drawn image."""
    js = get_joint_set(joint_set)
    out = image.copy() if copy else image
    h, w = out.shape[:2]
    thick = max(1, int(round(min(h, w) / 240)))
    radius = thick + 1
    font_scale = max(0.4, min(h, w) / 600)
    for track_id, kp in _as_pairs(people):
        colour = track_colour(track_id)
        ok = (kp[:, 2] > min_score) & np.isfinite(kp[:, :2]).all(1)
        pts = np.where(ok[:, None], kp[:, :2], 0).round().astype(np.int32)
        for a, b in js.bones:
            if ok[a] and ok[b]:
                cv2.line(out, tuple(pts[a]), tuple(pts[b]), colour, thick + 1, cv2.LINE_AA)
        for j in np.flatnonzero(ok):
            cv2.circle(out, tuple(pts[j]), radius, (255, 255, 255), -1, cv2.LINE_AA)
            cv2.circle(out, tuple(pts[j]), radius, colour, 1, cv2.LINE_AA)
        if ok.any():
            # centred above the topmost joint (the head), as the dashboard draws it: a tag at the body's
            # left edge lands on a neighbour in a crowd
            top = np.flatnonzero(ok)[np.argmin(pts[ok, 1])]
            label = f"id {track_id}"
            (tw, th), base = cv2.getTextSize(label, cv2.FONT_HERSHEY_SIMPLEX, font_scale, thick)
            x = int(np.clip(pts[top, 0] - (tw + 4) // 2, 0, max(0, w - tw - 5)))
            y = int(np.clip(pts[top, 1] - 3 * radius, th + base + 1, h - 1))
            cv2.rectangle(out, (x, y - th - base - 1), (x + tw + 4, y + 1), colour, -1)
            cv2.putText(out, label, (x + 2, y - base), cv2.FONT_HERSHEY_SIMPLEX, font_scale, (0, 0, 0), thick,
                        cv2.LINE_AA)
    return out


def _frame_people(seq: SkeletonSequence, index: int) -> list[tuple[int, np.ndarray]]:
    out = []
    for t in seq.tracks:
        if t.start <= index < t.end:
            kp = t.keypoints[index - t.start]
            if (kp[:, -1] > 0).any():
                out.append((t.id, kp))
    return out


def best_frame(seq: SkeletonSequence) -> int:
    """The first frame showing the most people (what a single rendered PNG should show)."""
    n = seq.num_frames
    if n == 0:
        return 0
    counts = np.zeros(n, dtype=int)
    for t in seq.tracks:
        seen = (t.keypoints[..., -1] > 0).any(-1)
        counts[t.start:t.end] += seen
    return int(np.argmax(counts))


def render_sequence(source: "FrameSource | str", seq: SkeletonSequence, out: str | os.PathLike,
                    frame: int | None = None, undistorter: Any = None,
                    progress: Callable[[int, int | None], Any] | None = None) -> Path:
    """Draw ``seq`` over the frames of ``source`` (its original size) and write ``out``.

    ``.png``/``.jpg``: one frame (``frame``, default :func:`best_frame`). ``.mp4`` (and ``.avi``,
    ``.mkv``, ``.mov``): every frame, at the sequence's fps. ``undistorter``: the one used for the
    extraction, so the skeletons are drawn on the same (undistorted) view.
    """
    out = Path(out)
    suffix = out.suffix.lower()
    if suffix not in IMAGE_OUTPUTS + VIDEO_OUTPUTS:
        raise ValueError(f"{out}: cannot render to {suffix or 'a file without extension'}; use one of "
                         f"{', '.join(IMAGE_OUTPUTS + VIDEO_OUTPUTS)}")
    out.parent.mkdir(parents=True, exist_ok=True)
    opened = not isinstance(source, FrameSource)
    src = open_source(source) if opened else source
    if src.resize is not None:
        raise ValueError("render from a source opened without resize (keypoints are in original pixels)")
    try:
        if suffix in IMAGE_OUTPUTS:
            wanted = best_frame(seq) if frame is None else int(frame)
            for fr in src:
                if fr.index == wanted:
                    image = undistorter(fr.image) if undistorter is not None else fr.image
                    drawn = draw_skeletons(image, _frame_people(seq, fr.index), seq.joint_set)
                    ok, buf = cv2.imencode(suffix, drawn)
                    if not ok:
                        raise ValueError(f"{out}: could not encode the image")
                    out.write_bytes(buf.tobytes())
                    return out
            raise SourceError(f"{src.name}: has no frame {wanted} (frames 0..{max(0, (src.frame_count or 1) - 1)})")
        fourcc = cv2.VideoWriter_fourcc(*("mp4v" if suffix in (".mp4", ".mov") else "MJPG"))
        writer = None
        tmp = out.with_name(f".{out.stem}.tmp{suffix}")
        try:
            for fr in src:
                image = undistorter(fr.image) if undistorter is not None else fr.image
                if writer is None:
                    h, w = image.shape[:2]
                    writer = cv2.VideoWriter(str(tmp), fourcc, float(seq.fps or 30.0), (w, h))
                    if not writer.isOpened():
                        raise ValueError(f"{out}: OpenCV cannot write this video format here")
                writer.write(draw_skeletons(image, _frame_people(seq, fr.index), seq.joint_set, copy=False))
                if progress is not None:
                    progress(fr.index + 1, src.frame_count)
        finally:
            if writer is not None:
                writer.release()
        if writer is None:
            raise SourceError(f"{src.name}: no frames to render")
        os.replace(tmp, out)
        return out
    finally:
        if opened:
            src.close()
