"""Dataset loaders: MSR Action3D, NTU RGB+D ``.skeleton``, PKU-MMD, OpenPose JSON folders, skeleton-sequence files.

Everything becomes :class:`~gesturelets.skeletons.sequence_file.SkeletonSequence` objects. MSR Action3D and NTU takes
carry one segment per take labelled by the action name (MSR ``"high arm wave"``, NTU
``"drink water"``) and ``meta`` with ``dataset``, ``subject`` (an int: MSR ``sNN``, NTU ``Pnnn``;
``seq.subject`` reads it), ``action`` (int code), ``take``/``file`` and, for NTU, ``setup``,
``camera``, ``replication``, ``body_ids``. PKU-MMD takes are continuous recordings of many actions
(see :func:`load_pku_mmd`).

Mirroring: both Kinect datasets label joints from the person's point of view but their images are
mirror images (MSR depth pixels and NTU colour pixels show the person's right side on the image's
right; a normal camera, and so MoveNet/OpenPose on it, shows it on the left). The loaders keep the
coordinates as recorded and set ``meta["mirrored"] = True``; ``mirror=True`` un-mirrors image-space
data (x -> width - x, joint labels kept), which matches a live camera. (This is not the left/right
*augmentation* of :func:`~.joints.mirror`, which also swaps the labels.)

Missing joints: MSR stores zeros (and now and then garbage such as 2147480000) for joints it lost,
and a Kinect *confidence* that is 0 for inferred joints (the neck, spine, hip centre and feet of
almost every frame) although their coordinates are good. So a joint is missing only when its
coordinates are invalid; present joints get score ``0.5 + 0.5 * confidence``. NTU: tracking state
2 (tracked) -> score 1, 1 (inferred) -> 0.5, 0 (not tracked) -> missing.
"""
from __future__ import annotations

import json
import math
import os
import re
import tarfile
from pathlib import Path
from typing import Iterable

import numpy as np

from gesturelets.skeletons.joints import get_joint_set, to_canonical
from gesturelets.skeletons.sequence_file import Segment, SkeletonFormatError, SkeletonSequence, Track, read_skeleton_file

__all__ = [
    "DatasetError", "MSR_ACTIONS", "NTU_ACTIONS", "PKU_ACTIONS", "PKU_TARGETS", "PKU_INTERACTIONS", "KNOWN_PREFIXES",
    "MSR_KNOWN_BAD", "load_data", "load_msr_action3d", "load_ntu_skeleton", "load_pku_mmd", "load_openpose_json",
    "load_skeleton_files", "kinect2_intrinsics", "PKU_TAKE",
    "labelled_examples", "project_pinhole", "negative_runs", "negative_chunks", "target_labels",
    "NEGATIVE_CHUNK_S", "NEGATIVE_MARGIN_S", "NEGATIVE_LABEL",
]

#: negative time is cut into examples of this many seconds (about a gesture's length: a window the
#: detector could fire on)
NEGATIVE_CHUNK_S = 3.0
#: target segments are widened by this much before the time around them counts as negative
#: (labelled edges are a few frames off; the motion before a wave is not a non-wave)
NEGATIVE_MARGIN_S = 0.25
#: the label negative examples get (the estimator's neutral class)
NEGATIVE_LABEL = "neutral"


class DatasetError(SkeletonFormatError):
    """An unusable dataset spec or a malformed dataset file (message names the file, line, field).

    A :class:`SkeletonFormatError`, so the CLI reports it as one line."""


MSR_ACTIONS = {
    1: "high arm wave", 2: "horizontal arm wave", 3: "hammer", 4: "hand catch", 5: "forward punch",
    6: "high throw", 7: "draw x", 8: "draw tick", 9: "draw circle", 10: "hand clap", 11: "two hand wave",
    12: "side boxing", 13: "bend", 14: "forward kick", 15: "side kick", 16: "jogging", 17: "tennis swing",
    18: "tennis serve", 19: "golf swing", 20: "pick up & throw",
}

# The takes listed in the dataset's error_data.txt (used where the file is not beside the data).
MSR_KNOWN_BAD = frozenset({
    "a07_s04_e01", "a13_s02_e02", "a13_s02_e03", "a13_s06_e01", "a13_s06_e02", "a13_s06_e03", "a13_s08_e02",
    "a13_s09_e01", "a13_s09_e02", "a13_s09_e03", "a13_s10_e02", "a14_s03_e01", "a20_s02_e01", "a20_s02_e02",
    "a20_s02_e03", "a20_s06_e01", "a20_s07_e01", "a20_s07_e03",
})

NTU_ACTIONS = dict(enumerate([
    "drink water", "eat meal/snack", "brushing teeth", "brushing hair", "drop", "pickup", "throw",
    "sitting down", "standing up (from sitting position)", "clapping", "reading", "writing",
    "tear up paper", "wear jacket", "take off jacket", "wear a shoe", "take off a shoe", "wear on glasses",
    "take off glasses", "put on a hat/cap", "take off a hat/cap", "cheer up", "hand waving",
    "kicking something", "reach into pocket", "hopping (one foot jumping)", "jump up",
    "make a phone call/answer phone", "playing with phone/tablet", "typing on a keyboard",
    "pointing to something with finger", "taking a selfie", "check time (from watch)",
    "rub two hands together", "nod head/bow", "shake head", "wipe face", "salute", "put the palms together",
    "cross hands in front (say stop)", "sneeze/cough", "staggering", "falling", "touch head (headache)",
    "touch chest (stomachache/heart pain)", "touch back (backache)", "touch neck (neckache)",
    "nausea or vomiting condition", "use a fan (with hand or paper)/feeling warm",
    "punching/slapping other person", "kicking other person", "pushing other person",
    "pat on back of other person", "point finger at the other person", "hugging other person",
    "giving something to other person", "touch other person's pocket", "handshaking",
    "walking towards each other", "walking apart from each other",
], start=1))

# PKU-MMD phase 1 action names (its actions.csv; used where the file is not beside the data)
PKU_ACTIONS = dict(enumerate([
    "bow", "brushing hair", "brushing teeth", "check time (from watch)", "cheer up", "clapping",
    "cross hands in front (say stop)", "drink water", "drop", "eat meal/snack", "falling",
    "giving something to other person", "hand waving", "handshaking", "hopping (one foot jumping)",
    "hugging other person", "jump up", "kicking other person", "kicking something",
    "make a phone call/answer phone", "pat on back of other person", "pickup", "playing with phone/tablet",
    "point finger at the other person", "pointing to something with finger", "punching/slapping other person",
    "pushing other person", "put on a hat/cap", "put something inside pocket", "reading", "rub two hands together",
    "salute", "sitting down", "standing up", "take off a hat/cap", "take off glasses", "take off jacket",
    "take out something from pocket", "taking a selfie", "tear up paper", "throw", "touch back (backache)",
    "touch chest (stomachache/heart pain)", "touch head (headache)", "touch neck (neckache)", "typing on a keyboard",
    "use a fan (with hand or paper)/feeling warm", "wear jacket", "wear on glasses", "wipe face", "writing",
], start=1))
# the PKU-MMD actions that are this project's gestures, by default named as the gestures
PKU_TARGETS = {1: "bowing", 6: "clapping", 8: "drinking", 13: "waving", 17: "jumping"}
# the two-person actions: both bodies act (and both get the label)
PKU_INTERACTIONS = frozenset({12, 14, 16, 18, 21, 24, 26, 27})

