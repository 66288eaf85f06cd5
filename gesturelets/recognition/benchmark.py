"""The real-data gesture benchmark: a detector on real recordings of people it never saw.

What it measures (DESIGN, "Performance budgets": at most 0.5 false events a minute, at least 0.85 of
real gestures found, mean latency at most 0.5 s, the same at 5-30 fps and from 320x240 frames), per
dataset, on fixed held-out splits defined here, with the event rule of :mod:`.event_matching`:

* **PKU-MMD** (Kinect v2, 30 fps, continuous; :func:`~.datasets.load_pku_mmd`): recordings are
  split by :func:`pku_split`, all three views of a recording on one side, and recordings 2k-1 and 2k
  (the same two people) together. False events a minute over the non-target time of every body
  (other actions, idling, transitions, the second person). Recall and latency on the held-out target
  gestures: only recording 0160 (one person, 16 single-person actions) has any, a wave (13) and a
  jump (17) in each of its three views; 0160 is in the **test** part, because it is the only place
  where this dataset can say whether real gestures of an unseen person are found (its other
  14 actions are the hardest negatives here: hopping, cheering, throwing, touching the head...), and
  the pairs beside it (0155/0156, 0165/0166), whose bodies measure close to its person, go with it.
* **MSR Action3D** (Kinect v1, 15 fps, trimmed takes; cross-subject): the test subjects' takes are
  joined into one continuous stream per subject (:func:`msr_streams`). Targets: a01 high arm wave and
  a11 two hand wave -> waving, a10 hand clap -> clapping, a13 bend -> bowing; a02 horizontal arm wave
  is *ignored* (a side-to-side wave: an event "waving" on it is neither wanted nor wrong); the other
  15 actions are negatives.
* **NTU RGB+D** sample (one real drinking take, 30 fps): recall and latency only (no negative time).
* **Videos** (real RGB, through the live pose model; extracted by the ``bench-gestures`` command,
  which owns the pose model): nobody performs the five gestures on purpose, so every event is false.

Conditions: every dataset at 30, 15, 10 and 5 fps where its recording rate allows (decimation of
the skeleton streams, :func:`resample`), and at full size against 320x240 frames (Kinect data: the
pinhole projection at 1920x1080 against 320x240, both rounded to whole pixels — the resolution
alone; videos: extraction at 640 px against 320x240, which is where a pose model loses joints).
Kinect coordinates are un-mirrored (a live camera's view); every track runs on its own through the
detector (``BagOfGesturelets.detect``, the online detector's state machine over batch scores).
"""
from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Callable, Iterable

import numpy as np

from gesturelets.recognition.event_matching import EventTally, match_events, negative_frames
from gesturelets.recognition.model_io import estimator_of
from gesturelets.skeletons.joints import to_canonical
from gesturelets.skeletons.sequence_file import Segment, SkeletonSequence, Track

__all__ = ["GESTURES", "PKU_SPLITS", "MSR_SUBJECTS", "MSR_TARGETS", "MSR_IGNORED", "pku_split", "msr_streams",
           "resample", "round_pixels", "kinect_image", "model_detector", "at_model_rate", "evaluate_events", "Condition", "benchmark_conditions",
           "run_benchmark", "headline"]

GESTURES = ("bowing", "clapping", "drinking", "jumping", "waving")
PKU_SPLITS = ("train", "validation", "test")
# recordings whose bodies measure like 0160's person: kept on its side of the split
_PKU_WITH_0160 = frozenset({155, 156, 160, 165, 166})
MSR_SUBJECTS = {"train": (1, 3, 5), "validation": (7, 9), "test": (2, 4, 6, 8, 10)}
MSR_TARGETS = {"high arm wave": "waving", "two hand wave": "waving", "hand clap": "clapping", "bend": "bowing"}
MSR_IGNORED = ("horizontal arm wave",)
FPS_STEPS = (30.0, 15.0, 10.0, 5.0)
SMALL = (320, 240)


