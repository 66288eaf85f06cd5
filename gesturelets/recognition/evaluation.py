"""Evaluation protocols.

* ``recognition``: every labelled segment classified on its own → accuracy, per-class recall and the
  confusion matrix.
* ``streams`` (the paper's protocol): the test segments are concatenated in random order into one
  long stream per repeat, the detector runs over each stream (the online state machine over batch
  scores, identical to :class:`~.online.OnlineDetector`), and Ward et al.'s segment metrics are
  computed per target class over all repeats: positive time splits into tpr + uer + usr + fr + dr,
  negative time into tnr + oer + osr + mr + ir. Also the mean observational latency
  (``emitted - end`` of the matched gesture, seconds; ``end`` exclusive) and, per class, event
  counts: gestures with an event (``correct``), without (``missed``), events on no gesture of theirs
  (``false``) and second events on one gesture (``repeated``), with the event ``recall`` and false
  events per minute.
* ``continuous``: the same metrics on each labelled track as it was recorded (no concatenation):
  what a robot watching one person sees (:func:`evaluate_continuous`).

Labels the model does not know count as its neutral class where it has one (and are otherwise
skipped in ``recognition``, negative time in ``streams``).

``streams`` and ``continuous`` also give 95 % intervals (``intervals``) of every class's tpr and tnr
and of the false alarms a minute, by bootstrap over the test items: the clips (``streams``; each
frame's segment type counts for the clip it lies in, over all repeats) or the tracks
(``continuous``). The detector's output stays as it was; the items are drawn again with
replacement (:func:`bootstrap_intervals`). Why: one training seed moves a gesture's tpr by up to
0.1 and two test sets of 3000 clips by 0.04, so a figure without its spread says little.
"""
from __future__ import annotations

import math
from pathlib import Path
from typing import Callable, Iterable

import numpy as np

from gesturelets.recognition.cancellation import Cancelled
from gesturelets.recognition.live import estimator_of, recording_reader
from gesturelets.skeletons.joints import to_canonical
from gesturelets.skeletons.sequence_file import SkeletonSequence
from gesturelets.recognition.ward import (NEGATIVE_RATES, NEGATIVE_TYPES, POSITIVE_RATES, POSITIVE_TYPES, RATES, SEGMENT_TYPES, frame_types,
                   rates_from_counts)

__all__ = ["evaluate_recognition", "evaluate_streams", "evaluate_continuous", "bootstrap_intervals",
           "format_annex_table", "plot_pies"]

INTERVAL_RESAMPLES = 1000
_POSITIVE = [SEGMENT_TYPES.index(k) for k in POSITIVE_TYPES]
_NEGATIVE = [SEGMENT_TYPES.index(k) for k in NEGATIVE_TYPES]


def _examples(model, sequences):
    """The labelled segments of ``sequences`` as the model reads them, and the negative time of those
    marked fully labelled in neutral pieces: (X, y, frame rate, estimator)."""
    from gesturelets.recognition.datasets import labelled_examples

    seqs = list(sequences)
    est, canonical = recording_reader(model, {s.joint_set for s in seqs})
    X, y, _ = labelled_examples(seqs, joint_set="canonical" if canonical else None, negatives=True)
    return X, [str(v) for v in y], _fps(seqs), est


def _fps(seqs: list) -> float:
    return float(np.median([s.fps for s in seqs])) if seqs else 30.0


def _map_label(est, label: str):
    classes = set(map(str, est.classes_))
    if label in classes:
        return label
    if est.neutral_index_ >= 0:
        return str(est.classes_[est.neutral_index_])
    return None


def _tick(progress, cancelled, done, total):
    if cancelled is not None and cancelled():
        raise Cancelled("evaluation cancelled")
    if progress is not None:
        progress(done, total)