KNOWN_PREFIXES = ("msr-action3d", "ntu", "pku-mmd", "openpose-json")

_MSR_NAME = re.compile(r"a(\d\d)_s(\d\d)_e(\d\d)_skeleton(3D)?\.txt$", re.IGNORECASE)
_NTU_NAME = re.compile(r"S(\d{3})C(\d{3})P(\d{3})R(\d{3})A(\d{3})", re.IGNORECASE)
_OPENPOSE_FRAME = re.compile(r"(\d+)_keypoints\.json$")
# a PKU-MMD take's file name (skeleton and label files alike): recording NNNN, view L/M/R
PKU_TAKE = re.compile(r"(\d{4})-([LMR])\.txt$", re.IGNORECASE)
# Kinect v1 depth camera at 320x240 (MSR Action3D): focal length in pixels, principal point.
KINECT1_320 = (285.63, 160.0, 120.0, 320, 240)
# Camera space -> Kinect v2 colour pixels (NTU RGB+D): focal length, principal point, size. Least-squares
# fit of NTU's own colorX/colorY against x/z, y/z on the shared sample (the colour camera sits a few cm
# beside the depth camera, which shifts the principal point); < 1 px median error there.
KINECT2_COLOUR = (1052.0, 976.4, 567.3, 1920, 1080)


def _missing_path(path: Path, what: str) -> FileNotFoundError:
    return FileNotFoundError(f"{what}: {path} does not exist")


# --------------------------------------------------------------------------------------------
# helpers

def project_pinhole(poses: np.ndarray, focal: float, cx: float, cy: float) -> np.ndarray:
    """Camera-space ``(T, J, 4)`` (x, y up, z away, score) -> image-space ``(T, J, 3)`` pixels.

    ``u = cx + f x / z``, ``v = cy - f y / z``; joints with z <= 0 become missing."""
    poses = np.asarray(poses, np.float32)
    x, y, z, s = poses[..., 0], poses[..., 1], poses[..., 2], poses[..., 3]
    with np.errstate(divide="ignore", invalid="ignore"):
        u = cx + focal * x / z
        v = cy - focal * y / z
    out = np.stack([u, v, s], -1).astype(np.float32)
    bad = ~(z > 0) | ~np.isfinite(u) | ~np.isfinite(v) | (s <= 0)
    out[bad, :2] = np.nan
    out[bad, 2] = 0
    return out


def _unmirror(seq: SkeletonSequence) -> None:
    if seq.space != "image":
        raise ValueError("mirror=True applies to image space only")
    for t in seq.tracks:   # flip the image only: the person's right hand stays their right hand
        t.keypoints = t.keypoints.copy()
        t.keypoints[..., 0] = seq.width - t.keypoints[..., 0]
    seq.meta["mirrored"] = False


def _trim(kp: np.ndarray) -> tuple[np.ndarray, int]:
    """Drop all-missing frames at both ends; returns (keypoints, frames dropped at the start)."""
    seen = (kp[..., -1] > 0).any(axis=1)
    if not seen.any():
        return kp[:0], 0
    first, last = int(np.argmax(seen)), len(seen) - int(np.argmax(seen[::-1]))
    return kp[first:last], first


# --------------------------------------------------------------------------------------------
# MSR Action3D

def _msr_parse(text: str, name: str, variant: str) -> np.ndarray:
    lines = text.splitlines()
    rows = []
    for i, line in enumerate(lines, 1):
        parts = line.split()
        if not parts:
            continue
        if len(parts) != 4:
            raise DatasetError(f"{name}: line {i}: expected 4 numbers (x y z confidence), got {len(parts)}")
        try:
            rows.append([float(p) for p in parts])
        except ValueError:
            raise DatasetError(f"{name}: line {i}: not a number in {line.strip()!r}") from None
    if len(rows) % 20:
        raise DatasetError(f"{name}: {len(rows)} joint lines is not a whole number of 20-joint frames")
    a = np.asarray(rows, np.float64).reshape(-1, 20, 4)
    xyz, conf = a[..., :3], a[..., 3]
    if variant == "screen":
        ok = ((xyz[..., :2] != 0).any(-1) & (np.abs(xyz[..., 0]) < 10000) & (np.abs(xyz[..., 1]) < 10000)
              & np.isfinite(xyz).all(-1))
        out = np.empty(a.shape[:2] + (3,), np.float32)
        out[..., :2] = xyz[..., :2]
    else:
        ok = (xyz != 0).any(-1) & (np.abs(xyz) < 100).all(-1) & np.isfinite(xyz).all(-1) & (xyz[..., 2] > 0)
        out = np.empty(a.shape[:2] + (4,), np.float32)
        out[..., :3] = xyz
    out[..., -1] = 0.5 + 0.5 * np.clip(conf, 0, 1)
    out[~ok, :-1] = np.nan
    out[~ok, -1] = 0
    return out


def _msr_members(path: Path, variant: str | None):
    """Yield (file name, text) for every MSR take in a folder or .tar.gz; also the error list text."""
    if path.is_dir():
        archives = sorted(path.glob("*.tar.gz")) + sorted(path.glob("*.tgz"))
        files = sorted(p for p in path.rglob("*.txt") if _MSR_NAME.search(p.name))
        if not files and archives:
            want = "real3d" if variant == "real3d" else "screen"
            pick = [a for a in archives if ("real3d" in a.name.lower()) == (want == "real3d")]
            if not pick:
                raise DatasetError(f"msr-action3d: {path} has no {want} archive among "
                                   f"{', '.join(a.name for a in archives)}")
            yield from _msr_members(pick[0], variant)
            return
        for f in files:
            yield f.name, f.read_text(encoding="utf-8", errors="replace")
        return
    try:
        tf = tarfile.open(path, "r:*")
    except (tarfile.TarError, OSError) as e:
        raise DatasetError(f"msr-action3d: {path}: not a readable tar archive ({e})") from None
    with tf:
        for m in tf:
            if m.isfile() and _MSR_NAME.search(os.path.basename(m.name)):
                yield os.path.basename(m.name), tf.extractfile(m).read().decode("utf-8", "replace")


