"""The skeleton-sequence file (``skeleton-sequence/1``): the interchange format of the project.

What ``gesturelets extract`` writes, what training and evaluation read, what clip upload accepts
and what the dashboard labels. JSON, UTF-8. Readers reject a malformed file with one
:class:`SkeletonFormatError` whose message names the offending field. Importing this pulls in
numpy only.
"""
from __future__ import annotations

import json
import math
import os
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Iterable

import numpy as np

from gesturelets.skeletons.joints import UnknownJointSetError, get_joint_set

__all__ = [
    "FORMAT",
    "SkeletonFormatError",
    "Track",
    "Segment",
    "SkeletonSequence",
    "read_skeleton_file",
    "write_skeleton_file",
    "sequence_from_dict",
    "sequence_to_dict",
]

FORMAT = "skeleton-sequence/1"
SPACES = {"image": 3, "camera": 4}


class SkeletonFormatError(ValueError):
    """A skeleton-sequence document that does not follow the format; the message names the field."""


@dataclass
class Track:
    """One person over consecutive frames from absolute frame ``start``.

    ``keypoints`` is ``(T, J, C)`` float32; a joint not seen has NaN coordinates and score 0.
    """

    id: int
    start: int
    keypoints: np.ndarray

    @property
    def end(self) -> int:
        """First absolute frame after the track (exclusive)."""
        return self.start + len(self.keypoints)


@dataclass
class Segment:
    """A labelled span of one track: absolute frames, ``start`` inclusive, ``end`` exclusive."""

    track: int
    label: str
    start: int
    end: int

    def to_dict(self) -> dict:
        return {"track": self.track, "label": self.label, "start": self.start, "end": self.end}


@dataclass
class SkeletonSequence:
    joint_set: str
    space: str = "image"
    fps: float = 30.0
    width: int | None = None
    height: int | None = None
    tracks: list[Track] = field(default_factory=list)
    segments: list[Segment] = field(default_factory=list)
    # Free-form metadata (e.g. "subject", "source", "action"); optional "meta" key in the file,
    # written only when non-empty. Values must be JSON-serialisable.
    meta: dict = field(default_factory=dict)

    @property
    def subject(self):
        """The recorded person (``meta["subject"]``) where known, else None; for grouped splits."""
        return self.meta.get("subject")

    @property
    def channels(self) -> int:
        return SPACES[self.space]

    @property
    def num_frames(self) -> int:
        """Number of frames covered, from frame 0 to the end of the last track."""
        return max((t.end for t in self.tracks), default=0)

    def track(self, track_id: int) -> Track:
        for t in self.tracks:
            if t.id == track_id:
                return t
        raise KeyError(f"no track {track_id}")

    def validate(self) -> "SkeletonSequence":
        """Check internal consistency; raises :class:`SkeletonFormatError` naming the field."""
        try:
            js = get_joint_set(self.joint_set)
        except UnknownJointSetError as e:
            raise SkeletonFormatError(f"joint_set: {e}") from None
        if self.space not in SPACES:
            raise SkeletonFormatError(f"space: must be one of {sorted(SPACES)}, got {self.space!r}")
        if not (isinstance(self.fps, (int, float)) and math.isfinite(self.fps) and self.fps > 0):
            raise SkeletonFormatError(f"fps: must be a positive number, got {self.fps!r}")
        if self.space == "image":
            for name in ("width", "height"):
                v = getattr(self, name)
                if not (isinstance(v, int) and not isinstance(v, bool) and v > 0):
                    raise SkeletonFormatError(f"{name}: must be a positive integer for image space, got {v!r}")
        seen = set()
        for i, t in enumerate(self.tracks):
            where = f"tracks[{i}]"
            if t.id in seen:
                raise SkeletonFormatError(f"{where}.id: duplicate track id {t.id}")
            seen.add(t.id)
            if t.start < 0:
                raise SkeletonFormatError(f"{where}.start: must be >= 0, got {t.start}")
            k = t.keypoints
            if k.ndim != 3 or k.shape[1:] != (js.size, self.channels):
                raise SkeletonFormatError(
                    f"{where}.keypoints: expected shape (frames, {js.size}, {self.channels}) for "
                    f"{self.joint_set}/{self.space}, got {tuple(k.shape)}")
        tracks = {t.id: t for t in self.tracks}
        spans: dict[int, list[tuple[int, int, int]]] = {}
        for i, s in enumerate(self.segments):
            where = f"segments[{i}]"
            if not isinstance(s.label, str) or not s.label.strip():
                raise SkeletonFormatError(f"{where}.label: must be a non-empty string")
            if s.track not in tracks:
                raise SkeletonFormatError(f"{where}.track: no track with id {s.track}")
            t = tracks[s.track]
            if not (t.start <= s.start < s.end <= t.end):
                raise SkeletonFormatError(
                    f"{where}: frames [{s.start}, {s.end}) must be non-empty and inside track {s.track}'s "
                    f"frames [{t.start}, {t.end})")
            spans.setdefault(s.track, []).append((s.start, s.end, i))
        for track_id, ss in spans.items():
            ss.sort()
            for (a0, a1, ai), (b0, b1, bi) in zip(ss, ss[1:]):
                if b0 < a1:
                    raise SkeletonFormatError(
                        f"segments[{bi}]: overlaps segments[{ai}] on track {track_id} "
                        f"([{b0}, {b1}) and [{a0}, {a1}))")
        return self

    def labelled_segments(self) -> Iterable[tuple[Segment, np.ndarray]]:
        """Yield each segment with its ``(T, J, C)`` keypoints."""
        for s in self.segments:
            t = self.track(s.track)
            yield s, t.keypoints[s.start - t.start:s.end - t.start]