def evaluate_recognition(model, sequences: Iterable[SkeletonSequence], progress: Callable | None = None,
                         cancelled: Callable | None = None) -> dict:
    X, y, _, est = _examples(estimator_of(model), sequences)
    pairs = [(x, _map_label(est, l)) for x, l in zip(X, y)]
    pairs = [(x, l) for x, l in pairs if l is not None]
    if not pairs:
        raise ValueError("no test segment has a label the model knows "
                         f"({', '.join(map(str, est.classes_))})")
    labels = [str(c) for c in est.classes_]
    pred = []
    step = max(1, len(pairs) // 50)
    for i in range(0, len(pairs), step):
        pred += [str(p) for p in est.predict([x for x, _ in pairs[i:i + step]])]
        _tick(progress, cancelled, min(i + step, len(pairs)), len(pairs))
    truth = [l for _, l in pairs]
    idx = {l: i for i, l in enumerate(labels)}
    mat = np.zeros((len(labels), len(labels)), dtype=int)
    for t, p in zip(truth, pred):
        mat[idx[t], idx[p]] += 1
    per_class = {}
    for l in labels:
        n = int(mat[idx[l]].sum())
        if n:
            per_class[l] = {"accuracy": round(float(mat[idx[l], idx[l]] / n), 4), "support": n}
    acc = float(np.trace(mat) / mat.sum())
    return {"protocol": "recognition", "accuracy": round(acc, 4), "examples": int(mat.sum()),
            "skipped": len(X) - len(pairs), "per_class": per_class,
            "confusion": {"labels": labels, "matrix": mat.tolist()}}


class _Tally:
    """Ward counts, event counts and latencies over recordings: each one track's keypoints with its
    labelled spans; frames outside every span are negative time for every class."""

    def __init__(self, est, present: list[str], fps: float):
        self.est, self.present, self.fps = est, present, fps
        self.latencies: list[float] = []
        self.events = {c: {"correct": 0, "false": 0, "missed": 0, "repeated": 0} for c in present}
        # per test item (clip or recording): segment-type frame counts per class, frames, false events;
        # summed over the items they are the Ward counts of every recording (``ward.frame_types``)
        self.items: dict[int, list] = {}

    def add(self, keypoints: np.ndarray, segs: list[tuple[str | None, int, int]], items=None):
        """One recording. ``items``: the test item each frame belongs to (``(T,)`` ints, the same
        item in several recordings adds up); default, the recording is one new item."""
        n_frames = len(keypoints)
        lab = np.empty(n_frames, dtype=object)
        for label, a, b in segs:
            lab[a:b] = label
        if items is None:
            items = np.full(n_frames, max(self.items) + 1 if self.items else 0)
        uniq, inv = np.unique(np.asarray(items), return_inverse=True)
        n_types = len(SEGMENT_TYPES)
        counts = np.zeros((len(uniq), len(self.present), n_types), np.int64)
        false = np.zeros(len(uniq), np.int64)
        found = self.est.detect(keypoints)
        for ci, c in enumerate(self.present):
            d = np.zeros(n_frames, dtype=bool)
            for e in found:
                if e.label == c:
                    d[max(0, e.start):min(n_frames, e.end)] = True
            counts[:, ci] = np.bincount(inv * n_types + frame_types(lab == c, d),
                                        minlength=len(uniq) * n_types).reshape(len(uniq), n_types)
        hit = set()
        for e in found:
            if e.label not in self.events:
                continue
            match = [i for i, (l, a, b) in enumerate(segs) if l == e.label and a < e.end and e.start < b]
            if match:
                i = match[0]
                if i in hit:
                    self.events[e.label]["repeated"] += 1
                else:
                    hit.add(i)
                    self.events[e.label]["correct"] += 1
                    self.latencies.append((e.emitted - segs[i][2]) / self.fps)
            else:
                self.events[e.label]["false"] += 1
                if n_frames:
                    false[inv[min(max(e.start, 0), n_frames - 1)]] += 1
        for i, (l, a, b) in enumerate(segs):
            if l in self.events and i not in hit:
                self.events[l]["missed"] += 1
        frames = np.bincount(inv, minlength=len(uniq))
        for k, u in enumerate(uniq.tolist()):
            acc = self.items.setdefault(u, [np.zeros_like(counts[k]), 0, 0])
            acc[0] += counts[k]
            acc[1] += int(frames[k])
            acc[2] += int(false[k])

    def result(self, protocol: str, **extra) -> dict:
        keys = sorted(self.items)
        counts = np.stack([self.items[k][0] for k in keys])  # (items, classes, segment types)
        frames = np.array([self.items[k][1] for k in keys])
        per_class = {}
        for ci, c in enumerate(self.present):
            rates = rates_from_counts(dict(zip(SEGMENT_TYPES, counts[:, ci].sum(axis=0).tolist())))
            per_class[c] = {k: (round(float(v), 4) if not math.isnan(v) else None) for k, v in rates.items()}
        minutes = frames.sum() / self.fps / 60.0
        for v in self.events.values():
            # what a robot notices: the share of gestures with an event at all (Ward's tpr counts the
            # gesture's frames that events cover), and false events per minute of stream
            n = v["correct"] + v["missed"]
            v["recall"] = round(v["correct"] / n, 4) if n else None
            v["false_per_min"] = round(v["false"] / minutes, 3) if minutes else None
        false_alarms = sum(v["false"] for v in self.events.values())
        intervals = bootstrap_intervals(counts, frames, np.array([self.items[k][2] for k in keys]), self.fps,
                                        self.present, seed=int(extra.get("seed", 0)))
        return {"protocol": protocol, "per_class": per_class,
                "latency_s": round(float(np.mean(self.latencies)), 3) if self.latencies else None,
                **extra, "frames": int(frames.sum()), "fps": self.fps, "events": self.events,
                "false_alarms_per_min": round(false_alarms / minutes, 3) if minutes else None,
                "intervals": intervals}


def _percentiles(v: np.ndarray, digits: int) -> list | None:
    v = v[np.isfinite(v)]
    if not len(v):
        return None
    lo, hi = np.percentile(v, [2.5, 97.5])
    return [round(float(lo), digits), round(float(hi), digits)]


def bootstrap_intervals(counts: np.ndarray, frames: np.ndarray, false: np.ndarray, fps: float,
                        classes: list[str], resamples: int = INTERVAL_RESAMPLES, seed: int = 0) -> dict:
    """95 % percentile intervals of each class's tpr and tnr and of the false alarms a minute, over
    ``resamples`` draws with replacement of the test items. ``counts`` ``(n, C, 10)``: each item's
    frames of each segment type (``SEGMENT_TYPES``) per class; ``frames`` ``(n,)`` its frames;
    ``false`` ``(n,)`` its false events (of any class)."""
    n = len(frames)
    rng = np.random.default_rng(seed)
    draws = rng.integers(0, n, size=(int(resamples), n))
    weights = np.zeros((int(resamples), n))
    np.add.at(weights, (np.repeat(np.arange(int(resamples)), n), draws.ravel()), 1.0)
    total = np.tensordot(weights, counts.astype(np.float64), axes=(1, 0))  # (resamples, C, 10)
    pos = total[..., _POSITIVE].sum(-1)
    neg = total[..., _NEGATIVE].sum(-1)
    with np.errstate(invalid="ignore", divide="ignore"):
        tpr = total[..., SEGMENT_TYPES.index("tp")] / pos
        tnr = total[..., SEGMENT_TYPES.index("tn")] / neg
        fa = (weights @ false) / ((weights @ frames) / fps / 60.0)
    return {"confidence": 0.95, "items": int(n), "resamples": int(resamples),
            "per_class": {c: {"tpr": _percentiles(tpr[:, i], 4), "tnr": _percentiles(tnr[:, i], 4)}
                          for i, c in enumerate(classes)},
            "false_alarms_per_min": _percentiles(fa, 3)}


def _targets_present(est, mapped: list, every: bool = False) -> list[str]:
    """The model's gestures the test data has; ``every``: all of them (negative time of fully
    labelled recordings tests every gesture's false events)."""
    neutral = str(est.classes_[est.neutral_index_]) if est.neutral_index_ >= 0 else None
    targets = [str(c) for c in est.classes_ if str(c) != neutral]
    present = targets if every else [c for c in targets if c in mapped]
    if not present:
        raise ValueError(f"the test data has none of the model's gestures ({', '.join(targets)})")
    return present


def evaluate_streams(model, sequences: Iterable[SkeletonSequence], repeats: int = 10, seed: int = 0,
                     progress: Callable | None = None, cancelled: Callable | None = None) -> dict:
    X, y, fps, est = _examples(estimator_of(model), sequences)
    if not X:
        raise ValueError("no labelled test segments to build streams from")
    repeats = int(repeats)
    if repeats < 1:
        raise ValueError("repeats must be >= 1")
    mapped = [_map_label(est, l) for l in y]
    tally = _Tally(est, _targets_present(est, mapped), fps)
    rng = np.random.default_rng(seed)
    for r in range(repeats):
        order = rng.permutation(len(X))
        segs, pos = [], 0
        for k in order:
            segs.append((mapped[k], pos, pos + len(X[k])))
            pos += len(X[k])
        tally.add(np.concatenate([X[k] for k in order]), segs,
                  items=np.repeat(order, [len(X[k]) for k in order]))
        _tick(progress, cancelled, r + 1, repeats)
    return tally.result("streams", repeats=repeats, seed=int(seed))


def evaluate_continuous(model, sequences: Iterable[SkeletonSequence], progress: Callable | None = None,
                        cancelled: Callable | None = None) -> dict:
    """Each labelled track as it was recorded (no concatenation, no shuffling): the detector runs
    over the whole track and Ward's metrics compare its events with the track's segments; every
    frame outside a segment (transitions, unlabelled time) is negative time for every class. A
    sequence marked fully labelled (``meta["fully_labelled"]``) runs every track, those without a
    segment too (a second person, a recording of no gesture).

    Why beside ``streams``: the paper's protocol joins trimmed clips of different people, so the
    share of standing-still time is the share of neutral clips (a tenth of the synthetic test set),
    and every seam is a jump to another person; a robot mostly watches one person standing, with
    gestures in between. A recording of that (``gesturelets synth --streams``, or a labelled session
    of one's own) measured as it is says what a user will see."""
    est = estimator_of(model)
    seqs = [s for s in sequences if s.segments or (s.meta or {}).get("fully_labelled")]
    if not seqs:
        raise ValueError("no sequence has labelled segments to compare the detector's events with (nor is "
                         "marked fully labelled)")
    est, canonical = recording_reader(est, {s.joint_set for s in seqs})
    fps = _fps(seqs)
    recordings = []
    for seq in seqs:
        every = (seq.meta or {}).get("fully_labelled")
        for track_id in sorted({t.id for t in seq.tracks} if every else {g.track for g in seq.segments}):
            track = seq.track(track_id)
            kp = to_canonical(track.keypoints, seq.joint_set) if canonical else track.keypoints
            segs = [(_map_label(est, g.label), g.start - track.start, g.end - track.start)
                    for g in seq.segments if g.track == track_id]
            recordings.append((np.asarray(kp, np.float32), segs))
    tally = _Tally(est, _targets_present(est, [l for _, segs in recordings for l, _, _ in segs],
                                         every=any((s.meta or {}).get("fully_labelled") for s in seqs)), fps)
    for i, (kp, segs) in enumerate(recordings):
        tally.add(kp, segs)
        _tick(progress, cancelled, i + 1, len(recordings))
    return tally.result("continuous", tracks=len(recordings))


def format_annex_table(result: dict) -> str:
    """The paper's Annex 1 form: one row per class, positive-time rates | negative-time rates; then,
    where the result counts events, the gestures that got an event (of all) and false events per
    minute."""
    per = result["per_class"]
    events = result.get("events") or {}
    head = ["class"] + list(POSITIVE_RATES) + ["|"] + list(NEGATIVE_RATES)
    width = max([len("class")] + [len(c) for c in per]) + 1
    line = " ".join([head[0].ljust(width)] + [h.rjust(6) for h in head[1:]])
    lines = [line + ("  |     events  fa/min" if events else "")]
    fmt = lambda v: "   n/a" if v is None else f"{v:6.3f}"
    for c, rates in per.items():
        row = [c.ljust(width)] + [fmt(rates.get(k)) for k in POSITIVE_RATES] + ["     |"] + \
              [fmt(rates.get(k)) for k in NEGATIVE_RATES]
        e = events.get(c)
        if e:
            fa = e.get("false_per_min")
            row += ["     |", f"{e['correct']}/{e['correct'] + e['missed']}".rjust(10),
                    "   n/a" if fa is None else f"{fa:6.2f}"]
        lines.append(" ".join(row))
    extra = []
    if result.get("latency_s") is not None:
        extra.append(f"mean observational latency (emitted - end) {result['latency_s']:.3f} s")
    if result.get("repeats"):
        extra.append(f"{result['repeats']} repeats, {result.get('frames', 0)} frames")
    elif result.get("tracks"):
        extra.append(f"{result['tracks']} tracks as recorded, {result.get('frames', 0)} frames")
    if result.get("false_alarms_per_min") is not None:
        extra.append(f"{result['false_alarms_per_min']} false alarms / min")
    return "\n".join(lines + ([";  ".join(extra)] if extra else []) + _interval_lines(result, width))


def _interval_lines(result: dict, width: int) -> list[str]:
    iv = result.get("intervals")
    if not iv:
        return []
    items = "tracks" if result.get("protocol") == "continuous" else "clips"
    span = lambda v, d: "n/a" if v is None else f"{v[0]:.{d}f}-{v[1]:.{d}f}"
    out = [f"{round(iv['confidence'] * 100)} % intervals (bootstrap over {iv['items']} {items}, "
           f"{iv['resamples']} resamples):"]
    for c, v in iv["per_class"].items():
        out.append(f"{c.ljust(width)} tpr {span(v.get('tpr'), 3)}  tnr {span(v.get('tnr'), 3)}")
    out.append(f"false alarms / min {span(iv.get('false_alarms_per_min'), 2)}")
    return out


def plot_pies(result: dict, directory) -> list[Path]:
    """The paper's pie charts: per class, positive time and negative time. PNG files; returns paths."""
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    d = Path(directory)
    d.mkdir(parents=True, exist_ok=True)
    out = []
    for c, rates in result["per_class"].items():
        fig, axes = plt.subplots(1, 2, figsize=(8, 4))
        for ax, keys, title in ((axes[0], POSITIVE_RATES, "positive time"), (axes[1], NEGATIVE_RATES, "negative time")):
            vals = [max(0.0, rates.get(k) or 0.0) for k in keys]
            if sum(vals) <= 0:
                ax.set_axis_off()
                ax.set_title(f"{title}: none")
                continue
            keep = [(k, v) for k, v in zip(keys, vals) if v > 0]
            ax.pie([v for _, v in keep], labels=[f"{k} {v:.2f}" for k, v in keep], startangle=90,
                   counterclock=False)
            ax.set_title(title)
        fig.suptitle(c)
        safe = "".join(ch if ch.isalnum() or ch in "-_" else "_" for ch in c)
        p = d / f"pie_{safe}.png"
        fig.savefig(p, dpi=80)
        plt.close(fig)
        out.append(p)
    return out


assert set(RATES) == set(POSITIVE_RATES) | set(NEGATIVE_RATES)