_MSR_JS = get_joint_set("msr20")
_MSR_LEGS = [(_MSR_JS.index("l_" + n), _MSR_JS.index("r_" + n)) for n in ("knee", "ankle", "foot")]


def _fix_leg_swaps(kp: np.ndarray) -> int:
    """Swap left/right knee, ankle and foot in frames where both the knees and the ankles lie on the
    other side of the hips (x from left hip to right hip has the opposite sign): the Kinect labelled
    the legs the wrong way round (MSR subject 2 in most of its frames). In place; returns the count."""
    x = kp[..., 0]
    hip = np.sign(x[:, _MSR_JS.index("r_hip")] - x[:, _MSR_JS.index("l_hip")])
    knee = np.sign(x[:, _MSR_LEGS[0][1]] - x[:, _MSR_LEGS[0][0]])
    ankle = np.sign(x[:, _MSR_LEGS[1][1]] - x[:, _MSR_LEGS[1][0]])
    bad = (hip != 0) & (knee == -hip) & (ankle == -hip)      # NaN signs compare False: left alone
    for a, b in _MSR_LEGS:
        kp[bad, a], kp[bad, b] = kp[bad, b].copy(), kp[bad, a].copy()
    return int(bad.sum())


def _msr_error_list(path: Path) -> set[str]:
    bad = set(MSR_KNOWN_BAD)
    for folder in ([path] if path.is_dir() else []) + [path.parent]:
        f = folder / "error_data.txt"
        if f.is_file():
            for tok in f.read_text(errors="replace").split():
                m = _MSR_NAME.search(tok) or re.match(r"(a\d\d_s\d\d_e\d\d)", tok)
                if m:
                    bad.add(m.group(0)[:11].lower())
            break
    return bad


def load_msr_action3d(path, variant: str | None = None, *, project: bool = False, mirror: bool = False,
                      skip_bad: bool = True, fix_leg_swaps: bool = True,
                      report: dict | None = None) -> list[SkeletonSequence]:
    """MSR Action3D takes from a folder (extracted files, or holding the archives) or a .tar.gz.

    variant: ``"screen"`` (``skel20``: u, v pixels of the 320x240 depth image -> msr20 image space)
    or ``"real3d"`` (metres -> msr20 camera space, or pinhole-projected to 320x240 with
    ``project=True``). Default: ``real3d`` for a Real3D archive or ``*_skeleton3D.txt`` files,
    else ``screen``. Skips the takes of ``error_data.txt`` (and the built-in copy of that list),
    and takes with no valid joint at all; all-missing frames at either end are trimmed. fps 15.
    ``fix_leg_swaps`` (default on) swaps the legs back in frames where the Kinect labelled them the
    wrong way round (knees and ankles both on the other side of the hips: 64 % of subject 2's frames,
    at most 3 % of anyone else's); ``meta["leg_swaps_fixed"]`` counts them.
    ``report``, if given, receives ``loaded``, ``skipped`` ({take: reason}) and ``per_subject``.
    """
    path = Path(path)
    if not path.exists():
        raise _missing_path(path, "msr-action3d")
    if variant not in (None, "screen", "real3d"):
        raise ValueError(f"msr-action3d variant must be 'screen' or 'real3d', got {variant!r}")
    bad = _msr_error_list(path) if skip_bad else set()
    out, skipped = [], {}
    for name, text in _msr_members(path, variant):
        m = _MSR_NAME.search(name)
        take = name[:11].lower()
        var = variant or ("real3d" if m.group(4) else "screen")
        if bool(m.group(4)) != (var == "real3d"):
            continue   # a folder holding both variants: keep the requested one
        if take in bad:
            skipped[take] = "listed in error_data.txt"
            continue
        kp, first = _trim(_msr_parse(text, name, var))
        if len(kp) == 0:
            skipped[take] = "no valid joint in any frame"
            continue
        fixed = _fix_leg_swaps(kp) if fix_leg_swaps else 0
        a, s, e = (int(g) for g in m.groups()[:3])
        space = "camera"
        width = height = None
        if var == "screen":
            space, width, height = "image", 320, 240
        elif project:
            f, cx, cy, width, height = KINECT1_320
            kp, space = project_pinhole(kp, f, cx, cy), "image"
        seq = SkeletonSequence(
            joint_set="msr20", space=space, fps=15.0, width=width, height=height,
            tracks=[Track(0, 0, kp)], segments=[Segment(0, MSR_ACTIONS.get(a, f"a{a:02d}"), 0, len(kp))],
            meta={"dataset": "msr-action3d", "variant": var, "subject": s, "action": a, "take": e, "file": name,
                  "trimmed_start": first, "leg_swaps_fixed": fixed, "mirrored": True})
        if mirror and space == "image":
            _unmirror(seq)
        out.append(seq.validate())
    if not out and not skipped:
        raise DatasetError(f"msr-action3d: no aAA_sSS_eEE_skeleton*.txt takes found in {path}")
    out.sort(key=lambda q: (q.meta["action"], q.meta["subject"], q.meta["take"]))
    if report is not None:
        per = {}
        for q in out:
            per[q.subject] = per.get(q.subject, 0) + 1
        report.update(loaded=len(out), skipped=dict(sorted(skipped.items())), per_subject=dict(sorted(per.items())))
    return out


# --------------------------------------------------------------------------------------------
# NTU RGB+D

_NTU_COORDS = {"image": (5, 7), "depth": (3, 5), "camera": (0, 3)}


def _parse_ntu(text: str, name: str, space: str) -> tuple[int, dict[int, list]]:
    """Returns (frames, {body_id: [(frame, (25, C) array), ...]}) in order of first appearance."""
    lines = text.splitlines()
    pos = 0

    def nxt(what: str) -> list[str]:
        nonlocal pos
        while pos < len(lines) and not lines[pos].strip():
            pos += 1
        if pos >= len(lines):
            raise DatasetError(f"{name}: line {pos + 1}: unexpected end of file, expected {what}")
        pos += 1
        return lines[pos - 1].split()

    def num(tok: str, what: str, kind=float):
        try:
            return kind(tok)
        except ValueError:
            raise DatasetError(f"{name}: line {pos}: {what}: not a number: {tok!r}") from None

    n_frames = num(nxt("the frame count")[0], "frame count", int)
    c0, c1 = _NTU_COORDS[space]
    bodies: dict[int, list] = {}
    for f in range(n_frames):
        n_bodies = num(nxt(f"the body count of frame {f}")[0], f"frame {f} body count", int)
        for b in range(n_bodies):
            info = nxt(f"body {b} of frame {f}")
            if len(info) < 10:
                raise DatasetError(f"{name}: line {pos}: body info of frame {f}: expected 10 values, got {len(info)}")
            body_id = num(info[0], "body id", int)
            n_joints = num(nxt("the joint count")[0], "joint count", int)
            if n_joints != 25:
                raise DatasetError(f"{name}: line {pos}: expected 25 joints, got {n_joints}")
            arr = np.empty((25, c1 - c0 + 1), np.float32)
            for j in range(25):
                vals = nxt(f"joint {j}")
                if len(vals) != 12:
                    raise DatasetError(f"{name}: line {pos}: joint {j} of frame {f}: expected 12 values "
                                       f"(x y z depthX depthY colorX colorY qw qx qy qz trackingState), "
                                       f"got {len(vals)}")
                arr[j, :-1] = [num(v, f"joint {j}") for v in vals[c0:c1]]
                state = num(vals[11], "trackingState", int)
                arr[j, -1] = {2: 1.0, 1: 0.5}.get(state, 0.0)
            bad = (arr[:, -1] <= 0) | ~np.isfinite(arr[:, :-1]).all(1) | (arr[:, :-1] == 0).all(1)
            arr[bad, :-1] = np.nan
            arr[bad, -1] = 0
            bodies.setdefault(body_id, []).append((f, arr))
    return n_frames, bodies


