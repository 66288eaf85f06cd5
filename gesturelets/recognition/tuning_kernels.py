"""The detector tuning's loops, compiled (numba): the running maximum-subarray sums of a stream, the
event-threshold costs of :func:`~.tuning.learn_thresholds`, and :class:`~.online.DetectionCore`'s
state machine for many settings at once (:func:`~.tuning.tune_detector`).

Why compiled: each of these walks every frame of the tuning streams (tens of thousands) through a
few comparisons per class and setting; as Python loops they were most of a training's Python time
(a million-descriptor fit, measured in one process: 61 s with them, 40 s with these kernels and the
block RMS summed by example). They do the same comparisons and the same IEEE double arithmetic as
the Python they replace, so a model fits to the same bits
(``tests/test_tuning_kernels.py`` checks each against the Python form)."""
from __future__ import annotations

import numpy as np
from numba import njit

__all__ = ["running_sums", "settings_events", "threshold_costs", "warm_up"]


@njit(cache=True, nogil=True)
def running_sums(s):
    """Per frame and class the running maximum-subarray sum ``r_t = max(r_{t-1} + s_t, 0)``, (T, C)."""
    T, C = s.shape
    out = np.empty((T, C))
    r = np.zeros(C)
    for t in range(T):
        for c in range(C):
            v = r[c] + s[t, c]
            r[c] = v if v > 0.0 else 0.0
            out[t, c] = r[c]
    return out


@njit(cache=True, nogil=True)
def threshold_costs(s, truth, seg, cand, weight_factor):
    """One stream's cost ``(C, K)`` of each class's candidate event thresholds ``cand`` (C, K):
    ``weight_factor`` per segment of the class with no event, 1 per false alarm, ½ per repeated
    alarm within one segment of the class. A class's running sum restarts at 0 where it fires."""
    T, C = s.shape
    K = cand.shape[1]
    n_seg = 0
    for t in range(T):
        n_seg = max(n_seg, seg[t] + 1)
    hit = np.zeros((C, K, n_seg), dtype=np.bool_)
    fp = np.zeros((C, K))
    r = np.zeros((C, K))
    for t in range(T):
        for c in range(C):
            for k in range(K):
                v = r[c, k] + s[t, c]
                v = v if v > 0.0 else 0.0
                if v >= cand[c, k]:
                    if truth[t] == c:
                        if hit[c, k, seg[t]]:
                            fp[c, k] += 0.5
                        hit[c, k, seg[t]] = True
                    else:
                        fp[c, k] += 1.0
                    v = 0.0
                r[c, k] = v
    has = np.zeros((C, n_seg), dtype=np.bool_)
    for t in range(T):
        if 0 <= truth[t] < C:
            has[truth[t], seg[t]] = True
    cost = np.empty((C, K))
    for c in range(C):
        for k in range(K):
            missed = 0
            for g in range(n_seg):
                if has[c, g] and not hit[c, k, g]:
                    missed += 1
            cost[c, k] = weight_factor * missed + fp[c, k]
    return cost