def _require(obj: dict, key: str, where: str = "") -> Any:
    if key not in obj:
        raise SkeletonFormatError(f"{where}{key}: missing")
    return obj[key]


def _int(v: Any, name: str, minimum: int | None = None) -> int:
    if isinstance(v, bool) or not isinstance(v, (int, float)) or (isinstance(v, float) and not v.is_integer()):
        raise SkeletonFormatError(f"{name}: must be an integer, got {v!r}")
    v = int(v)
    if minimum is not None and v < minimum:
        raise SkeletonFormatError(f"{name}: must be >= {minimum}, got {v}")
    return v


def _keypoints(frames: Any, where: str, joints: int, channels: int) -> np.ndarray:
    if not isinstance(frames, list):
        raise SkeletonFormatError(f"{where}: must be a list of frames")
    out = np.full((len(frames), joints, channels), np.nan, dtype=np.float32)
    out[..., -1] = 0.0
    for f, frame in enumerate(frames):
        if not isinstance(frame, list) or len(frame) != joints:
            got = len(frame) if isinstance(frame, list) else type(frame).__name__
            raise SkeletonFormatError(f"{where}[{f}]: expected a list of {joints} joints, got {got}")
        for j, joint in enumerate(frame):
            if joint is None:
                continue
            if not isinstance(joint, list) or len(joint) != channels:
                raise SkeletonFormatError(
                    f"{where}[{f}][{j}]: expected null or {channels} numbers, got {joint!r}")
            try:
                vals = [float("nan") if v is None else float(v) for v in joint]
            except (TypeError, ValueError):
                raise SkeletonFormatError(f"{where}[{f}][{j}]: expected numbers, got {joint!r}") from None
            score = vals[-1]
            if not math.isfinite(score) or not 0.0 <= score <= 1.0:
                raise SkeletonFormatError(f"{where}[{f}][{j}]: score must be within 0..1, got {score!r}")
            if score > 0 and all(math.isfinite(v) for v in vals[:-1]):
                out[f, j] = vals
    return out