def load_ntu_skeleton(path, space: str = "image", *, project: bool = False,
                      mirror: bool = False) -> list[SkeletonSequence]:
    """NTU RGB+D / NTU 120 ``.skeleton`` files (one file, or every one in a folder, sorted).

    space: ``"image"`` (colour pixels, 1920x1080, the default), ``"depth"`` (depth pixels,
    512x424) or ``"camera"`` (metres; with ``project=True`` pinhole-projected with the Kinect v2
    colour intrinsics to 1920x1080). Every body becomes a track (ids 0, 1, ... in order of first
    appearance; Kinect body ids in ``meta["body_ids"]``), spanning its first to its last frame
    (frames it is absent in are missing). One segment per track labelled by the action name
    (``A001`` -> ``"drink water"``; unknown codes -> ``"A123"``). fps 30.
    """
    path = Path(path)
    if not path.exists():
        raise _missing_path(path, "ntu")
    if space not in _NTU_COORDS:
        raise ValueError(f"ntu space must be one of {', '.join(_NTU_COORDS)}, got {space!r}")
    files = sorted(path.rglob("*.skeleton")) if path.is_dir() else [path]
    if not files:
        raise DatasetError(f"ntu: no .skeleton files in {path}")
    out = []
    for f in files:
        n_frames, bodies = _parse_ntu(f.read_text(encoding="utf-8", errors="replace"), str(f), space)
        m = _NTU_NAME.search(f.name)
        codes = dict(zip(("setup", "camera", "subject", "replication", "action"),
                         (int(g) for g in m.groups()))) if m else {}
        action = codes.get("action")
        label = NTU_ACTIONS.get(action, f"A{action:03d}") if action else None
        tracks, segments = [], []
        for tid, (body_id, frames) in enumerate(bodies.items()):
            first, last = frames[0][0], frames[-1][0]
            C = frames[0][1].shape[1]
            kp = np.full((last - first + 1, 25, C), np.nan, np.float32)
            kp[..., -1] = 0
            for fr, arr in frames:
                kp[fr - first] = arr
            tracks.append(Track(tid, first, kp))
            if label and (kp[..., -1] > 0).any():
                segments.append(Segment(tid, label, first, last + 1))
        sp, width, height = space, None, None
        if space == "image":
            sp, width, height = "image", 1920, 1080
        elif space == "depth":
            sp, width, height = "image", 512, 424
        elif project:
            fo, cx, cy, width, height = KINECT2_COLOUR
            for t in tracks:
                t.keypoints = project_pinhole(t.keypoints, fo, cx, cy)
            sp = "image"
        seq = SkeletonSequence(joint_set="ntu25", space=sp, fps=30.0, width=width, height=height, tracks=tracks,
                               segments=segments,
                               meta={"dataset": "ntu", "file": f.name, "body_ids": [int(b) for b in bodies],
                                     "frames": n_frames, "mirrored": True, **codes})
        if mirror and sp == "image":
            _unmirror(seq)
        out.append(seq.validate())
    return out


# --------------------------------------------------------------------------------------------
# PKU-MMD

def kinect2_intrinsics(width: int | None = None, height: int | None = None) -> tuple[float, float, float, int, int]:
    """The Kinect v2 colour camera as a pinhole ``(focal, cx, cy, width, height)`` for images of
    ``width`` x ``height`` pixels (default its own 1920x1080): focal length and the principal point's
    offset from the image centre scaled by ``width / 1920``, so the horizontal field of view stays the
    camera's; ``height`` defaults to ``width * 9 / 16`` (a 4:3 size sees a little more above and below)."""
    f0, cx0, cy0, w0, h0 = KINECT2_COLOUR
    if width is None and height is None:
        return KINECT2_COLOUR
    if width is None:
        raise ValueError("give width (or both width and height) for the projection's image size")
    width = int(width)
    height = int(round(width * h0 / w0)) if height is None else int(height)
    if width < 16 or height < 16:
        raise ValueError(f"projection image size {width}x{height} is too small (16 px per side at least)")
    k = width / w0
    return f0 * k, width / 2 + (cx0 - w0 / 2) * k, height / 2 + (cy0 - h0 / 2) * k, width, height


def _pku_skeleton(text: str, name: str) -> np.ndarray:
    """A PKU-MMD skeleton file -> ``(frames, 2 bodies, 25 joints, 3)`` float32 metres (zeros kept)."""
    import warnings

    rows = [i for i, line in enumerate(text.splitlines(), 1) if line.strip()]
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # numpy warns (and will raise) where a number does not parse
        try:
            vals = np.fromstring(text, dtype=np.float32, sep=" ")
            ok = vals.size == 150 * len(rows)
        except (ValueError, DeprecationWarning):
            ok = False
    if ok:
        return vals.reshape(len(rows), 2, 25, 3)
    for i, line in enumerate(text.splitlines(), 1):  # the slow path only finds the culprit
        parts = line.split()
        if not parts:
            continue
        if len(parts) != 150:
            raise DatasetError(f"{name}: line {i}: expected 150 numbers (2 bodies x 25 joints x (x y z)), "
                               f"got {len(parts)}")
        for p in parts:
            try:
                float(p)
            except ValueError:
                raise DatasetError(f"{name}: line {i}: not a number: {p!r}") from None
    raise DatasetError(f"{name}: unreadable numbers")  # pragma: no cover - every bad line is caught above


