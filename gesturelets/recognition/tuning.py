"""The detector's tuning: per-class thresholds, frame-score shifts and event widenings learned on
streams of held-out frame scores (``BagOfGesturelets.fit`` builds the streams from its cross-fit).

* :func:`learn_thresholds`: per class, the threshold on the running maximum-subarray sum that
  minimises ``weight_factor · missed gestures + false alarms`` on the streams;
* :func:`tune_detector` (``detector_tuning="segments"``): the detector itself runs over the streams
  for a grid of frame-score shifts, thresholds and event widenings, and each class keeps the setting
  with the least weighted error on *frames* (missed gesture time against false-alarm time, as Ward's
  metrics count them) among those that add at most ``max_false_rate`` false-alarm time.

The frame loops are compiled in :mod:`.tuning_kernels`; the grids and why each default is what it is:
``docs/method.md``.
"""
from __future__ import annotations

import numpy as np

from gesturelets.recognition.cancellation import check_cancelled

__all__ = ["kadane", "learn_thresholds", "first_frames", "tune_detector", "SHIFT_STEPS", "THRESHOLD_STEPS",
           "LEAD_STEPS", "TAIL_STEPS", "BUDGET_STEPS", "false_events_per_minute", "budget_thresholds"]

# the grids tune_detector searches: shifts in units of a class's frame-score spread, thresholds as
# multiples of the learned one, and event widenings (see online.widen) as fractions of its length
SHIFT_STEPS = (0.0, 0.15, 0.3, 0.5, 0.75)
THRESHOLD_STEPS = (0.35, 0.5, 0.7, 1.0, 1.4, 2.0)
LEAD_STEPS = (0.0, 0.2, 0.4, 0.6)
TAIL_STEPS = (0.0, 0.2, 0.4)
# the threshold multipliers budget_thresholds tries, least first (measured on PKU-MMD validation
# negatives: 1.25-2.5 brought most gestures to 0.08 false events a minute; docs/accuracy.md)
BUDGET_STEPS = (1.0, 1.25, 1.5, 2.0, 2.5, 3.0, 4.0, 6.0)


def kadane(scores: np.ndarray) -> tuple[float, int, int]:
    """Maximum subarray of a 1-D score array: (sum, start, end exclusive); (0, 0, 0) if all <= 0."""
    best, bs, be = 0.0, 0, 0
    run, rs = 0.0, 0
    for i, v in enumerate(np.asarray(scores, dtype=np.float64).tolist()):
        if run <= 0.0:
            run, rs = v, i
        else:
            run += v
        if run > best:
            best, bs, be = run, rs, i + 1
    return best, bs, be


