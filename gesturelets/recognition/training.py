"""Training entry point shared by the CLI and the service:
``train_model(sequences, params, progress, cancelled) -> GestureModel``."""
from __future__ import annotations

import time
from collections import Counter
from typing import Callable, Iterable


from gesturelets.recognition.estimator import BagOfGesturelets
from gesturelets.recognition.model_io import GestureModel
from gesturelets.skeletons.sequence_file import SkeletonSequence

__all__ = ["train_model", "examples_from_sequences", "training_warnings", "PARAM_NAMES", "FEW_EXAMPLES",
           "UNBALANCED_RATIO"]

PARAM_NAMES = tuple(BagOfGesturelets().get_params())
#: a gesture with fewer training examples than this gets a warning: on MSR Action3D (about 15 takes
#: of 5 people a gesture) and the synthetic sets (25-150 clips a gesture) the detector learned each
#: gesture; a handful of clips of one person gives thresholds and words of that person only
FEW_EXAMPLES = 10
#: the most examples of one gesture over the fewest of another before the set is called unbalanced
UNBALANCED_RATIO = 5.0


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
    ``joint_set`` defaults to the sequences' own). ``progress(done, total, stage)`` is called with
    ``total = 1.0`` and the estimator's stage ("descriptors", "codebook", ..., "thresholds"; a
    ``progress(done, total)`` gets no stage); ``cancelled()`` returning true raises :class:`~.cancellation.Cancelled`.
    Raises ``ValueError`` for an empty training set, a requested label with no examples, etc."""
    params = dict(params or {})
    unknown = set(params) - set(PARAM_NAMES)
    if unknown:
        raise ValueError(f"unknown training parameter(s): {', '.join(sorted(unknown))}; "
                         f"known: {', '.join(PARAM_NAMES)}")
    seqs = list(sequences)
    X, y, js = examples_from_sequences(seqs, params.pop("joint_set", None))
    if not X:
        raise ValueError("empty training set: the sequences have no labelled segments")
    t0 = time.time()
    est = BagOfGesturelets(joint_set=js, **params)
    cb = _with_stage(progress) if progress else None
    est.fit(X, y, progress=cb, cancelled=cancelled)
    fps = sorted({float(s.fps) for s in seqs})
    training = {
        "sequences": len(seqs), "examples": len(X), "frames": int(sum(len(x) for x in X)),
        "per_label": dict(sorted(Counter(y).items())), "joint_set": js,
        "space": seqs[0].space if seqs else "image", "fps": fps,
        "sources": sorted({str((s.meta or {}).get("source", "unknown")) for s in seqs
                           if hasattr(s, "meta")}) or ["unknown"],
        "fit_seconds": round(time.time() - t0, 2),
        **{k: v for k, v in est.training_summary_.items() if k not in ("examples", "frames", "per_label")},
    }
    training["warnings"] = training_warnings(est, y)
    return GestureModel(estimator=est, name=name, training=training, metrics={})


def _with_stage(progress: Callable) -> Callable[[float, str], None]:
    """The estimator's ``say(fraction, stage)`` as ``progress(fraction, 1.0, stage)``, or without the
    stage for a ``progress(done, total)`` that takes two arguments."""
    import inspect

    try:
        inspect.signature(progress).bind(0.0, 1.0, "")
    except TypeError:
        return lambda f, msg="": progress(float(f), 1.0)
    except ValueError:  # no signature (a builtin): call it as documented
        pass
    return lambda f, msg="": progress(float(f), 1.0, msg)


def training_warnings(est: BagOfGesturelets, y: list[str]) -> list[str]:
    """What is missing from a training set that trained anyway: gestures with few examples, a
    codebook smaller than asked, a neutral variant without neutral examples, unbalanced gestures."""
    out = []
    counts = Counter(map(str, y))
    neutral = str(est.classes_[est.neutral_index_]) if est.neutral_index_ >= 0 else None
    gestures = [str(c) for c in est.classes_ if str(c) != neutral]
    few = [f"{g} ({counts.get(g, 0)})" for g in gestures if counts.get(g, 0) < FEW_EXAMPLES]
    if few:
        out.append(f"few training examples: {', '.join(few)}; a gesture needs {FEW_EXAMPLES} or more labelled "
                   f"clips, of several people, for thresholds that hold on people the model has not seen")
    asked, got = int(est.codebook_size), int(est.codebook_.size)
    if got < asked:
        out.append(f"the codebook has {got} words, not the {asked} asked: the training clips hold only "
                   f"{est.training_summary_.get('descriptors', got)} distinct poses; label more (or longer) "
                   f"clips, or ask for fewer words")
    if est.variant == "neutral" and neutral is None:
        out.append(f"variant 'neutral' without {est.neutral_label!r} examples: the model has no neutral class, so "
                   f"nothing resets the detectors between gestures; label some standing-still stretches "
                   f"{est.neutral_label!r} (or train the 'vanilla' variant)")
    if len(gestures) > 1:
        most = max(gestures, key=lambda g: counts.get(g, 0))
        least = min(gestures, key=lambda g: counts.get(g, 0))
        if counts.get(least, 0) and counts[most] / counts[least] > UNBALANCED_RATIO:
            out.append(f"unbalanced gestures: {most} has {counts[most]} examples, {least} {counts[least]}; the "
                       f"rarer ones are found less often")
    return out