def _pku_labels(text: str, name: str) -> list[tuple[int, int, int, int]]:
    """Lines ``action,start,end,confidence`` (1-based inclusive frames) -> (action, start, end
    exclusive, line) with 0-based frames."""
    out = []
    for i, line in enumerate(text.splitlines(), 1):
        if not line.strip():
            continue
        parts = [p.strip() for p in line.split(",")]
        if len(parts) not in (3, 4):
            raise DatasetError(f"{name}: line {i}: expected action,start,end,confidence, got {line.strip()!r}")
        try:
            action, first, last = (int(p) for p in parts[:3])
        except ValueError:
            raise DatasetError(f"{name}: line {i}: action, start and end must be integers, got {line.strip()!r}") from None
        if action < 1 or first < 1 or last < first:
            raise DatasetError(f"{name}: line {i}: expected action >= 1 and frames 1 <= start <= end, "
                               f"got {line.strip()!r}")
        out.append((action, first - 1, last, i))
    return out


def _pku_actions(text: str, name: str) -> dict[int, str]:
    out = {}
    for i, line in enumerate(text.splitlines(), 1):
        parts = line.split(",", 1)
        if len(parts) != 2 or not parts[0].strip().isdigit():
            if i == 1 or not line.strip():
                continue  # the header
            raise DatasetError(f"{name}: line {i}: expected id,action name, got {line.strip()!r}")
        out[int(parts[0])] = parts[1].strip().strip('"')
    return out


def _pku_members(path: Path, keep):
    """Yield ``(kind, key, name, text)``: kind ``"actions"``, ``"skeleton"`` or ``"labels"``, key
    ``(recording, view)`` (None for actions.csv), for a dataset folder or a tar archive read once, in
    order. A file named NNNN-V.txt is a label file when its folder's name says "label", else a skeleton
    file. ``keep(key)`` skips the takes it rejects before reading them."""
    def classify(member: str):
        base = os.path.basename(member)
        if base.lower() == "actions.csv":
            return "actions", None
        m = PKU_TAKE.search(base)
        if not m:
            return None, None
        kind = "labels" if "label" in os.path.basename(os.path.dirname(member)).lower() else "skeleton"
        return kind, (int(m.group(1)), m.group(2).upper())

    if path.is_dir():
        for f in sorted(path.rglob("*")):
            kind, key = classify(str(f.relative_to(path)))
            if kind and f.is_file() and (key is None or keep(key)):
                yield kind, key, str(f), f.read_text(encoding="utf-8", errors="replace")
        return
    try:
        tf = tarfile.open(path, "r|*")  # a stream: the archive is decompressed once, front to back
    except (tarfile.TarError, OSError) as e:
        raise DatasetError(f"pku-mmd: {path}: not a readable tar archive ({e})") from None
    with tf:
        try:
            for m in tf:
                kind, key = classify(m.name)
                if kind and m.isfile() and (key is None or keep(key)):
                    yield kind, key, f"{path}:{m.name}", tf.extractfile(m).read().decode("utf-8", "replace")
        except (tarfile.TarError, OSError, EOFError) as e:
            raise DatasetError(f"pku-mmd: {path}: damaged archive ({e})") from None


def _pku_motion(xyz: np.ndarray, present: np.ndarray) -> float:
    """Mean joint displacement per frame (metres) of one body over a stretch of frames where it is present."""
    ok = present[1:] & present[:-1]
    if not ok.any():
        return 0.0
    d = np.linalg.norm(np.diff(xyz, axis=0), axis=-1).sum(axis=-1)
    return float(d[ok].mean())


