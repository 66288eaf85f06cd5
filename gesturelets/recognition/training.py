"""Training entry point shared by the CLI and the service:
``train_model(sequences, params, progress, cancelled) -> GestureModel``."""
from __future__ import annotations

import time
from collections import Counter
from typing import Callable, Iterable


from gesturelets.recognition.estimator import BagOfGesturelets
from gesturelets.recognition.model_io import GestureModel
from gesturelets.skeletons.sequence_file import SkeletonSequence

__all__ = ["train_model", "examples_from_sequences", "PARAM_NAMES"]

PARAM_NAMES = tuple(BagOfGesturelets().get_params())


def examples_from_sequences(sequences: Iterable[SkeletonSequence], joint_set: str | None = None):
    """Labelled segments → (X, y, joint_set), through ``datasets.labelled_examples``. Sequences of
    different joint sets are mapped to the canonical set."""
    from gesturelets.recognition.datasets import labelled_examples

    seqs = list(sequences)
    sets = {s.joint_set for s in seqs}
    target = joint_set or (next(iter(sets)) if len(sets) == 1 else "canonical")
    X, y, _ = labelled_examples(seqs, joint_set="canonical" if target == "canonical" else target)
    return X, [str(v) for v in y], target


def train_model(sequences: Iterable[SkeletonSequence], params: dict | None = None,
                progress: Callable[[float, float], None] | None = None,
                cancelled: Callable[[], bool] | None = None, name: str = "model") -> GestureModel:
    """Fit a :class:`BagOfGesturelets` on the labelled segments of ``sequences``.

    ``params``: estimator parameters (see :data:`PARAM_NAMES`; unknown names are an error;
    ``joint_set`` defaults to the sequences' own). ``progress(done, total)`` is called with
    ``total = 1.0``; ``cancelled()`` returning true raises :class:`~.cancellation.Cancelled`.
    Raises ``ValueError`` for an empty training set, a requested label with no examples, etc."""
    params = dict(params or {})
    unknown = set(params) - set(PARAM_NAMES)
    if unknown:
        raise ValueError(f"unknown training parameter(s): {', '.join(sorted(unknown))}; "
                         f"known: {', '.join(PARAM_NAMES)}")
    seqs = list(sequences)
    fps = sorted({float(s.fps) for s in seqs})  # the recordings' own rates
    if params.get("fps") is not None:
        # a model with its own rate learns from every recording re-timed to it, as it will see them
        from gesturelets.recognition.frame_rate import retime_sequence
        seqs = [retime_sequence(s, float(params["fps"])) for s in seqs]
    X, y, js = examples_from_sequences(seqs, params.pop("joint_set", None))
    if not X:
        raise ValueError("empty training set: the sequences have no labelled segments")
    t0 = time.time()
    est = BagOfGesturelets(joint_set=js, **params)
    cb = (lambda f, msg="": progress(float(f), 1.0)) if progress else None
    est.fit(X, y, progress=cb, cancelled=cancelled)
    training = {
        "sequences": len(seqs), "examples": len(X), "frames": int(sum(len(x) for x in X)),
        "per_label": dict(sorted(Counter(y).items())), "joint_set": js,
        "space": seqs[0].space if seqs else "image", "fps": fps,
        "sources": sorted({str((s.meta or {}).get("source", "unknown")) for s in seqs
                           if hasattr(s, "meta")}) or ["unknown"],
        "fit_seconds": round(time.time() - t0, 2),
        **{k: v for k, v in est.training_summary_.items() if k not in ("examples", "frames", "per_label")},
    }
    return GestureModel(estimator=est, name=name, training=training, metrics={})
