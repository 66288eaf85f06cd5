"""Training entry point shared by the CLI and the service:
``train_model(sequences, params, progress, cancelled, negatives=...) -> GestureModel``.

Negative material (:func:`train_model`'s ``negatives`` and every sequence marked fully labelled):
the time of continuous recordings outside every target segment becomes neutral examples
(``datasets.negative_chunks``), the ground for hard-negative mining (``hard_negative_rounds``: the
detector runs over it, what fires becomes more negatives, the model is fitted again) and for the
thresholds' false-alarm budget (``max_false_per_minute``, on a held-out share of it:
``tuning.budget_thresholds``)."""
from __future__ import annotations

import time
from collections import Counter
from typing import Callable, Iterable

import numpy as np

from gesturelets.recognition.estimator import BagOfGesturelets, is_negative_label
from gesturelets.recognition.model_io import GestureModel
from gesturelets.skeletons.sequence_file import SkeletonSequence

__all__ = ["train_model", "examples_from_sequences", "PARAM_NAMES", "BUDGET_HOLDOUT_EVERY", "MIN_MINED_FRAMES"]

PARAM_NAMES = tuple(BagOfGesturelets().get_params())
#: with a false-alarm budget, every this-many-th recording group (subject) of the negative material is
#: held out of the fit to set the thresholds on (a budget met on negatives the model learnt from
#: is met only there)
BUDGET_HOLDOUT_EVERY = 4
#: a mined window shorter than this is left out (too short to describe a motion)
MIN_MINED_FRAMES = 4


def _target_joint_set(seqs, joint_set: str | None) -> str:
    sets = {s.joint_set for s in seqs}
    return joint_set or (next(iter(sets)) if len(sets) == 1 else "canonical")


def examples_from_sequences(sequences: Iterable[SkeletonSequence], joint_set: str | None = None,
                            negatives: bool = False, targets=None):
    """Labelled segments → (X, y, joint_set), through ``datasets.labelled_examples`` (with
    ``negatives``, the negative time of fully labelled sequences too). Sequences of different joint
    sets are mapped to the canonical set."""
    from gesturelets.recognition.datasets import labelled_examples

    seqs = list(sequences)
    target = _target_joint_set(seqs, joint_set)
    X, y, _ = labelled_examples(seqs, joint_set="canonical" if target == "canonical" else target,
                                negatives=negatives, targets=targets)
    return X, [str(v) for v in y], target


def _group(seq, i: int) -> str:
    return str(seq.subject) if seq.subject is not None else f"recording {i}"