def load_pku_mmd(path, *, space: str = "image", width: int | None = None, height: int | None = None,
                 mirror: bool = False, targets: dict | None = None, recordings=None, views=None,
                 report: dict | None = None) -> list[SkeletonSequence]:
    """PKU-MMD takes (continuous Kinect v2 recordings, 30 fps) from the dataset's own folders or a tar archive.

    Layout: skeleton files ``NNNN-V.txt`` (recording NNNN, view L/M/R; a line a frame: 2 bodies x 25
    joints x (x, y, z) metres, NTU joint order; an absent body is all zeros) in one folder, label files
    of the same names (``action,start,end,confidence``, 1-based inclusive frames) in a folder whose name
    says "label", and optionally ``actions.csv`` (``id,name``; default :data:`PKU_ACTIONS`). A tar
    archive of that layout (``.tar.xz``, ``.tar.gz``, ...) is streamed once, front to back.

    * Both bodies become tracks, id 0 and 1 by their slot in the file, each from its first to its last
      frame with any joint (frames between without it are missing); an all-zero joint is missing,
      present joints score 1. ntu25 joints; ``space="image"`` (default): projected to Kinect v2 colour
      pixels (1920x1080, or ``width`` x ``height`` with :func:`kinect2_intrinsics`; mirrored like NTU's
      colour video, ``meta["mirrored"]``; ``mirror=True`` flips to a normal camera's view);
      ``"camera"``: metres.
    * Segments: 0-based [start, end); labels ``targets`` (default :data:`PKU_TARGETS`: actions 1, 6, 8,
      13, 17 -> bowing, clapping, drinking, waving, jumping), every other action its own name. The
      dataset does not say whose action a label is: a two-person action (:data:`PKU_INTERACTIONS`)
      labels every body present in it (both act), any other action the present body that moves most
      during it (the one doing it; the other, if any, stands by). A segment is clipped to its body's
      frames; a label past the end of the recording is clipped to it (``report["clipped"]``).
    * ``recordings`` (numbers) and ``views`` (``"L"``, ``"M"``, ``"R"``) load only those takes.
    * ``meta``: ``dataset``, ``recording``, ``view``, ``name`` (``"0005-L"``), ``file``, ``frames``,
      ``actions`` (PKU codes per segment) and ``subject``: PKU-MMD gives no subject ids, but
      recordings 2k-1 and 2k show the same two people (their bone lengths match; e.g. 0005 and 0006),
      so ``subject`` is that pair, ``(recording + 1) // 2``, and a grouped split keeps them together.
    """
    path = Path(path)
    if not path.exists():
        raise _missing_path(path, "pku-mmd")
    if space not in ("image", "camera"):
        raise ValueError(f"pku-mmd space must be 'image' or 'camera', got {space!r}")
    if space == "camera" and (width or height or mirror):
        raise ValueError("pku-mmd: width/height/mirror apply to image space only")
    intr = kinect2_intrinsics(width, height) if space == "image" else None
    names = {int(k): str(v) for k, v in (PKU_TARGETS if targets is None else targets).items()}
    want_rec = None if recordings is None else {int(r) for r in recordings}
    want_view = None if views is None else {str(v).upper() for v in views}
    if want_view is not None and want_view - {"L", "M", "R"}:
        raise ValueError(f"pku-mmd views are L, M and R, got {', '.join(sorted(want_view))}")

    def keep(key):
        return (want_rec is None or key[0] in want_rec) and (want_view is None or key[1] in want_view)

    actions = dict(PKU_ACTIONS)
    skeletons: dict[tuple, tuple[str, np.ndarray]] = {}
    labels: dict[tuple, tuple[str, list]] = {}
    for kind, key, name, text in _pku_members(path, keep):
        if kind == "actions":
            actions.update(_pku_actions(text, name))
        elif kind == "skeleton":
            skeletons[key] = (name, _pku_skeleton(text, name))
        else:
            labels[key] = (name, _pku_labels(text, name))
    if not skeletons:
        what = "" if want_rec is None and want_view is None else " (of the recordings/views asked for)"
        raise DatasetError(f"pku-mmd: no NNNN-V.txt skeleton files found in {path}{what}")
    out, clipped = [], 0
    unlabelled = sorted(f"{r:04d}-{v}" for r, v in skeletons if (r, v) not in labels)
    for key in sorted(skeletons):
        name, raw = skeletons[key]
        n_frames = len(raw)
        joint_ok = (raw != 0).any(axis=-1)               # (T, 2, 25)
        present = joint_ok.any(axis=-1)                  # (T, 2)
        tracks, spans = [], {}
        for b in range(2):
            seen = np.flatnonzero(present[:, b])
            if not len(seen):
                continue
            first, last = int(seen[0]), int(seen[-1]) + 1
            kp = np.empty((last - first, 25, 4), np.float32)
            kp[..., :3] = raw[first:last, b]
            kp[..., 3] = 1.0
            bad = ~joint_ok[first:last, b]
            kp[bad, :3] = np.nan
            kp[bad, 3] = 0.0
            if intr is not None:
                kp = project_pinhole(kp, *intr[:3])
            tracks.append(Track(b, first, kp))
            spans[b] = (first, last)
        segments, codes = [], []
        label_name, rows = labels.get(key, (None, []))
        taken: dict[int, list] = {}
        for action, a, e, line in rows:
            if a >= n_frames:
                raise DatasetError(f"{label_name}: line {line}: starts at frame {a + 1}, after the recording's "
                                   f"last frame ({n_frames})")
            if e > n_frames:
                e, clipped = n_frames, clipped + 1
            inside = [b for b in spans if present[a:e, b].any()]
            if action not in PKU_INTERACTIONS and len(inside) > 1:
                inside = [max(inside, key=lambda b: _pku_motion(raw[a:e, b], present[a:e, b]))]
            for b in inside:
                s0, s1 = max(a, spans[b][0]), min(e, spans[b][1])
                if s1 <= s0:
                    continue
                for o0, o1, oline in taken.get(b, []):
                    if s0 < o1 and o0 < s1:
                        raise DatasetError(f"{label_name}: line {line}: frames {a + 1}-{e} overlap the action "
                                           f"of line {oline} on body {b}")
                taken.setdefault(b, []).append((s0, s1, line))
                segments.append(Segment(b, names.get(action, actions.get(action, f"action {action}")), s0, s1))
                codes.append(action)
        order = sorted(range(len(segments)), key=lambda i: (segments[i].track, segments[i].start))
        rec, view = key
        sp, w, h = ("image", intr[3], intr[4]) if intr is not None else ("camera", None, None)
        seq = SkeletonSequence(
            joint_set="ntu25", space=sp, fps=30.0, width=w, height=h, tracks=tracks,
            segments=[segments[i] for i in order],
            meta={"dataset": "pku-mmd", "recording": rec, "view": view, "name": f"{rec:04d}-{view}",
                  "file": os.path.basename(name.rsplit(":", 1)[-1]), "frames": n_frames,
                  "subject": (rec + 1) // 2, "actions": [codes[i] for i in order], "labelled": key in labels,
                  # every action of a labelled take is labelled: the time between them is neither
                  "fully_labelled": key in labels,
                  **({"mirrored": True} if sp == "image" else {})})
        if mirror:
            _unmirror(seq)
        out.append(seq.validate())
    if report is not None:
        report.update(loaded=len(out), frames=int(sum(q.meta["frames"] for q in out)),
                      segments=int(sum(len(q.segments) for q in out)), clipped=clipped, unlabelled=unlabelled,
                      labels_without_skeleton=sorted(f"{r:04d}-{v}" for r, v in labels if (r, v) not in skeletons))
    return out


# --------------------------------------------------------------------------------------------
# OpenPose JSON

_BODY25_TO_OP18 = [0, 1, 2, 3, 4, 5, 6, 7, 9, 10, 11, 12, 13, 14, 15, 16, 17, 18]
_SIZES = [(320, 240), (640, 360), (640, 480), (1280, 720), (1920, 1080), (2560, 1440), (3840, 2160)]


