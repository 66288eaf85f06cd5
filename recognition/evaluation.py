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

Labels the model does not know count as its neutral class where it has one (and are otherwise
skipped in ``recognition``, negative time in ``streams``).
"""
from __future__ import annotations

import math
from pathlib import Path
from typing import Callable, Iterable

import numpy as np

from .estimator import Cancelled
from .skeleton_file import SkeletonSequence
from .ward import NEGATIVE_RATES, POSITIVE_RATES, RATES, rates_from_counts, ward_counts

__all__ = ["evaluate_recognition", "evaluate_streams", "format_annex_table", "plot_pies", "Cancelled"]


def _estimator(model):
    est = getattr(model, "estimator", model)
    est._check_fitted()
    return est


def _examples(est, sequences):
    from .datasets import labelled_examples

    seqs = list(sequences)
    sets = {s.joint_set for s in seqs}
    js = est.joint_set
    canonical = bool(sets - {js})  # another skeleton source: model and data through canonical joints
    X, y, _ = labelled_examples(seqs, joint_set="canonical" if canonical else None)
    fps = float(np.median([s.fps for s in seqs])) if seqs else 30.0
    return X, [str(v) for v in y], fps, (est.with_joint_set("canonical") if canonical else est)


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
    X, y, _, est = _examples(_estimator(model), sequences)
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


def evaluate_streams(model, sequences: Iterable[SkeletonSequence], repeats: int = 10, seed: int = 0,
                     progress: Callable | None = None, cancelled: Callable | None = None) -> dict:
    X, y, fps, est = _examples(_estimator(model), sequences)
    if not X:
        raise ValueError("no labelled test segments to build streams from")
    repeats = int(repeats)
    if repeats < 1:
        raise ValueError("repeats must be >= 1")
    neutral = str(est.classes_[est.neutral_index_]) if est.neutral_index_ >= 0 else None
    targets = [str(c) for c in est.classes_ if str(c) != neutral]
    mapped = [_map_label(est, l) for l in y]
    present = [c for c in targets if c in mapped]
    if not present:
        raise ValueError(f"the test data has none of the model's gestures ({', '.join(targets)})")
    rng = np.random.default_rng(seed)
    truths = {c: [] for c in present}
    dets = {c: [] for c in present}
    latencies: list[float] = []
    events = {c: {"correct": 0, "false": 0, "missed": 0, "repeated": 0} for c in present}
    frames = 0
    for r in range(repeats):
        order = rng.permutation(len(X))
        stream = np.concatenate([X[k] for k in order])
        lab = np.empty(len(stream), dtype=object)
        segs = []
        pos = 0
        for k in order:
            n = len(X[k])
            lab[pos:pos + n] = mapped[k]
            segs.append((mapped[k], pos, pos + n))
            pos += n
        frames += len(stream)
        found = est.detect(stream)
        for c in present:
            t = lab == c
            d = np.zeros(len(stream), dtype=bool)
            for e in found:
                if e.label == c:
                    d[max(0, e.start):min(len(stream), e.end)] = True
            truths[c].append(t)
            dets[c].append(d)
        hit = set()
        for e in found:
            if e.label not in events:
                continue
            match = [i for i, (l, a, b) in enumerate(segs) if l == e.label and a < e.end and e.start < b]
            if match:
                i = match[0]
                if i in hit:
                    events[e.label]["repeated"] += 1
                else:
                    hit.add(i)
                    events[e.label]["correct"] += 1
                    latencies.append((e.emitted - segs[i][2]) / fps)
            else:
                events[e.label]["false"] += 1
        for i, (l, a, b) in enumerate(segs):
            if l in events and i not in hit:
                events[l]["missed"] += 1
        _tick(progress, cancelled, r + 1, repeats)
    per_class = {}
    for c in present:
        rates = rates_from_counts(ward_counts(truths[c], dets[c]))
        per_class[c] = {k: (round(float(v), 4) if not math.isnan(v) else None) for k, v in rates.items()}
    minutes = frames / fps / 60.0
    for v in events.values():
        # what a robot notices: the share of gestures with an event at all (Ward's tpr counts the
        # gesture's frames that events cover), and false events per minute of stream
        n = v["correct"] + v["missed"]
        v["recall"] = round(v["correct"] / n, 4) if n else None
        v["false_per_min"] = round(v["false"] / minutes, 3) if minutes else None
    false_alarms = sum(v["false"] for v in events.values())
    return {"protocol": "streams", "per_class": per_class,
            "latency_s": round(float(np.mean(latencies)), 3) if latencies else None,
            "repeats": repeats, "seed": int(seed), "frames": int(frames), "fps": fps,
            "events": events, "false_alarms_per_min": round(false_alarms / minutes, 3) if minutes else None}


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
    if result.get("false_alarms_per_min") is not None:
        extra.append(f"{result['false_alarms_per_min']} false alarms / min")
    return "\n".join(lines + ([";  ".join(extra)] if extra else []))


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