def learn_thresholds(streams, n_classes: int, weight_factor: float, n_candidates: int = 48) -> np.ndarray:
    """Per-class thresholds on the running max-subarray sum minimising
    ``weight_factor · missed segments + false alarms (+ ½ per repeated alarm in one segment)``.

    ``streams``: list of (scores (T, C), truth class per frame (T,), segment id per frame (T,))."""
    from gesturelets.recognition.tuning_kernels import running_sums, threshold_costs

    streams = [(np.ascontiguousarray(s, dtype=np.float64), np.ascontiguousarray(truth, dtype=np.int64),
                np.ascontiguousarray(seg, dtype=np.int64)) for s, truth, seg in streams]
    # candidates: quantiles of the running sum over positive frames
    runs = [running_sums(s) for s, _, _ in streams]
    cand = np.zeros((n_classes, n_candidates))
    for c in range(n_classes):
        pos = np.concatenate([rs[truth == c, c] for rs, (_, truth, _) in zip(runs, streams)])
        pos = pos[pos > 0]
        if len(pos) == 0:
            cand[c] = np.inf
            continue
        q = np.quantile(pos, np.linspace(0.02, 1.0, n_candidates))
        cand[c] = np.maximum(q, 1e-6)
    cost = np.zeros((n_classes, n_candidates))
    for s, truth, seg in streams:
        cost += threshold_costs(s, truth, seg, cand, float(weight_factor))
    out = np.zeros(n_classes)
    for c in range(n_classes):
        best = np.flatnonzero(cost[c] == cost[c].min())
        out[c] = cand[c, best[len(best) // 2]]
    return out


def first_frames(streams, cap: int):
    """The leading ``cap`` frames of a list of ``(scores, truth, segment)`` streams (all if cap <= 0)."""
    if cap <= 0:
        return streams
    out = []
    for s, truth, seg in streams:
        if cap <= 0:
            break
        out.append((s[:cap], truth[:cap], seg[:cap]))
        cap -= len(out[-1][0])
    return out


def _run_settings(streams, shift, theta, wait: int, neutral_index: int, cancelled=None):
    """Run the detector's state machine (:class:`~.online.DetectionCore`, compiled for many settings
    in :func:`~.tuning_kernels.settings_events`) over ``streams`` for ``n`` settings at once: frame
    scores ``(s + shift[k]) / theta[k]`` against a threshold of 1, which fires exactly where
    ``s + shift[k]`` crosses ``theta[k]``. Returns per stream its truth and the events
    ``(setting, class, start, end)`` as an int array, unwidened."""
    from gesturelets.recognition.tuning_kernels import settings_events

    shift = np.ascontiguousarray(shift, dtype=np.float64)
    theta = np.ascontiguousarray(theta, dtype=np.float64)
    out = []
    for s, truth, _ in streams:
        check_cancelled(cancelled)
        ev = settings_events(np.ascontiguousarray(s, dtype=np.float64), shift, theta, int(wait), int(neutral_index))
        out.append((truth, ev))
    return out


def _cover(runs, n: int, C: int, lead=None, tail=None):
    """Frames detected inside / outside each class's segments ``(n, C)`` each, for the events of
    :func:`_run_settings` widened by ``lead`` / ``tail`` ``(n, C)`` fractions, and the class's
    positive / negative frame counts ``(C,)``.

    A (setting, class)'s coverage is the union of its events: they are merged into disjoint runs
    and each run's frames of the class are read off a prefix count of the truth, so the cost grows
    with the number of events, not with settings × classes × frames (a dense coverage array per
    stream made this the tuning's largest cost)."""
    from gesturelets.recognition.online import widen

    tp = np.zeros((n, C))
    fp = np.zeros((n, C))
    pos = np.zeros(C)
    neg = np.zeros(C)
    for truth, ev in runs:
        T = len(truth)
        onehot = truth[None, :] == np.arange(C)[:, None]  # (C, T)
        in_class = onehot.sum(axis=1)
        pos += in_class
        neg += T - in_class
        if not len(ev):
            continue
        k, c, a, b = ev.T
        if lead is not None:
            a, b = widen(a, b, lead[k, c], tail[k, c])
        a, b = np.clip(a, 0, T), np.clip(b, 0, T)
        keep = b > a
        k, c, a, b = k[keep], c[keep], a[keep], b[keep]
        if not len(k):
            continue
        # each (setting, class) in its own stretch of one number line, so that one sort and one
        # running maximum merge every group's intervals at once
        off = (k * C + c) * (T + 1)
        order = np.lexsort((a, off))
        a, b, off = a[order] + off[order], b[order] + off[order], off[order]
        reach = np.maximum.accumulate(b)
        first = np.r_[True, a[1:] > reach[:-1]]
        starts = np.flatnonzero(first)
        lo = a[starts] - off[starts]
        hi = reach[np.r_[starts[1:] - 1, len(a) - 1]] - off[starts]
        g = off[starts] // (T + 1)
        kk, cc = g // C, g % C
        prefix = np.concatenate([np.zeros((C, 1), dtype=np.int64), np.cumsum(onehot, axis=1)], axis=1)
        inside = prefix[cc, hi] - prefix[cc, lo]
        np.add.at(tp, (kk, cc), inside)
        np.add.at(fp, (kk, cc), (hi - lo) - inside)
    return tp, fp, pos, neg


def _coverage(streams, shift, theta, wait: int, neutral_index: int, cancelled=None, lead=None, tail=None):
    """:func:`_cover` of :func:`_run_settings`: the detector's frame coverage per setting and class."""
    n, C = shift.shape
    return _cover(_run_settings(streams, shift, theta, wait, neutral_index, cancelled), n, C, lead, tail)


def tune_detector(streams, thresholds, weight_factor: float, wait: int, neutral_index: int = -1,
                  shift_steps=SHIFT_STEPS, threshold_steps=THRESHOLD_STEPS, max_false_rate: float = 0.02,
                  lead_steps=LEAD_STEPS, tail_steps=TAIL_STEPS, cancelled=None):
    """Per-class frame-score shift, threshold and event widening chosen on whole segments.

    The event thresholds of :func:`learn_thresholds` count hits and false alarms, but a hit that
    covers a fifth of the gesture counts as much as one that covers all of it; and the SVM bias puts
    the frame score near zero at the gesture's edges, so the maximum subarray (and so the event) is
    the gesture's middle. Here the detector itself runs over the same held-out training streams for
    a grid of (shift, threshold) settings — the shift added to every frame score of the class, in
    units of that class's frame-score spread, the threshold a multiple of the learned one — and its
    events are widened by a grid of (lead, tail) fractions of their length; each class keeps the
    setting that minimises the paper's weighted binary error on *frames*,
    ``weight_factor · missed frames + false-alarm frames`` (both over the class's positive /
    negative time, as Ward's tpr and tnr are), among those whose false-alarm rate exceeds the
    untouched detector's by at most ``max_false_rate``. Returns ``(shift (C,), thresholds (C,),
    extend (C, 2))``; the result is never worse on these streams than no shift, the learned
    thresholds and no widening.
    """
    thresholds = np.asarray(thresholds, dtype=np.float64)
    C = len(thresholds)
    allsc = np.concatenate([s for s, _, _ in streams])
    spread = allsc.std(axis=0) + 1e-9
    grid = [(a, m) for a in shift_steps for m in threshold_steps]
    shift = np.array([[a] * C for a, _ in grid]) * spread
    theta = np.array([[m] * C for _, m in grid]) * thresholds
    finite = np.isfinite(thresholds)
    theta = np.where(finite, theta, 1e12)
    n = len(grid)
    runs = _run_settings(streams, shift, theta, wait, neutral_index, cancelled)
    widths = [(lead, tail) for lead in lead_steps for tail in tail_steps]
    if (0.0, 0.0) not in widths:
        widths.insert(0, (0.0, 0.0))
    unwidened = widths.index((0.0, 0.0))
    cov = [_cover(runs, n, C, np.full((n, C), lead), np.full((n, C), tail)) for lead, tail in widths]
    tp = np.concatenate([c[0] for c in cov])  # (len(widths) * n, C): widening-major
    fp = np.concatenate([c[1] for c in cov])
    pos, neg = cov[0][2], cov[0][3]
    n_all = len(widths) * n  # setting k: widening k // n, grid point k % n
    targets = [c for c in range(C) if c != neutral_index and pos[c] > 0]
    base = unwidened * n + grid.index((0.0, 1.0))
    # admissible: at most max_false_rate more false-alarm time than the untouched detector's; relative
    # because the cross-fit's false-alarm rates overstate the final model's by a class-dependent amount
    limit = max_false_rate + fp[base] / np.maximum(neg, 1) + 1e-12

    def cost(tp, fp):  # (n, C) -> (n, C) frame-level weighted error
        return weight_factor * (1.0 - tp / np.maximum(pos, 1)) * (pos > 0) + fp / np.maximum(neg, 1)

    def penalised(tp, fp):  # cost, plus 1e6 where the false-alarm rate is not admissible
        return cost(tp, fp) + np.where(fp / np.maximum(neg, 1) > limit, 1e6, 0.0)

    cst = penalised(tp, fp)
    pick = np.full(C, base)
    for c in targets:
        pick[c] = int(np.argmin(cst[:, c] + 1e-9 * np.abs(np.arange(n_all) - base)))
    if neutral_index >= 0:  # the neutral class: the setting best for the gestures together
        pick[neutral_index] = int(np.argmin(cst[:, targets].sum(axis=1)))
    # the per-class picks were measured with the other classes at the same grid point: run every
    # combination (each class at its pick or untouched) and keep the best admissible one
    members = targets + ([neutral_index] if neutral_index >= 0 else [])
    m = len(members)
    if m <= 6:
        combos = np.array([[(b >> i) & 1 for i in range(m)] for b in range(2 ** m)], dtype=bool)
    else:  # many classes: none, all, each alone and all but each
        eye = np.eye(m, dtype=bool)
        combos = np.concatenate([np.zeros((1, m), bool), np.ones((1, m), bool), eye, ~eye])
    chosen = np.tile(np.full(C, base), (len(combos), 1))
    for i, c in enumerate(members):
        chosen[combos[:, i], c] = pick[c]
    g_of = np.arange(n_all) % n
    cand_shift = shift[g_of[chosen], np.arange(C)]
    cand_theta = theta[g_of[chosen], np.arange(C)]
    # a class's widening changes only its own coverage: given each combination's state machine,
    # every class takes its best admissible widening
    n2 = len(combos)
    runs2 = _run_settings(streams, cand_shift, cand_theta, wait, neutral_index, cancelled)
    per_width = []
    for lead, tail in widths:
        tp2, fp2, _, _ = _cover(runs2, n2, C, np.full((n2, C), lead), np.full((n2, C), tail))
        per_width.append(penalised(tp2, fp2))
    per_width = np.stack(per_width)  # (widths, combos, C)
    best_w = np.argmin(per_width - 1e-9 * (np.arange(len(widths)) == unwidened)[:, None, None], axis=0)
    best = np.take_along_axis(per_width, best_w[None], axis=0)[0]
    total = best[:, targets].sum(axis=1)
    total[0] = min(total[0], 1e5)  # the untouched detector is always admissible
    k = int(np.argmin(total))
    out_theta = np.where(finite, cand_theta[k], thresholds)
    ext = np.array([widths[w] for w in best_w[k]], dtype=np.float64)
    if neutral_index >= 0:
        ext[neutral_index] = 0.0  # never emitted
    return cand_shift[k], out_theta, ext


def _scaled(est, multipliers):
    """A shallow copy of a fitted estimator with its event thresholds multiplied per class."""
    import copy

    other = copy.copy(est)
    other.thresholds_ = np.asarray(est.thresholds_, dtype=np.float64) * np.asarray(multipliers, dtype=np.float64)
    return other


def false_events_per_minute(est, tracks, fps: float, steps=(1.0,), cancelled=None) -> tuple[np.ndarray, float]:
    """Every event the detector raises on negative time is false: per threshold multiplier in
    ``steps`` (every class's thresholds times it) and class, the events a minute over ``tracks``
    (``(T, J, C)`` keypoints of negative time at the model's rate ``fps``). Each track is scored
    once; the state machine runs once per step. Returns ``(rates (len(steps), C), minutes)``."""
    C = len(est.classes_)
    index = {str(c): i for i, c in enumerate(est.classes_)}
    counts = np.zeros((len(steps), C))
    frames = 0
    for kp in tracks:
        scored = est.frame_scores(kp)
        frames += len(kp)
        for i, m in enumerate(steps):
            for e in _scaled(est, np.full(C, m)).detect_scored(scored):
                counts[i, index[e.label]] += 1
        check_cancelled(cancelled)
    minutes = frames / float(fps) / 60.0
    return counts / max(minutes, 1e-9), minutes


def budget_thresholds(est, tracks, fps: float, max_false_per_minute: float, steps=BUDGET_STEPS,
                      cancelled=None) -> dict:
    """Raise each gesture's event threshold to the least multiplier in ``steps`` that keeps its
    false events a minute on real negative time (``tracks``, as :func:`false_events_per_minute`)
    within ``max_false_per_minute``; a gesture over budget at every step takes the largest. The
    thresholds of ``est`` change in place (other classes' events barely interact: one state machine
    per class, the neutral class aside); the rates are measured again with the chosen multipliers.
    Returns what was done, for the model's training summary."""
    budget = float(max_false_per_minute)
    if not (budget >= 0 and np.isfinite(budget)):
        raise ValueError(f"max_false_per_minute must be a number >= 0, got {max_false_per_minute!r}")
    steps = sorted(float(v) for v in steps)
    if not steps or steps[0] <= 0:
        raise ValueError("budget steps must be positive multipliers")
    rates, minutes = false_events_per_minute(est, tracks, fps, steps, cancelled)
    C = len(est.classes_)
    pick = np.zeros(C, int)
    for c in range(C):
        ok = np.flatnonzero(rates[:, c] <= budget + 1e-12)
        pick[c] = int(ok[0]) if len(ok) else len(steps) - 1
    mult = np.array([steps[k] for k in pick])
    if getattr(est, "neutral_index_", -1) >= 0:
        mult[est.neutral_index_] = 1.0  # never emitted
    before = rates[0] if steps[0] == 1.0 else false_events_per_minute(est, tracks, fps, (1.0,))[0][0]
    est.thresholds_ = np.asarray(est.thresholds_, dtype=np.float64) * mult
    after = false_events_per_minute(est, tracks, fps, (1.0,), cancelled)[0][0]
    names = [str(c) for c in est.classes_]
    return {"max_false_per_minute": budget, "negative_minutes": round(minutes, 2),
            "multipliers": dict(zip(names, mult.round(4).tolist())),
            "false_per_minute_before": dict(zip(names, before.round(4).tolist())),
            "false_per_minute_after": dict(zip(names, after.round(4).tolist()))}