def load_openpose_json(folder, *, fps: float = 30.0, width: int | None = None, height: int | None = None,
                       label: str | None = None) -> SkeletonSequence:
    """A folder of OpenPose per-frame ``*_keypoints.json`` (BODY_25 or COCO-18) -> openpose18.

    Frames are numbered by the number before ``_keypoints.json`` (else by sorted order, from 0).
    People become tracks by OpenPose's ``person_id`` where it tracked them (not -1), else by their
    index in each frame's ``people`` list. OpenPose stores no image size: give ``width``/``height``,
    or the smallest common size holding every point is used (``meta["size_inferred"]``).
    ``label``: one segment per track with that label (the files carry no labels).
    """
    folder = Path(folder)
    if not folder.exists():
        raise _missing_path(folder, "openpose-json")
    if not folder.is_dir():
        raise DatasetError(f"openpose-json: {folder} is not a folder of *_keypoints.json files")
    files = sorted(folder.glob("*_keypoints.json")) or sorted(folder.glob("*.json"))
    if not files:
        raise DatasetError(f"openpose-json: no *_keypoints.json files in {folder}")
    numbered = [_OPENPOSE_FRAME.search(f.name) for f in files]
    if all(numbered):
        idx = [int(m.group(1)) for m in numbered]
        base = min(idx)
        frame_of = {f: i - base for f, i in zip(files, idx)}
    else:
        frame_of = {f: i for i, f in enumerate(files)}
    people: dict[tuple, dict[int, np.ndarray]] = {}
    for f in files:
        try:
            doc = json.loads(f.read_text(encoding="utf-8"))
        except (UnicodeDecodeError, json.JSONDecodeError) as e:
            raise DatasetError(f"{f}: not valid JSON ({e})") from None
        plist = doc.get("people") if isinstance(doc, dict) else None
        if not isinstance(plist, list):
            raise DatasetError(f"{f}: people: missing or not a list")
        for k, person in enumerate(plist):
            kps = person.get("pose_keypoints_2d") if isinstance(person, dict) else None
            if not isinstance(kps, list) or len(kps) not in (75, 54):
                n = len(kps) if isinstance(kps, list) else type(kps).__name__
                raise DatasetError(f"{f}: people[{k}].pose_keypoints_2d: expected 75 (BODY_25) or 54 (COCO-18) "
                                   f"numbers, got {n}")
            try:
                a = np.asarray(kps, np.float32).reshape(-1, 3)
            except (TypeError, ValueError):
                raise DatasetError(f"{f}: people[{k}].pose_keypoints_2d: not all numbers") from None
            if len(a) == 25:
                a = a[_BODY25_TO_OP18]
            a = a.copy()
            bad = (a[:, 2] <= 0) | ~np.isfinite(a).all(1)
            a[bad, :2] = np.nan
            a[bad, 2] = 0
            a[:, 2] = np.clip(a[:, 2], 0, 1)
            pid = person.get("person_id", -1)
            pid = pid[0] if isinstance(pid, list) and pid else pid
            key = ("id", int(pid)) if isinstance(pid, (int, float)) and pid >= 0 else ("index", k)
            people.setdefault(key, {})[frame_of[f]] = a
    tracks, segments = [], []
    for tid, (key, frames) in enumerate(sorted(people.items(), key=lambda kv: (min(kv[1]), kv[0]))):
        first, last = min(frames), max(frames)
        kp = np.full((last - first + 1, 18, 3), np.nan, np.float32)
        kp[..., 2] = 0
        for fr, a in frames.items():
            kp[fr - first] = a
        tracks.append(Track(tid, first, kp))
        if label:
            segments.append(Segment(tid, label, first, last + 1))
    inferred = width is None or height is None
    if inferred:
        pts = np.concatenate([t.keypoints[..., :2][t.keypoints[..., 2] > 0] for t in tracks] or [np.zeros((0, 2))])
        mx, my = (pts.max(0) if len(pts) else (1, 1))
        width, height = next(((w, h) for w, h in _SIZES if mx < w and my < h),
                             (int(math.ceil(mx)) + 1, int(math.ceil(my)) + 1))
    return SkeletonSequence(joint_set="openpose18", space="image", fps=float(fps), width=int(width),
                            height=int(height), tracks=tracks, segments=segments,
                            meta={"dataset": "openpose-json", "folder": folder.name, "size_inferred": inferred,
                                  "track_keys": [f"{k}:{v}" for k, v in sorted(people, key=lambda x: x)]}
                            ).validate()


# --------------------------------------------------------------------------------------------
# skeleton-sequence files and the spec dispatcher

def load_skeleton_files(path) -> list[SkeletonSequence]:
    """A skeleton-sequence file, or every ``*.json`` skeleton-sequence file under a folder (sorted)."""
    path = Path(path)
    if not path.exists():
        raise _missing_path(path, "skeleton-sequence data")
    if path.is_file():
        seq = read_skeleton_file(path)
        seq.meta.setdefault("file", path.name)
        return [seq]
    files = sorted(p for p in path.rglob("*.json") if not p.name.startswith("."))
    if not files:
        raise DatasetError(f"{path}: no skeleton-sequence *.json files")
    out = []
    for f in files:
        try:
            seq = read_skeleton_file(f)
        except SkeletonFormatError as e:
            msg = str(e)
            raise SkeletonFormatError(msg if msg.startswith(str(f)) else f"{f}: {msg}") from None
        seq.meta.setdefault("file", str(f.relative_to(path)))
        out.append(seq)
    return out


def _sniff(path: Path) -> str | None:
    """Guess the dataset kind of a plain path: 'msr-action3d', 'ntu', 'pku-mmd', 'openpose-json' or None."""
    name = path.name.lower()
    if path.is_file():
        if name.endswith(".skeleton"):
            return "ntu"
        if _MSR_NAME.search(path.name) or (name.endswith((".tar.gz", ".tgz")) and "msr" in name):
            return "msr-action3d"
        if ".tar" in name and "pku" in name:
            return "pku-mmd"
        return None
    if _is_pku_folder(path):
        return "pku-mmd"
    if any(path.glob("*_keypoints.json")):
        return "openpose-json"
    if any(path.glob("*.skeleton")):
        return "ntu"
    if any(_MSR_NAME.search(p.name) for p in path.glob("*.txt")) or any(path.glob("MSRAction3D*.tar.gz")) \
            or any(_MSR_NAME.search(p.name) for p in path.glob("*/*.txt")):
        return "msr-action3d"
    return None


def _is_pku_folder(path: Path) -> bool:
    """A PKU-MMD folder: NNNN-V.txt files in a folder (itself or one or two levels down) beside a label folder."""
    for sub in [path, *path.glob("*"), *path.glob("*/*")]:
        if sub.is_dir() and "label" in sub.name.lower() and any(PKU_TAKE.search(p.name) for p in sub.glob("*.txt")):
            return True
    return False


def load_data(spec, **options) -> list[SkeletonSequence]:
    """Load one data spec: ``"msr-action3d:PATH"``, ``"ntu:PATH"``, ``"pku-mmd:PATH"``, ``"openpose-json:PATH"``, or a plain
    path to a skeleton-sequence file or a folder of them (a plain path to MSR/NTU/OpenPose data is
    recognised too). ``options`` go to the loader (e.g. ``variant="real3d"``, ``project=True``,
    ``space="camera"``, ``mirror=True``, ``width=``/``height=``/``fps=`` for OpenPose).
    """
    if isinstance(spec, (list, tuple)):
        return [s for one in spec for s in load_data(one, **options)]
    text = os.fspath(spec)
    m = re.match(r"^([A-Za-z][A-Za-z0-9_-]+):(.*)$", text)
    kind, path = None, Path(text)
    if m and not Path(text).exists() and len(m.group(1)) > 1:
        kind, path = m.group(1).lower(), Path(m.group(2))
        if kind not in KNOWN_PREFIXES:
            raise DatasetError(f"unknown data spec prefix {m.group(1)!r} in {text!r}; known prefixes: "
                               f"{', '.join(p + ':PATH' for p in KNOWN_PREFIXES)}, or a skeleton-sequence "
                               f"file/folder path")
    if not path.exists():
        raise _missing_path(path, kind or "data")
    if kind is None:
        kind = _sniff(path)
    if kind == "msr-action3d":
        return load_msr_action3d(path, **options)
    if kind == "ntu":
        return load_ntu_skeleton(path, **options)
    if kind == "pku-mmd":
        return load_pku_mmd(path, **options)
    if kind == "openpose-json":
        return [load_openpose_json(path, **options)]
    if options:
        raise TypeError(f"skeleton-sequence files take no options, got {', '.join(options)}")
    return load_skeleton_files(path)


