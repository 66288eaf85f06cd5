"""The shipped default model's recipe: trained on synthetic data only, seeded, so
``build_default_model`` reproduces ``recognition/default_model/`` (``gesturelets build-default-model``).

Why each figure is what it is (posture weight, clips a label, neutral ratio, candidates, the
false-alarm cap), with the measurements: ``docs/method.md``, "The default model"."""
from __future__ import annotations

from pathlib import Path

__all__ = ["DEFAULT_MODEL_PARAMS", "RESEARCH_MODEL_PARAMS", "build_research_model", "DEFAULT_MODEL_SEED", "DEFAULT_MODEL_PER_CLASS", "DEFAULT_MODEL_NEUTRAL_RATIO",
           "DEFAULT_MODEL_CANDIDATES", "DEFAULT_MODEL_MAX_FALSE_ALARMS", "selection_score", "build_default_model"]

# the estimator's defaults but K 1500 and posture_weight 0.3 (fewer false alarms on synthetic streams;
# the estimator's 0.15 suits real arm gestures better)
DEFAULT_MODEL_PARAMS = dict(variant="neutral", alpha=3.0, beta=1.5, gamma=1.0, codebook_size=1500, neighbours=2,
                            weight_factor=3.0, normalisation="rms", use_angles=False, random_state=0,
                            posture_weight=0.3)
DEFAULT_MODEL_SEED = 0
# the research model (real recordings, ``training_sets.research_training_set``): K 500 and the
# height scale (MSR's Kinect v1 torso is 3.8 body heights against 2.6-2.8 for MoveNet, PKU-MMD and
# synthetic people: a torso scale makes the sensors look apart), its own rate 15 fps
RESEARCH_MODEL_PARAMS = {**DEFAULT_MODEL_PARAMS, "codebook_size": 500, "scale": "height", "fps": 15.0}
DEFAULT_MODEL_PER_CLASS = 150
# neutral standing clips per clips of each other label: more cut false bows but cost bowing tpr
DEFAULT_MODEL_NEUTRAL_RATIO = 1
# training seeds tried (the seed moves the streams figures a lot); the best on validation streams ships
DEFAULT_MODEL_CANDIDATES = 5
# the most false alarms a minute a candidate may give on the validation streams to rank on its tpr
DEFAULT_MODEL_MAX_FALSE_ALARMS = 1.5


def selection_score(streams: dict) -> tuple[bool, bool, float, float]:
    """How a default-model candidate ranks on validation streams: every class's tnr at least the
    paper's lowest (0.96) first, then at most :data:`DEFAULT_MODEL_MAX_FALSE_ALARMS` false alarms a
    minute, then its weakest class's tpr, then the mean tpr."""
    per = streams["per_class"].values()
    tpr = [r["tpr"] or 0.0 for r in per]
    return (min(r["tnr"] or 0.0 for r in per) >= 0.96,
            float(streams["false_alarms_per_min"]) <= DEFAULT_MODEL_MAX_FALSE_ALARMS, min(tpr), sum(tpr) / len(tpr))