def train_model(sequences: Iterable[SkeletonSequence], params: dict | None = None,
                progress: Callable[[float, float], None] | None = None,
                cancelled: Callable[[], bool] | None = None, name: str = "model", *,
                negatives: Iterable[SkeletonSequence] = (), max_false_per_minute: float | None = None,
                hard_negative_rounds: int = 0) -> GestureModel:
    """Fit a :class:`BagOfGesturelets` on the labelled segments of ``sequences``.

    ``params``: estimator parameters (see :data:`PARAM_NAMES`; unknown names are an error;
    ``joint_set`` defaults to the sequences' own). ``progress(done, total)`` is called with
    ``total = 1.0``; ``cancelled()`` returning true raises :class:`~.cancellation.Cancelled`.

    Negative time — of ``negatives`` (continuous recordings: their time outside every target
    segment; their target segments are not used) and of every sequence of ``sequences`` marked
    ``meta["fully_labelled"]`` — becomes neutral examples. ``hard_negative_rounds``: that many times,
    the fitted detector runs over the negative time and every window it fires on is added as a
    negative before fitting again. ``max_false_per_minute``: afterwards each gesture's threshold is
    raised until it gives at most that many false events a minute on the negative recordings held
    out of the fit (every :data:`BUDGET_HOLDOUT_EVERY`-th subject; all of them, said so in the
    summary, when there are fewer subjects than that).

    Raises ``ValueError`` for an empty training set, a requested label with no examples, etc."""
    from gesturelets.recognition.datasets import NEGATIVE_LABEL, labelled_examples, negative_chunks, negative_runs, \
        target_labels
    from gesturelets.skeletons.joints import to_canonical

    params = dict(params or {})
    unknown = set(params) - set(PARAM_NAMES)
    if unknown:
        raise ValueError(f"unknown training parameter(s): {', '.join(sorted(unknown))}; "
                         f"known: {', '.join(PARAM_NAMES)}")
    rounds = int(hard_negative_rounds)
    if rounds < 0:
        raise ValueError(f"hard_negative_rounds must be >= 0, got {hard_negative_rounds!r}")
    if max_false_per_minute is not None and not (float(max_false_per_minute) >= 0):
        raise ValueError(f"max_false_per_minute must be >= 0, got {max_false_per_minute!r}")
    seqs, negs = list(sequences), list(negatives)
    fps = sorted({float(s.fps) for s in seqs})  # the recordings' own rates
    if params.get("fps") is not None:
        # a model with its own rate learns from every recording re-timed to it, as it will see them
        from gesturelets.recognition.frame_rate import retime_sequence
        seqs = [retime_sequence(s, float(params["fps"])) for s in seqs]
        negs = [retime_sequence(s, float(params["fps"])) for s in negs]
    js = _target_joint_set(seqs + negs, params.pop("joint_set", None))
    lex_js = "canonical" if js == "canonical" else js
    if params.get("labels") is not None:
        targets = [str(l) for l in params["labels"] if str(l) != NEGATIVE_LABEL and not is_negative_label(str(l))]
    else:
        targets = target_labels(seqs)
    X, y, _ = labelled_examples(seqs, joint_set=lex_js)
    X, y = list(X), [str(v) for v in y]
    if not X:
        raise ValueError("empty training set: the sequences have no labelled segments")

    # the negative material, one entry per recording: (group, sequence)
    material = [(_group(s, i), s) for i, s in enumerate(seqs) if (s.meta or {}).get("fully_labelled")]
    material += [(f"negatives {_group(s, i)}", s) for i, s in enumerate(negs)]
    groups = sorted({g for g, _ in material})
    held: set[str] = set()
    if max_false_per_minute is not None and len(groups) >= BUDGET_HOLDOUT_EVERY:
        held = set(groups[BUDGET_HOLDOUT_EVERY - 1::BUDGET_HOLDOUT_EVERY])
    fit_part = [s for g, s in material if g not in held]
    budget_part = [s for g, s in material if g in held] if held else [s for _, s in material]
    NX, _ = negative_chunks(fit_part, targets, joint_set=lex_js)
    X += NX
    y += [NEGATIVE_LABEL] * len(NX)

    def runs(part):  # negative time as whole stretches, in the model's joints
        out = []
        for s in part:
            for _, _, kp in negative_runs(s, targets):
                out.append(to_canonical(kp, s.joint_set) if js == "canonical" else np.asarray(kp, np.float32))
        return out

    fits = rounds + 1
    t0 = time.time()

    def fit(k: int) -> BagOfGesturelets:
        est = BagOfGesturelets(joint_set=js, **params)
        cb = (lambda f, msg="": progress((k + 0.95 * float(f)) / fits, 1.0)) if progress else None
        return est.fit(X, y, progress=cb, cancelled=cancelled)

    est = fit(0)
    mined = []
    if rounds:
        fit_runs = runs(fit_part)
        if not fit_runs:
            raise ValueError("hard-negative mining needs negative time: give negative recordings or fully "
                             "labelled sequences")
        for r in range(rounds):
            found = []
            for kp in fit_runs:
                for e in est.detect(kp):
                    a, b = max(0, e.start), min(len(kp), e.end)
                    if b - a >= MIN_MINED_FRAMES and e.label != NEGATIVE_LABEL:
                        found.append(kp[a:b])
            mined.append(len(found))
            if not found:
                break
            X += found
            y += [NEGATIVE_LABEL] * len(found)
            est = fit(r + 1)
    budget = None
    if max_false_per_minute is not None:
        from gesturelets.recognition.tuning import budget_thresholds

        tracks = runs(budget_part)
        if not tracks:
            raise ValueError("a false-alarm budget needs negative time: give negative recordings or fully "
                             "labelled sequences")
        budget = budget_thresholds(est, tracks, est.fps or (fps[0] if len(fps) == 1 else 30.0),
                                   float(max_false_per_minute), cancelled=cancelled)
        budget["held_out"] = sorted(held) if held else "none (fewer subjects than the hold-out needs): measured " \
                                                       "on the negative time the model learnt from"
    if progress:
        progress(1.0, 1.0)
    training = {
        "sequences": len(seqs), "examples": len(X), "frames": int(sum(len(x) for x in X)),
        "per_label": dict(sorted(Counter(y).items())), "joint_set": js,
        "space": seqs[0].space if seqs else "image", "fps": fps,
        "sources": sorted({str((s.meta or {}).get("source", "unknown")) for s in seqs
                           if hasattr(s, "meta")}) or ["unknown"],
        "fit_seconds": round(time.time() - t0, 2),
        **{k: v for k, v in est.training_summary_.items() if k not in ("examples", "frames", "per_label")},
    }
    if material:
        training["negatives"] = {"recordings": len(material), "from_negative_data": len(negs),
                                 "fully_labelled": len(material) - len(negs), "chunks": len(NX),
                                 "minutes": round(sum(len(x) for x in NX) / float(est.fps or fps[0]) / 60.0, 2)}
    if rounds:
        training["hard_negative_mining"] = {"rounds": rounds, "mined_per_round": mined}
    if budget is not None:
        training["false_alarm_budget"] = budget
    return GestureModel(estimator=est, name=name, training=training, metrics={})