def target_labels(sequences: Iterable[SkeletonSequence]) -> list[str]:
    """The gesture labels of ``sequences``' segments: every label but the neutral one and ``other``
    / ``other:...`` (what the estimator learns as gestures when not told its labels)."""
    from gesturelets.recognition.estimator import is_negative_label

    return sorted({g.label for s in sequences for g in s.segments
                   if g.label != NEGATIVE_LABEL and not is_negative_label(g.label)})


def negative_runs(seq: SkeletonSequence, targets: Iterable[str], *, margin_s: float = NEGATIVE_MARGIN_S,
                  min_s: float = 0.5) -> list[tuple[int, int, np.ndarray]]:
    """The negative time of a continuous recording: each stretch of a track outside every segment of
    ``targets`` on that track (each widened by ``margin_s``), as ``(track id, first frame, (T, J, C)
    keypoints)``; other actions, idling, transitions and a body that performs no target all count.
    Frames where the body is unseen stay inside a stretch (the detector skips them) but a stretch
    starts and ends seen; stretches under ``min_s`` are left out."""
    targets = set(targets)
    margin = int(round(float(margin_s) * seq.fps))
    shortest = max(1, int(round(float(min_s) * seq.fps)))
    out = []
    for t in seq.tracks:
        n = len(t.keypoints)
        free = np.ones(n, bool)
        for g in seq.segments:
            if g.track == t.id and g.label in targets:
                free[max(0, g.start - t.start - margin):max(0, min(n, g.end - t.start + margin))] = False
        seen = (t.keypoints[..., -1] > 0).any(axis=1)
        edges = np.diff(np.r_[0, free.astype(np.int8), 0])
        for a, b in zip(np.flatnonzero(edges == 1).tolist(), np.flatnonzero(edges == -1).tolist()):
            on = np.flatnonzero(seen[a:b])
            if not len(on):
                continue
            a, b = a + int(on[0]), a + int(on[-1]) + 1
            if b - a >= shortest:
                out.append((t.id, t.start + a, t.keypoints[a:b]))
    return out


def negative_chunks(sequences: Iterable[SkeletonSequence], targets: Iterable[str] | None = None, *,
                    seconds: float = NEGATIVE_CHUNK_S, margin_s: float = NEGATIVE_MARGIN_S,
                    joint_set: str | None = None):
    """Negative examples from continuous recordings: their :func:`negative_runs` cut into pieces of
    ``seconds`` (a last piece under half of that joins the one before it). ``targets``: the gestures
    (default :func:`target_labels` of the sequences). Returns ``(X, groups)`` as
    :func:`labelled_examples` does (``joint_set="canonical"`` maps every sequence to the canonical
    joints)."""
    seqs = list(sequences)
    targets = target_labels(seqs) if targets is None else list(targets)
    X, groups = [], []
    for i, seq in enumerate(seqs):
        size = max(2, int(round(float(seconds) * seq.fps)))
        subj = seq.subject
        for _, _, kp in negative_runs(seq, targets, margin_s=margin_s):
            if joint_set == "canonical":
                kp = to_canonical(kp, seq.joint_set)
            elif joint_set is not None and joint_set != seq.joint_set:
                raise ValueError(f"sequence {i} uses joint set {seq.joint_set!r}, not {joint_set!r}; pass "
                                 f"joint_set='canonical' to map every set onto the canonical joints")
            cuts = list(range(0, len(kp), size))
            if len(cuts) > 1 and len(kp) - cuts[-1] < size // 2:
                cuts.pop()
            for a, b in zip(cuts, cuts[1:] + [len(kp)]):
                X.append(np.asarray(kp[a:b], np.float32))
                groups.append(f"seq{i}" if subj is None else subj)
    return X, groups


def labelled_examples(sequences: Iterable[SkeletonSequence], labels=None, *, joint_set: str | None = None,
                      min_frames: int = 1, negatives: bool = False, targets: Iterable[str] | None = None,
                      negative_s: float = NEGATIVE_CHUNK_S):
    """Every labelled segment as a training example.

    Returns ``(X, y, groups)``: ``X`` a list of ``(T, J, C)`` float32 arrays, ``y`` an array of labels,
    ``groups`` an array of subjects (``seq.subject``; a sequence without one is its own group,
    ``"seq<i>"``) for grouped cross-validation. ``labels``: keep only these labels. ``joint_set``:
    ``"canonical"`` maps every sequence to the canonical set (needed to mix joint sets); otherwise
    all sequences must share one joint set and space. Segments shorter than ``min_frames`` are dropped.

    ``negatives=True``: the negative time of every sequence marked fully labelled
    (``meta["fully_labelled"]``: its unlabelled time holds no gesture) is added as examples of
    :data:`NEGATIVE_LABEL`, cut by :func:`negative_chunks` outside the segments of ``targets``
    (default: ``labels`` but the negative ones, else :func:`target_labels`).
    """
    sequences = list(sequences)
    keep = set(labels) if labels is not None else None
    X, y, groups = [], [], []
    kinds = set()
    for i, seq in enumerate(sequences):
        for seg, kp in seq.labelled_segments():
            if keep is not None and seg.label not in keep:
                continue
            if len(kp) < min_frames:
                continue
            if joint_set == "canonical":
                kp = to_canonical(kp, seq.joint_set)
                kinds.add(("canonical", seq.space))
            elif joint_set is not None and joint_set != seq.joint_set:
                raise ValueError(f"sequence {i} uses joint set {seq.joint_set!r}, not {joint_set!r}; pass "
                                 f"joint_set='canonical' to map every set onto the canonical joints")
            else:
                kinds.add((seq.joint_set, seq.space))
            X.append(np.asarray(kp, np.float32))
            y.append(seg.label)
            subj = seq.subject
            groups.append(f"seq{i}" if subj is None else subj)
        if len(kinds) > 1:
            raise ValueError(f"sequences mix joint sets/spaces {sorted(kinds)}; pass joint_set='canonical' "
                             f"(and use one space)")
    if negatives:
        if targets is None:
            targets = (target_labels(sequences) if keep is None else
                       [l for l in keep if l in set(target_labels(sequences))])
        for i, seq in enumerate(sequences):
            if (seq.meta or {}).get("fully_labelled"):
                NX, _ = negative_chunks([seq], targets, seconds=negative_s, joint_set=joint_set)
                X += NX
                y += [NEGATIVE_LABEL] * len(NX)
                groups += [f"seq{i}" if seq.subject is None else seq.subject] * len(NX)
    return X, np.asarray(y, dtype=object), np.asarray(groups, dtype=object)


if __name__ == "__main__":  # pragma: no cover - quick summary: python -m gesturelets.recognition.datasets SPEC
    import sys
    for sp in sys.argv[1:]:
        info: dict = {}
        seqs = load_msr_action3d(sp.split(":", 1)[-1], report=info) if sp.startswith("msr") else load_data(sp)
        print(sp, len(seqs), info)
