"""Segment and event metrics of Ward, Lukowicz & Gellersen (ACM TIST 2, 2011) for one class.

One class is a binary problem over frames: ``truth[t]`` (the class is happening) and
``detected[t]`` (the detector says so). The timeline is cut into *segments* at the union of
ground-truth and detection boundaries, i.e. runs of frames with the same (truth, detected) pair:
TP, TN, FP or FN. Each error segment is then classified from its neighbours:

- FN (positive time the detector missed): ``F`` fragmenting (TP on both sides), ``Us`` underfill at
  the start of an event (TP only after it), ``Ue`` underfill at the end (TP only before it), ``D``
  deletion (no TP on either side);
- FP (negative time the detector claimed): ``M`` merge (TP on both sides), ``Os`` overfill before an
  event (TP only after), ``Oe`` overfill after an event (TP only before), ``I`` insertion (no TP
  neighbour).

Rates are frame counts normalised by positive time P and negative time N:
``tpr + uer + usr + fr + dr = 1`` over P and ``tnr + oer + osr + mr + ir = 1`` over N
(``uer``/``usr`` underfill end/start, ``oer``/``osr`` overfill end/start). Frames are half-open
``[start, end)``; a rate whose group has no time at all is NaN.

Cross-checked in ``tests/test_ward.py`` against the PyPI package ``ward-metrics``
(``wardmetrics.core_methods.eval_segments`` / ``eval_events`` with ``evaluation_start=0`` and
``evaluation_end=len(truth)``).
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import Iterable, Sequence

import numpy as np

__all__ = [
    "SEGMENT_TYPES", "POSITIVE_TYPES", "NEGATIVE_TYPES", "POSITIVE_RATES", "NEGATIVE_RATES", "RATES", "WardSegment",
    "ward_segments", "ward_counts", "frame_types", "rates_from_counts", "ward_metrics",
    "events_to_mask", "mask_to_events", "event_scores", "event_metrics",
]

# frame-count keys; positive-time types first
SEGMENT_TYPES = ("tp", "us", "ue", "f", "d", "tn", "os", "oe", "m", "i")
POSITIVE_TYPES, NEGATIVE_TYPES = SEGMENT_TYPES[:5], SEGMENT_TYPES[5:]
POSITIVE_RATES = ("tpr", "uer", "usr", "fr", "dr")
NEGATIVE_RATES = ("tnr", "oer", "osr", "mr", "ir")
RATES = POSITIVE_RATES + NEGATIVE_RATES
_RATE_OF = {"tp": "tpr", "ue": "uer", "us": "usr", "f": "fr", "d": "dr",
            "tn": "tnr", "oe": "oer", "os": "osr", "m": "mr", "i": "ir"}

_TN, _FP, _FN, _TP = 0, 1, 2, 3
_STANDARD = ("TN", "FP", "FN", "TP")


@dataclass(frozen=True)
class WardSegment:
    start: int
    end: int          # exclusive
    standard: str     # "TP" | "TN" | "FP" | "FN"
    type: str         # one of SEGMENT_TYPES

    @property
    def length(self) -> int:
        return self.end - self.start


def _pair(truth, detected) -> tuple[np.ndarray, np.ndarray]:
    t = np.asarray(truth)
    d = np.asarray(detected)
    if t.ndim != 1 or d.ndim != 1 or t.shape != d.shape:
        raise ValueError(f"truth and detected must be 1-D arrays of the same length, got shapes "
                         f"{t.shape} and {d.shape}")
    return t.astype(bool), d.astype(bool)


def _runs(truth, detected):
    """(starts, ends, standard category codes, detailed type indices into SEGMENT_TYPES)."""
    t, d = _pair(truth, detected)
    n = len(t)
    if n == 0:
        e = np.zeros(0, np.int64)
        return e, e, e, e
    cat = t.astype(np.int8) * 2 + d.astype(np.int8)
    change = np.flatnonzero(cat[1:] != cat[:-1]) + 1
    starts = np.concatenate([[0], change])
    ends = np.concatenate([change, [n]])
    cats = cat[starts].astype(np.int64)
    prev_tp = np.concatenate([[False], cats[:-1] == _TP])
    next_tp = np.concatenate([cats[1:] == _TP, [False]])
    idx = {k: i for i, k in enumerate(SEGMENT_TYPES)}
    types = np.empty(len(cats), np.int64)
    types[cats == _TP] = idx["tp"]
    types[cats == _TN] = idx["tn"]
    both, after, before = prev_tp & next_tp, ~prev_tp & next_tp, prev_tp & ~next_tp
    none = ~prev_tp & ~next_tp
    fn, fp = cats == _FN, cats == _FP
    for mask, name in ((fn & both, "f"), (fn & after, "us"), (fn & before, "ue"), (fn & none, "d"),
                       (fp & both, "m"), (fp & after, "os"), (fp & before, "oe"), (fp & none, "i")):
        types[mask] = idx[name]
    return starts, ends, cats, types


def ward_segments(truth, detected) -> list[WardSegment]:
    """The segments of one sequence with their standard and detailed categories."""
    s, e, c, ty = _runs(truth, detected)
    return [WardSegment(int(a), int(b), _STANDARD[k], SEGMENT_TYPES[t]) for a, b, k, t in zip(s, e, c, ty)]


def frame_types(truth, detected) -> np.ndarray:
    """Per frame of one sequence, the index into ``SEGMENT_TYPES`` of the segment it lies in: the
    frame counts of :func:`ward_counts` split over any grouping of the frames (clips of a stream)."""
    s, e, _, ty = _runs(truth, detected)
    return np.repeat(ty, e - s)


def _as_list(x) -> list:
    """One 1-D sequence -> [it]; a list of sequences or a 2-D array -> list of 1-D sequences."""
    if isinstance(x, np.ndarray):
        return [x] if x.ndim <= 1 else list(x)
    x = list(x)
    if all(np.ndim(v) == 0 for v in x):
        return [np.asarray(x, bool)]
    return x


def ward_counts(truth, detected) -> dict[str, int]:
    """Frames per segment type (``SEGMENT_TYPES``). ``truth``/``detected`` may be one 1-D array each
    or equally long lists of them (several streams, counts summed; segments never span streams)."""
    truths, dets = _as_list(truth), _as_list(detected)
    if len(truths) != len(dets):
        raise ValueError(f"{len(truths)} truth sequences but {len(dets)} detected sequences")
    total = np.zeros(len(SEGMENT_TYPES), np.int64)
    for t, d in zip(truths, dets):
        s, e, _, ty = _runs(t, d)
        total += np.bincount(ty, weights=e - s, minlength=len(SEGMENT_TYPES)).astype(np.int64)
    return {k: int(v) for k, v in zip(SEGMENT_TYPES, total)}


def rates_from_counts(counts: dict) -> dict[str, float]:
    """The ten rates from (summed) frame counts; NaN for a group with no time."""
    P = sum(counts[k] for k in POSITIVE_TYPES)
    N = sum(counts[k] for k in NEGATIVE_TYPES)
    out = {}
    for k in SEGMENT_TYPES:
        denom = P if k in POSITIVE_TYPES else N
        out[_RATE_OF[k]] = counts[k] / denom if denom else float("nan")
    return {r: out[r] for r in RATES}


def ward_metrics(truth, detected) -> dict[str, float]:
    """``{tpr, uer, usr, fr, dr, tnr, oer, osr, mr, ir}`` for one class (see the module docstring).

    truth, detected: boolean per-frame arrays of equal length, or lists of them (streams).
    """
    return rates_from_counts(ward_counts(truth, detected))


# --------------------------------------------------------------------------------------------
# events

def events_to_mask(events: Iterable[Sequence[int]], length: int) -> np.ndarray:
    """``[(start, end), ...]`` half-open frame spans -> boolean mask of ``length`` frames."""
    m = np.zeros(int(length), bool)
    for a, b in events:
        a, b = int(a), int(b)
        if not 0 <= a <= b <= length:
            raise ValueError(f"event [{a}, {b}) outside frames [0, {length})")
        m[a:b] = True
    return m


def mask_to_events(mask) -> list[tuple[int, int]]:
    """Boolean mask -> maximal half-open runs of True frames ``[(start, end), ...]``."""
    m = np.asarray(mask, bool)
    if m.ndim != 1:
        raise ValueError("mask must be 1-D")
    edges = np.diff(np.concatenate([[0], m.astype(np.int8), [0]]))
    return list(zip(np.flatnonzero(edges == 1).tolist(), np.flatnonzero(edges == -1).tolist()))


def event_scores(truth, detected) -> tuple[list[str], list[str]]:
    """Ward's event analysis. Ground-truth events (maximal runs of ``truth``) score ``"C"`` correct,
    ``"D"`` deleted (no detection overlaps it), ``"F"`` fragmented (several detections overlap it),
    ``"M"`` merged (a detection overlapping it also overlaps another event) or ``"FM"``; detected
    events score ``"C"``, ``"I'"`` inserted (overlaps no event), ``"M'"`` merging (overlaps several),
    ``"F'"`` fragmenting (overlaps an event that several detections overlap) or ``"FM'"``."""
    t, d = _pair(truth, detected)
    gt, det = mask_to_events(t), mask_to_events(d)
    g_of = np.full(len(t), -1)
    for i, (a, b) in enumerate(gt):
        g_of[a:b] = i
    d_of = np.full(len(d), -1)
    for j, (a, b) in enumerate(det):
        d_of[a:b] = j
    both = (g_of >= 0) & (d_of >= 0)
    pairs = set(zip(g_of[both].tolist(), d_of[both].tolist()))
    dets_of = {i: set() for i in range(len(gt))}
    gts_of = {j: set() for j in range(len(det))}
    for i, j in pairs:
        dets_of[i].add(j)
        gts_of[j].add(i)
    g_scores = []
    for i in range(len(gt)):
        if not dets_of[i]:
            g_scores.append("D")
            continue
        frag = len(dets_of[i]) > 1
        merged = any(len(gts_of[j]) > 1 for j in dets_of[i])
        g_scores.append("FM" if frag and merged else "F" if frag else "M" if merged else "C")
    d_scores = []
    for j in range(len(det)):
        if not gts_of[j]:
            d_scores.append("I'")
            continue
        merging = len(gts_of[j]) > 1
        frag = any(len(dets_of[i]) > 1 for i in gts_of[j])
        d_scores.append("FM'" if frag and merging else "M'" if merging else "F'" if frag else "C")
    return g_scores, d_scores


def event_metrics(truth, detected) -> dict:
    """Event counts (``total_gt``, ``total_det``, ``C``, ``D``, ``F``, ``M``, ``FM``, ``C'``, ``I'``,
    ``F'``, ``M'``, ``FM'``) and event precision/recall (an event counts as found unless deleted; a
    detection as right unless inserted; NaN without events/detections)."""
    g, d = event_scores(truth, detected)
    out = {"total_gt": len(g), "total_det": len(d)}
    for k in ("C", "D", "F", "M", "FM"):
        out[k] = g.count(k)
    for k in ("C", "I'", "F'", "M'", "FM'"):
        out[k if k != "C" else "C'"] = d.count(k)
    out["recall"] = (len(g) - out["D"]) / len(g) if g else float("nan")
    out["precision"] = (len(d) - out["I'"]) / len(d) if d else float("nan")
    return out
