"""Gesture events against labelled segments: which gestures got their event, which events are false.

The rule (one place; the real-data benchmark counts with it):

* Only events whose label is a *target* count; others (the neutral class) are not events.
* Events are taken in the order they were emitted. An event of label L *finds* the earliest gesture
  of label L whose frames ``[start, end)`` overlap the event's and that has no event yet; it is
  *repeated* if the only L gestures it overlaps already have theirs; *ignored* if it overlaps a
  segment whose label is in ``ignore`` (motions neither wanted nor wrong, e.g. a horizontal arm wave
  for "waving") and no L gesture; otherwise *false* (on another action, on another gesture, on idle
  time). One event per gesture: a gesture is found or missed.
* Latency of a found gesture: ``emitted - end`` of the gesture (``end`` exclusive), in frames here,
  in seconds in :class:`EventTally`.
* Negative time: the track's frames outside every target and every ignored segment; false events a
  minute are counted over it.
"""
from __future__ import annotations

from dataclasses import dataclass, field
from typing import Iterable

import numpy as np

__all__ = ["match_events", "negative_frames", "EventTally", "TrackMatch"]


@dataclass
class TrackMatch:
    """:func:`match_events` of one track: per target label the gestures, the ones found, false and
    repeated events and the latencies (frames) of the found ones; events on ignored segments."""

    gestures: dict[str, int]
    found: dict[str, int]
    false: dict[str, int]
    repeated: dict[str, int]
    latencies: dict[str, list[int]]
    ignored: int = 0
    # (label, start, end, found) per target gesture, in order of start
    outcome: list[tuple[str, int, int, bool]] = field(default_factory=list)


def _span(e) -> tuple[int, int]:
    a, b = int(e.start), int(e.end)
    return a, max(b, a + 1)


def match_events(segments: Iterable[tuple[str, int, int]], events: Iterable, targets: Iterable[str],
                 ignore: Iterable[str] = ()) -> TrackMatch:
    """Match one track's ``events`` (objects with ``label``, ``start``, ``end``, ``emitted``) to its
    labelled ``segments`` ``(label, start, end)`` by the module's rule."""
    targets = [str(t) for t in targets]
    ignore = set(map(str, ignore)) - set(targets)
    segs = sorted(((str(l), int(a), int(b)) for l, a, b in segments), key=lambda s: (s[1], s[2]))
    zero = {t: 0 for t in targets}
    m = TrackMatch(gestures=dict(zero), found=dict(zero), false=dict(zero), repeated=dict(zero),
                   latencies={t: [] for t in targets})
    for l, _, _ in segs:
        if l in m.gestures:
            m.gestures[l] += 1
    got = [False] * len(segs)
    for e in sorted(events, key=lambda e: (int(e.emitted), int(e.start), int(e.end))):
        label = str(e.label)
        if label not in m.gestures:
            continue
        a, b = _span(e)
        over = [i for i, (_, s0, s1) in enumerate(segs) if s0 < b and a < s1]
        mine = [i for i in over if segs[i][0] == label]
        free = [i for i in mine if not got[i]]
        if free:
            i = free[0]
            got[i] = True
            m.found[label] += 1
            m.latencies[label].append(int(e.emitted) - segs[i][2])
        elif mine:
            m.repeated[label] += 1
        elif any(segs[i][0] in ignore for i in over):
            m.ignored += 1
        else:
            m.false[label] += 1
    m.outcome = [(l, s0, s1, got[i]) for i, (l, s0, s1) in enumerate(segs) if l in m.gestures]
    return m


def negative_frames(segments: Iterable[tuple[str, int, int]], start: int, end: int, targets: Iterable[str],
                    ignore: Iterable[str] = ()) -> int:
    """Frames of ``[start, end)`` outside every segment labelled a target or an ignored label."""
    skip = set(map(str, targets)) | set(map(str, ignore))
    covered = np.zeros(max(0, int(end) - int(start)), dtype=bool)
    for l, a, b in segments:
        if str(l) in skip:
            covered[max(0, int(a) - start):max(0, int(b) - start)] = True
    return int((~covered).sum())


class EventTally:
    """Event counts over many tracks (of any frame rates): ``add`` each track's match, then
    ``summary()``: per target the gestures, the ones found, recall and latency (seconds, mean and
    median), false events and false events a minute of negative time; and the same over all."""

    def __init__(self, targets: Iterable[str]):
        self.targets = [str(t) for t in targets]
        self.gestures = {t: 0 for t in self.targets}
        self.found = {t: 0 for t in self.targets}
        self.false = {t: 0 for t in self.targets}
        self.repeated = {t: 0 for t in self.targets}
        self.latencies: dict[str, list[float]] = {t: [] for t in self.targets}
        self.ignored = 0
        self.negative_s = 0.0
        self.tracks = 0

    def add(self, match: TrackMatch, negative: int, fps: float) -> None:
        self.tracks += 1
        self.negative_s += negative / float(fps)
        self.ignored += match.ignored
        for t in self.targets:
            self.gestures[t] += match.gestures.get(t, 0)
            self.found[t] += match.found.get(t, 0)
            self.false[t] += match.false.get(t, 0)
            self.repeated[t] += match.repeated.get(t, 0)
            self.latencies[t] += [v / float(fps) for v in match.latencies.get(t, [])]

    @staticmethod
    def _stats(n: int, found: int, lat: list[float]) -> dict:
        return {"gestures": n, "found": found, "recall": round(found / n, 4) if n else None,
                "latency_s": round(float(np.mean(lat)), 3) if lat else None,
                "latency_s_median": round(float(np.median(lat)), 3) if lat else None}

    def summary(self) -> dict:
        minutes = self.negative_s / 60.0
        rate = (lambda k: round(k / minutes, 3) if minutes > 0 else None)
        per = {}
        for t in self.targets:
            per[t] = {**self._stats(self.gestures[t], self.found[t], self.latencies[t]),
                      "false": self.false[t], "false_per_min": rate(self.false[t]), "repeated": self.repeated[t]}
        lat = [v for t in self.targets for v in self.latencies[t]]
        false = sum(self.false.values())
        return {**self._stats(sum(self.gestures.values()), sum(self.found.values()), lat),
                "false": false, "false_per_min": rate(false), "negative_minutes": round(minutes, 3),
                "repeated": sum(self.repeated.values()), "ignored": self.ignored, "tracks": self.tracks,
                "per_gesture": per}