def pku_split(recording: int) -> str:
    """The side of a PKU-MMD recording: its pair ``g = (recording + 1) // 2`` (the same two people)
    goes to test when ``g % 4 == 0``, to validation when ``g % 4 == 2``, else to train; 0160 and the
    pairs beside it to test. On the shared 65 recordings: 12 pairs test (incl. 0160), 6 validation,
    15 train."""
    r = int(recording)
    if r in _PKU_WITH_0160:
        return "test"
    g = ((r + 1) // 2) % 4
    return "test" if g == 0 else "validation" if g == 2 else "train"


def _relabel(seq: SkeletonSequence, names: dict[str, str]) -> SkeletonSequence:
    seq.segments = [Segment(s.track, names.get(s.label, s.label), s.start, s.end) for s in seq.segments]
    return seq


def msr_streams(takes: Iterable[SkeletonSequence], subjects: Iterable[int], seed: int = 0,
                blend_frames: int = 8, names: dict | None = None) -> list[SkeletonSequence]:
    """One continuous stream per subject: the subject's MSR Action3D takes (image space) in a random
    order (``seed`` + subject), each labelled by its action (``names``, default :data:`MSR_TARGETS`,
    renames), joined by ``blend_frames`` frames of linear interpolation from one take's last pose to
    the next one's first (the person walks back to the start pose; without it the jump between takes
    is a huge velocity no real stream has). Blends are negative time."""
    names = MSR_TARGETS if names is None else names
    by_subject: dict[int, list] = {}
    for q in takes:
        by_subject.setdefault(int(q.subject), []).append(q)
    out = []
    for s in sorted(set(int(v) for v in subjects)):
        seqs = sorted(by_subject.get(s, []), key=lambda q: (q.meta.get("action", 0), q.meta.get("take", 0)))
        if not seqs:
            continue
        rng = np.random.default_rng(int(seed) + s)
        order = rng.permutation(len(seqs))
        parts, segments, pos = [], [], 0
        for k, i in enumerate(order):
            q = seqs[int(i)]
            kp = q.tracks[0].keypoints
            if k and blend_frames > 0:
                a, b = parts[-1][-1], kp[0]
                w = (np.arange(1, blend_frames + 1) / (blend_frames + 1))[:, None, None]
                mid = ((1 - w) * a[None] + w * b[None]).astype(np.float32)
                lost = (a[:, -1] <= 0) | (b[:, -1] <= 0)
                mid[:, lost, :-1] = np.nan
                mid[:, lost, -1] = 0.0
                parts.append(mid)
                pos += blend_frames
            parts.append(kp)
            segments.append(Segment(0, names.get(q.segments[0].label, q.segments[0].label), pos, pos + len(kp)))
            pos += len(kp)
        first = seqs[0]
        out.append(SkeletonSequence(
            joint_set=first.joint_set, space=first.space, fps=first.fps, width=first.width, height=first.height,
            tracks=[Track(0, 0, np.concatenate(parts))], segments=segments,
            meta={"dataset": "msr-action3d", "subject": s, "takes": len(seqs), "stream_seed": int(seed)}).validate())
    return out


def resample(seq: SkeletonSequence, fps: float) -> SkeletonSequence:
    """``seq`` at a lower frame rate by decimation: new frame k is old frame ``floor(k * r)``,
    ``r = seq.fps / fps``; tracks and segments keep the frames that remain (a segment
    ``[a, b)`` becomes ``[ceil(a / r), ceil(b / r))``). ``fps`` above the recording's is an error."""
    fps = float(fps)
    if not (fps > 0 and math.isfinite(fps)):
        raise ValueError(f"fps must be a positive number, got {fps!r}")
    if fps > seq.fps * (1 + 1e-9):
        raise ValueError(f"cannot raise {seq.fps:g} fps to {fps:g} fps by decimation")
    r = seq.fps / fps
    if abs(r - 1.0) < 1e-9:
        return seq

    def first_at_or_after(frame: int) -> int:  # the first new frame whose old frame is >= frame
        k = int(math.ceil(frame / r - 1e-9))
        return k if math.floor(k * r + 1e-9) >= frame else k + 1

    tracks, kept = [], {}
    for t in seq.tracks:
        k0, k1 = first_at_or_after(t.start), first_at_or_after(t.end)
        if k1 <= k0:
            continue
        old = np.floor(np.arange(k0, k1) * r + 1e-9).astype(np.int64)
        tracks.append(Track(t.id, k0, t.keypoints[old - t.start]))
        kept[t.id] = (k0, k1)
    segments = []
    for s in seq.segments:
        if s.track not in kept:
            continue
        a, b = first_at_or_after(s.start), first_at_or_after(s.end)
        a, b = max(a, kept[s.track][0]), min(b, kept[s.track][1])
        if b > a:
            segments.append(Segment(s.track, s.label, a, b))
    return SkeletonSequence(joint_set=seq.joint_set, space=seq.space, fps=fps, width=seq.width, height=seq.height,
                            tracks=tracks, segments=segments, meta={**seq.meta, "resampled_from_fps": seq.fps})


def round_pixels(seq: SkeletonSequence) -> SkeletonSequence:
    """Image-space coordinates rounded to whole pixels (what a frame of that size can still tell)."""
    if seq.space != "image":
        raise ValueError("round_pixels applies to image space")
    tracks = []
    for t in seq.tracks:
        kp = t.keypoints.copy()
        kp[..., :2] = np.round(kp[..., :2])
        tracks.append(Track(t.id, t.start, kp))
    return SkeletonSequence(joint_set=seq.joint_set, space=seq.space, fps=seq.fps, width=seq.width,
                            height=seq.height, tracks=tracks, segments=list(seq.segments), meta=dict(seq.meta))


def model_detector(model) -> Callable[[SkeletonSequence], list]:
    """``detect(seq) -> events`` of a gesture model (a ``GestureModel`` or a fitted
    ``BagOfGesturelets``), each track on its own (re-timed to the model's frame rate where it has
    one); another joint set than the model's goes through the canonical joints, as ``gesturelets
    detect`` does."""
    est = estimator_of(model)
    views: dict = {}

    def detect(seq: SkeletonSequence) -> list:
        same = seq.joint_set == est.joint_set
        e = est if same else views.setdefault("canonical", est.with_joint_set("canonical"))
        out = []
        for t in seq.tracks:
            kp = t.keypoints if same else to_canonical(t.keypoints, seq.joint_set)
            out += e.detect(kp, track=t.id, start_frame=t.start, fps=seq.fps)
        return out

    return detect


def at_model_rate(detect: Callable[[SkeletonSequence], list], model_fps: float) -> Callable[[SkeletonSequence], list]:
    """``detect`` fed every track re-timed to ``model_fps`` (:class:`~.frame_rate.FrameRateAdapter`),
    its events mapped back to the source's frame numbers: for a model without a rate of its own (one
    with ``fps`` re-times itself, :func:`model_detector`)."""
    from dataclasses import replace

    from gesturelets.recognition.frame_rate import resample_track

    def run(seq: SkeletonSequence) -> list:
        if abs(seq.fps - model_fps) < 1e-9:
            return detect(seq)
        out = []
        for t in seq.tracks:
            kp, adapter = resample_track(t.keypoints, t.start, seq.fps, model_fps)
            if not len(kp):
                continue
            one = SkeletonSequence(joint_set=seq.joint_set, space=seq.space, fps=float(model_fps), width=seq.width,
                                   height=seq.height, tracks=[Track(t.id, adapter.first_k, kp)], meta=seq.meta)
            for e in detect(one):
                a, b, em = adapter.source_frames(e.start, e.end, e.emitted)
                out.append(replace(e, start=a, end=b, emitted=em))
        return out

    return run


def evaluate_events(detect: Callable[[SkeletonSequence], list], sequences: Iterable[SkeletonSequence],
                    targets: Iterable[str] = GESTURES, ignore: Iterable[str] = ()) -> dict:
    """Run ``detect`` over every sequence and count its events (:class:`~.event_matching.EventTally`)."""
    targets = list(targets)
    tally = EventTally(targets)
    for seq in sequences:
        by_track: dict[int, list] = {}
        for e in detect(seq):
            by_track.setdefault(int(e.track), []).append(e)
        for t in seq.tracks:
            segs = [(s.label, s.start, s.end) for s in seq.segments if s.track == t.id]
            m = match_events(segs, by_track.get(t.id, []), targets, ignore)
            tally.add(m, negative_frames(segs, t.start, t.end, targets, ignore), seq.fps)
    return tally.summary()


@dataclass
class Condition:
    """One benchmark cell: a dataset at one frame rate and image size (``axis`` says which of the
    two the cell varies: ``"fps"`` or ``"size"``), its sequences made on demand."""

    dataset: str
    axis: str
    value: str
    make: Callable[[], list]
    ignore: tuple = ()


def _fps_key(fps: float) -> str:
    return f"{fps:g}"


def kinect_image(seq: SkeletonSequence, size: tuple[int, int] | None = None) -> SkeletonSequence:
    """A Kinect v2 camera-space take in image space: the colour camera's pinhole at ``size`` (None:
    1920x1080; :func:`~.datasets.kinect2_intrinsics`), un-mirrored (a live camera's view)."""
    from gesturelets.recognition.datasets import kinect2_intrinsics, project_pinhole

    if seq.space != "camera":
        raise ValueError("kinect_image takes camera-space sequences")
    f, cx, cy, w, h = kinect2_intrinsics(*(size or (None, None)))
    tracks = []
    for t in seq.tracks:
        kp = project_pinhole(t.keypoints, f, cx, cy)
        kp[..., 0] = w - kp[..., 0]
        tracks.append(Track(t.id, t.start, kp))
    return SkeletonSequence(joint_set=seq.joint_set, space="image", fps=seq.fps, width=w, height=h, tracks=tracks,
                            segments=list(seq.segments), meta={**seq.meta, "mirrored": False})


def _kinect_conditions(name: str, takes: Callable[[], list], native_fps: float, fps_steps, main_fps: float,
                       ignore=()) -> list[Condition]:
    """Camera-space takes: fps steps projected at full size; full size and 320x240 (both rounded to
    whole pixels) at ``main_fps``."""
    cache: dict = {}

    def at(size):
        if size not in cache:
            cache[size] = [kinect_image(q, size) for q in takes()]
        return cache[size]

    out = [Condition(name, "fps", _fps_key(f), lambda f=f: [resample(q, f) for q in at(None)], tuple(ignore))
           for f in fps_steps if f <= native_fps + 1e-9]
    main = min(main_fps, native_fps)
    for label, size in (("full", None), ("320x240", SMALL)):
        out.append(Condition(name, "size", label, lambda size=size: [round_pixels(resample(q, main)) for q in at(size)],
                             tuple(ignore)))
    return out


def benchmark_conditions(*, pku: Callable[[], list] | None = None, msr: Callable[[], list] | None = None,
                         ntu: Callable[[], list] | None = None, videos: dict[str, Callable[[], list]] | None = None,
                         split: str = "test", fps_steps=FPS_STEPS, main_fps: float = 15.0,
                         msr_seed: int = 0) -> list[Condition]:
    """The benchmark's cells for the data given (each a loader, called at most once):

    * ``pku()``: PKU-MMD takes in camera space (any recordings: the ``split``'s are kept,
      :func:`pku_split`), projected at 1920x1080 and 320x240 (:func:`kinect_image`);
    * ``msr()``: MSR Action3D takes in image space, streams of the ``split``'s subjects
      (:data:`MSR_SUBJECTS`), fps steps up to its 15 fps; its frames are 320x240 already (no size axis);
    * ``ntu()``: NTU RGB+D takes in camera space (the drinking sample; its label renamed);
    * ``videos``: ``{"320x240": load, "640": load}``, skeletons extracted from real videos at each
      size (every event false): fps steps at 320x240, sizes at ``main_fps``.
    """
    if split not in PKU_SPLITS:
        raise ValueError(f"split must be one of {', '.join(PKU_SPLITS)}, got {split!r}")
    out: list[Condition] = []
    if pku is not None:
        out += _kinect_conditions("pku-mmd", lambda: [q for q in pku() if pku_split(q.meta["recording"]) == split],
                                  30.0, fps_steps, main_fps)
    if msr is not None:
        cache: dict = {}

        def streams():
            if "s" not in cache:
                cache["s"] = msr_streams(msr(), MSR_SUBJECTS[split], seed=msr_seed)
            return cache["s"]

        out += [Condition("msr-action3d", "fps", _fps_key(f), lambda f=f: [resample(q, f) for q in streams()],
                          MSR_IGNORED) for f in fps_steps if f <= 15.0 + 1e-9]
    if ntu is not None:
        out += _kinect_conditions("ntu-drinking", lambda: [_relabel(q, {"drink water": "drinking"}) for q in ntu()],
                                  30.0, fps_steps, main_fps)
    if videos:
        small = videos.get("320x240")
        if small is not None:
            out += [Condition("videos", "fps", _fps_key(f), lambda f=f: [resample(q, min(f, q.fps)) for q in small()])
                    for f in fps_steps]
        out += [Condition("videos", "size", key, lambda load=load: [resample(q, min(main_fps, q.fps)) for q in load()])
                for key, load in videos.items()]
    return out


def run_benchmark(detect: Callable[[SkeletonSequence], list], conditions: Iterable[Condition],
                  targets: Iterable[str] = GESTURES, progress: Callable[[str], None] | None = None) -> dict:
    """Every condition's :func:`evaluate_events`, as ``{dataset: {axis: {value: summary}}}``."""
    out: dict = {}
    for c in conditions:
        if progress is not None:
            progress(f"{c.dataset} {c.axis} {c.value}")
        out.setdefault(c.dataset, {}).setdefault(c.axis, {})[c.value] = evaluate_events(
            detect, c.make(), targets, c.ignore)
    return out


def headline(results: dict, main_fps: float = 15.0) -> dict:
    """The budget's figures from :func:`run_benchmark`'s results, at ``main_fps`` and 320x240 where a
    dataset has that cell (else its full size): false events a minute over all real negative time,
    recall and mean latency over all target gestures; and over the fps steps the worst recall and the
    most false events a minute of any dataset."""
    false = minutes = found = gestures = 0.0
    lat_sum, lat_n = 0.0, 0
    for name, axes in results.items():
        sizes = axes.get("size", {})
        cell = sizes.get("320x240") or axes.get("fps", {}).get(_fps_key(main_fps)) or next(iter(sizes.values()), None)
        if cell is None:
            continue
        false += cell["false"]
        minutes += cell["negative_minutes"]
        found += cell["found"]
        gestures += cell["gestures"]
        for g in cell["per_gesture"].values():
            if g["latency_s"] is not None:
                lat_sum += g["latency_s"] * g["found"]
                lat_n += g["found"]
    worst_recall, worst_false = {}, {}
    for name, axes in results.items():
        for value, cell in axes.get("fps", {}).items():
            if cell["recall"] is not None:
                worst_recall[name] = min(worst_recall.get(name, 1.0), cell["recall"])
            if cell["false_per_min"] is not None:
                worst_false[name] = max(worst_false.get(name, 0.0), cell["false_per_min"])
    return {"false_per_min": round(false / minutes, 3) if minutes else None,
            "negative_minutes": round(minutes, 2),
            "recall": round(found / gestures, 4) if gestures else None, "gestures": int(gestures),
            "latency_s": round(lat_sum / lat_n, 3) if lat_n else None,
            "worst_recall_over_fps": worst_recall, "worst_false_per_min_over_fps": worst_false}