def build_default_model(out=None, seed: int = DEFAULT_MODEL_SEED, per_class: int = DEFAULT_MODEL_PER_CLASS,
                        eval_repeats: int = 5, progress=None, candidates: int = DEFAULT_MODEL_CANDIDATES,
                        neutral_ratio: int = DEFAULT_MODEL_NEUTRAL_RATIO):
    """Train the shipped model from synthetic data only (seeded; reproducible) and store held-out
    synthetic metrics in it. Returns (model, directory).

    ``candidates`` models (``random_state`` seed, seed + 1, ...) are trained and the one that ranks
    best (:func:`selection_score`) on validation clips (seed + 1000) ships; its stored metrics come
    from other clips (seed + 2000) that took no part in the choice, and from continuous streams (one
    person, gestures between standing still) of that seed.

    The training set has ``neutral_ratio`` times as many neutral standing clips as of each other
    label (the extra ones after the usual set, which stays as it is). Raises ``ValueError`` for
    ``candidates`` or ``neutral_ratio`` below 1."""
    from gesturelets.recognition.evaluation import evaluate_continuous, evaluate_recognition, evaluate_streams
    from gesturelets.recognition.model_io import default_model_dir, save_model
    from gesturelets.recognition.synthetic import ALL_LABELS, NEUTRAL, generate_clips, generate_streams
    from gesturelets.recognition.training import train_model

    if int(candidates) < 1:
        raise ValueError("candidates must be >= 1")
    if int(neutral_ratio) < 1:
        raise ValueError("neutral_ratio must be >= 1")
    out = Path(out) if out else default_model_dir()
    train = generate_clips(per_class, seed=seed, labels=ALL_LABELS)
    if int(neutral_ratio) > 1:
        train += generate_clips(per_class * int(neutral_ratio), seed=seed, labels=[NEUTRAL])[per_class:]
    choose = int(candidates) > 1
    val_per_class = max(5, per_class // 2)
    validation = generate_clips(val_per_class, seed=seed + 1000, labels=ALL_LABELS) if choose else None
    ranked = []  # (score on the validation streams, or None when there is no choice; index; model; false alarms)
    for k in range(int(candidates)):
        model = train_model(train, {**DEFAULT_MODEL_PARAMS, "random_state": seed + k}, progress=progress,
                            name="default (synthetic)")
        val = evaluate_streams(model, validation, repeats=eval_repeats, seed=seed) if choose else None
        ranked.append((selection_score(val) if val else None, k, model, val and val["false_alarms_per_min"]))
    _, k, model, _ = max(ranked, key=lambda r: (r[0], -r[1]))  # the best; the first seed on a tie
    test = generate_clips(max(5, per_class // 4), seed=seed + 2000, labels=ALL_LABELS)
    rec = evaluate_recognition(model, test)
    st = evaluate_streams(model, test, repeats=eval_repeats, seed=seed)
    n_cont = max(5, per_class // 2)
    cont = evaluate_continuous(model, generate_streams(n_cont, seed=seed + 2000))
    model.training["source"] = "synthetic only (gesturelets.recognition.synthetic)"
    model.training["generator"] = {"per_class": per_class, "seed": seed, "labels": list(ALL_LABELS),
                                   "neutral_per_class": per_class * int(neutral_ratio)}
    if choose:
        model.training["selection"] = {
            "criterion": f"every class's tnr >= 0.96, then at most {DEFAULT_MODEL_MAX_FALSE_ALARMS} false "
                         "alarms a minute, then the weakest class's tpr, then the mean tpr, on validation streams",
            "validation": {"per_class": val_per_class, "seed": seed + 1000},
            "chosen_random_state": seed + k,
            "candidates": [{"random_state": seed + j, "all_tnr_at_least_0.96": sc[0],
                            "false_alarms_per_min": fa, f"false_alarms_at_most_{DEFAULT_MODEL_MAX_FALSE_ALARMS}": sc[1],
                            "min_tpr": round(sc[2], 4), "mean_tpr": round(sc[3], 4)}
                           for sc, j, _, fa in ranked]}
    model.metrics.update({
        "heldout_synthetic_recognition_accuracy": rec["accuracy"],
        "heldout_synthetic_streams": {"repeats": eval_repeats, "seed": seed + 2000,
                                      "latency_s": st["latency_s"],
                                      "false_alarms_per_min": st["false_alarms_per_min"],
                                      "per_class": st["per_class"], "intervals": st["intervals"]},
        "heldout_synthetic_continuous": {"streams": n_cont, "seed": seed + 2000,
                                         "latency_s": cont["latency_s"],
                                         "false_alarms_per_min": cont["false_alarms_per_min"],
                                         "per_class": cont["per_class"], "intervals": cont["intervals"]}})
    save_model(model, out)
    return model, out


def research_model_dir() -> Path:
    """Where the research model is stored in the package: ``recognition/research_model/``."""
    return Path(__file__).resolve().parent / "research_model"


def build_research_model(out=None, data_dir="../shared/data", recipe=None, progress=None, synthetic_only=False):
    """Train the research default model on the research recipe's training set
    (:func:`~.training_sets.research_training_set`: synthetic clips, PKU-MMD and MSR Action3D train
    splits through virtual cameras and the MoveNet corruption; deterministic) with
    :data:`RESEARCH_MODEL_PARAMS`, and store it (default ``recognition/research_model/``). Its
    ``model.json`` names the data and their terms (research use only). ``synthetic_only``: the same
    parameters on the recipe's synthetic clips alone (the licence-clean comparison; ``out`` needed).
    Raises ``FileNotFoundError`` without the data."""
    import time
    from collections import Counter

    from gesturelets.recognition.estimator import BagOfGesturelets
    from gesturelets.recognition.model_io import GestureModel, save_model
    from gesturelets.recognition.training_sets import RESEARCH_TERMS, ResearchRecipe, research_training_set

    if synthetic_only and out is None:
        raise ValueError("the synthetic-only comparison model needs an output folder (--out); "
                         "recognition/research_model/ is the research model's")
    recipe = recipe or ResearchRecipe()
    if abs(float(recipe.fps) - float(RESEARCH_MODEL_PARAMS["fps"])) > 1e-9:
        raise ValueError(f"the recipe's rate ({recipe.fps:g} fps) must be the model's "
                         f"({RESEARCH_MODEL_PARAMS['fps']:g} fps)")
    say = (lambda msg: progress(0.0, 1.0, msg)) if progress else None
    if synthetic_only:
        from dataclasses import replace
        recipe = replace(recipe, pku_negatives=False, pku_views=0, msr_plain=False, msr_views=0)
        from gesturelets.recognition.training_sets import ResearchSources
        ts = research_training_set(recipe=recipe, sources=ResearchSources([], [], []), progress=say)
    else:
        ts = research_training_set(data_dir, recipe, progress=say)
    t0 = time.time()
    cb = (lambda f, msg="": progress(float(f), 1.0)) if progress else None
    est = BagOfGesturelets(**{**RESEARCH_MODEL_PARAMS, "joint_set": "canonical"}).fit(ts.X, ts.y, progress=cb)
    name = "synthetic (height scale, 15 fps)" if synthetic_only else "research (real recordings, research use only)"
    training = {"examples": len(ts.X), "frames": int(sum(len(x) for x in ts.X)),
                "per_label": dict(sorted(Counter(ts.y).items())), "parts": ts.parts, "joint_set": "canonical",
                "space": "image", "fps": [float(recipe.fps)], "recipe": ts.recipe,
                "sources": [s["name"] for s in ts.sources], "data": ts.sources,
                "terms": "synthetic only (licence-clean)" if synthetic_only else RESEARCH_TERMS,
                "fit_seconds": round(time.time() - t0, 2),
                **{k: v for k, v in est.training_summary_.items() if k not in ("examples", "frames", "per_label")}}
    model = GestureModel(est, name=name, training=training)
    out = Path(out) if out else research_model_dir()
    save_model(model, out)
    return model, out