@njit(cache=True, nogil=True)
def settings_events(s, shift, theta, wait, neutral_index):
    """:class:`~.online.DetectionCore` run over one stream of class scores ``s`` (T, C) for ``n``
    settings at once, as the detector tuning needs it: setting ``k`` sees frame scores
    ``(s + shift[k]) / theta[k]`` against thresholds of 1, no probability model, no widening, the
    neutral class never emitted. Returns the events ``(setting, class, start, end)`` (m, 4) int64 in
    the core's order (per frame, settings in order; then each setting's end-of-stream event).

    Why compiled: the tuning steps the core through ~100 settings for every frame of its streams,
    most of a training's Python time; this is the same state machine, comparison for comparison
    (``tests/test_tuning_kernels.py`` checks the events against the core itself)."""
    T, C = s.shape
    n = shift.shape[0]
    fire_at_crossing = wait <= 0
    hold_frames = max(3, wait)
    R = np.zeros((n, C))
    S = np.zeros((n, C), dtype=np.int64)
    Rmax = np.zeros((n, C))
    E = np.zeros((n, C), dtype=np.int64)
    armed = np.zeros((n, C), dtype=np.bool_)
    neg = np.zeros((n, C), dtype=np.int64)
    hold = np.full((n, C), -1, dtype=np.int64)
    x = np.empty(C)
    rn = np.empty(C)
    arming = np.empty(C, dtype=np.bool_)
    fire = np.empty(C, dtype=np.bool_)
    out = np.empty((256, 4), dtype=np.int64)
    m = 0
    for t in range(T):
        for k in range(n):
            for c in range(C):
                x[c] = (s[t, c] + shift[k, c]) / theta[k, c]
                rn[c] = R[k, c] + x[c]
                if R[k, c] <= 0.0 and rn[c] > 0.0:  # a run starts
                    S[k, c] = t
            any_armed = False
            for c in range(C):
                h = hold[k, c]
                if h >= 0:
                    h = h + 1 if x[c] < 0.0 else 0
                    hold[k, c] = -1 if h >= hold_frames else h
                arming[c] = (not armed[k, c]) and hold[k, c] < 0 and rn[c] >= 1.0
                if arming[c]:
                    armed[k, c] = True
                any_armed = any_armed or armed[k, c]
                R[k, c] = 0.0 if rn[c] < 0.0 else rn[c]
            if not any_armed:
                continue
            any_fire = False
            for c in range(C):
                if armed[k, c]:
                    if rn[c] > Rmax[k, c]:  # a new peak: the gesture extends to here
                        Rmax[k, c] = rn[c]
                        E[k, c] = t
                        neg[k, c] = 0
                    else:
                        neg[k, c] = neg[k, c] + 1 if x[c] < 0.0 else 0
                else:
                    neg[k, c] = 0
                if fire_at_crossing:
                    fire[c] = arming[c]
                else:
                    fire[c] = armed[k, c] and (neg[k, c] >= wait or rn[c] <= 0.0)
            if neutral_index >= 0:
                fire[neutral_index] = arming[neutral_index]
            for c in range(C):
                any_fire = any_fire or fire[c]
            if not any_fire:
                continue
            # neutral ends whatever gesture was armed: that one is emitted; else the fired class with
            # the highest peak (the first of equals)
            ends_gesture = False
            if neutral_index >= 0 and fire[neutral_index]:
                for c in range(C):
                    if armed[k, c] and c != neutral_index:
                        ends_gesture = True
            best = -1
            for c in range(C):
                cand = (armed[k, c] and c != neutral_index) if ends_gesture else fire[c]
                if cand and (best < 0 or Rmax[k, c] > Rmax[k, best]):
                    best = c
            if best != neutral_index:
                out = _appended(out, m, k, best, S[k, best], E[k, best] + 1)
                m += 1
            for c in range(C):
                R[k, c] = 0.0
                Rmax[k, c] = 0.0
                armed[k, c] = False
                neg[k, c] = 0
            hold[k, best] = 0
    for k in range(n):  # end of the stream: the best armed class
        best = -1
        for c in range(C):
            if armed[k, c] and (best < 0 or Rmax[k, c] > Rmax[k, best]):
                best = c
        if best >= 0 and best != neutral_index:
            out = _appended(out, m, k, best, S[k, best], E[k, best] + 1)
            m += 1
    return out[:m].copy()


@njit(cache=True, nogil=True)
def _appended(out, m, setting, c, start, end):
    """``out`` (grown twofold when full) with the event in row ``m``."""
    if m == out.shape[0]:
        grown = np.empty((2 * m, 4), dtype=out.dtype)
        grown[:m] = out
        out = grown
    out[m, 0], out[m, 1], out[m, 2], out[m, 3] = setting, c, start, end
    return out


def warm_up() -> float:
    """Compile these kernels (numba keeps them in its cache: several seconds once per installation,
    then a fraction of one). Returns the seconds it took."""
    import time

    t0 = time.perf_counter()
    s = np.zeros((4, 2))
    ids = np.zeros(4, dtype=np.int64)
    running_sums(s)
    threshold_costs(s, ids, ids, np.ones((2, 3)), 1.0)
    settings_events(s, np.zeros((2, 2)), np.ones((2, 2)), 3, -1)
    return time.perf_counter() - t0