def sequence_from_dict(doc: Any) -> SkeletonSequence:
    """Build and validate a sequence from a parsed JSON document."""
    if not isinstance(doc, dict):
        raise SkeletonFormatError("document: must be a JSON object")
    fmt = _require(doc, "format")
    if fmt != FORMAT:
        raise SkeletonFormatError(f"format: expected {FORMAT!r}, got {fmt!r}")
    joint_set = _require(doc, "joint_set")
    try:
        js = get_joint_set(joint_set)
    except UnknownJointSetError as e:
        raise SkeletonFormatError(f"joint_set: {e}") from None
    space = doc.get("space", "image")
    if space not in SPACES:
        raise SkeletonFormatError(f"space: must be one of {sorted(SPACES)}, got {space!r}")
    channels = SPACES[space]
    fps = doc.get("fps", 30.0)
    if isinstance(fps, bool) or not isinstance(fps, (int, float)):
        raise SkeletonFormatError(f"fps: must be a number, got {fps!r}")
    width = height = None
    if space == "image":
        width = _int(_require(doc, "width"), "width", 1)
        height = _int(_require(doc, "height"), "height", 1)
    tracks_doc = _require(doc, "tracks")
    if not isinstance(tracks_doc, list):
        raise SkeletonFormatError("tracks: must be a list")
    tracks = []
    for i, t in enumerate(tracks_doc):
        where = f"tracks[{i}]."
        if not isinstance(t, dict):
            raise SkeletonFormatError(f"tracks[{i}]: must be an object")
        tracks.append(Track(
            id=_int(_require(t, "id", where), f"{where}id"),
            start=_int(t.get("start", 0), f"{where}start", 0),
            keypoints=_keypoints(_require(t, "keypoints", where), f"{where}keypoints", js.size, channels),
        ))
    segs_doc = doc.get("segments", [])
    if not isinstance(segs_doc, list):
        raise SkeletonFormatError("segments: must be a list")
    segments = []
    for i, s in enumerate(segs_doc):
        where = f"segments[{i}]."
        if not isinstance(s, dict):
            raise SkeletonFormatError(f"segments[{i}]: must be an object")
        label = _require(s, "label", where)
        if not isinstance(label, str):
            raise SkeletonFormatError(f"{where}label: must be a string, got {label!r}")
        segments.append(Segment(track=_int(_require(s, "track", where), f"{where}track"), label=label,
                                start=_int(_require(s, "start", where), f"{where}start", 0),
                                end=_int(_require(s, "end", where), f"{where}end", 0)))
    meta = doc.get("meta", {})
    if not isinstance(meta, dict):
        raise SkeletonFormatError("meta: must be an object")
    return SkeletonSequence(joint_set=js.name, space=space, fps=float(fps), width=width, height=height,
                            tracks=tracks, segments=segments, meta=dict(meta)).validate()


def _round(v: float) -> float:
    return round(float(v), 2)


def _frames_to_json(keypoints: np.ndarray) -> list:
    out = []
    for frame in keypoints:
        joints = []
        for joint in frame:
            if joint[-1] <= 0 or not np.isfinite(joint[:-1]).all():
                joints.append(None)
            else:
                joints.append([_round(v) for v in joint[:-1]] + [round(float(joint[-1]), 3)])
        out.append(joints)
    return out


def sequence_to_dict(seq: SkeletonSequence) -> dict:
    seq.validate()
    doc: dict[str, Any] = {"format": FORMAT, "joint_set": seq.joint_set, "space": seq.space}
    if seq.space == "image":
        doc["width"], doc["height"] = seq.width, seq.height
    doc["fps"] = float(seq.fps)
    doc["tracks"] = [{"id": int(t.id), "start": int(t.start), "keypoints": _frames_to_json(t.keypoints)}
                     for t in seq.tracks]
    doc["segments"] = [s.to_dict() for s in seq.segments]
    if seq.meta:
        doc["meta"] = dict(seq.meta)
    return doc


def read_skeleton_file(source: str | os.PathLike | bytes) -> SkeletonSequence:
    """Read a skeleton-sequence file from a path, or from the bytes of one."""
    if isinstance(source, (bytes, bytearray)):
        raw, name = bytes(source), "upload"
    else:
        path = Path(source)
        try:
            raw = path.read_bytes()
        except FileNotFoundError:
            raise SkeletonFormatError(f"{path}: no such file") from None
        except IsADirectoryError:
            raise SkeletonFormatError(f"{path}: is a directory, expected a skeleton-sequence file") from None
        name = str(path)
    try:
        doc = json.loads(raw.decode("utf-8"))
    except UnicodeDecodeError:
        raise SkeletonFormatError(f"{name}: not UTF-8 text") from None
    except json.JSONDecodeError as e:
        raise SkeletonFormatError(f"{name}: not valid JSON ({e.msg} at line {e.lineno} column {e.colno})") from None
    return sequence_from_dict(doc)


def write_skeleton_file(seq: SkeletonSequence, path: str | os.PathLike) -> Path:
    """Write atomically (temporary file, then rename) so a crash never leaves half a file."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(f".{path.name}.tmp")
    with open(tmp, "w", encoding="utf-8") as f:
        json.dump(sequence_to_dict(seq), f, separators=(",", ":"))
    os.replace(tmp, path)
    return path
