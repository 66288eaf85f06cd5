"""Training sets assembled from real recordings: the research recipe of the default model.

:func:`research_training_set` builds the examples (canonical poses at the model's frame rate and
their labels) from ``../shared/data`` and the synthetic generator, deterministically given the
recipe's seeds. Only the TRAIN side of :mod:`.benchmark`'s splits is read (PKU-MMD recordings by
:func:`~.benchmark.pku_split`, MSR Action3D subjects :data:`~.benchmark.MSR_SUBJECTS` ``["train"]``),
so ``bench-gestures`` on the validation and test splits measures the model on people it never saw.

Parts of a recipe (:class:`ResearchRecipe`), each a source of its own:

``synthetic``
    The synthetic generator's clips of every label (the licence-clean model's material).
``pku_negatives``
    PKU-MMD: every body's time outside the five gestures (two-person interactions, idling,
    transitions), cut into chunks of ``chunk_s`` seconds, labelled neutral; projected through the
    Kinect v2 colour camera at 320x240 as the benchmark does, and with ``pku_views`` extra renders
    through random robot cameras (:class:`~.augment.VirtualCameras`) and the MoveNet corruption
    (:class:`~.augment.PoseNetworkNoise`).
``msr``
    MSR Action3D: high arm wave and two hand wave -> waving, hand clap -> clapping, bend -> bowing,
    every other action (horizontal arm wave left out: it is half a wave) -> neutral; the screen
    variant as recorded (``msr_plain``) and ``msr_views`` renders of the Real3D variant through
    random robot cameras and the MoveNet corruption.

The data are for research use only (``../shared/data/README.md``): a model trained on this set
must say so (:data:`RESEARCH_TERMS`, :attr:`TrainingSet.sources`).
"""
from __future__ import annotations

from dataclasses import asdict, dataclass, field
from pathlib import Path

import numpy as np

__all__ = ["ResearchRecipe", "TrainingSet", "ResearchSources", "RESEARCH_TERMS", "load_research_sources",
           "research_training_set", "negative_chunks", "labelled_examples"]

RESEARCH_TERMS = ("research use only: trained on PKU-MMD (Peking University) and MSR Action3D (Microsoft "
                  "Research) recordings, both licensed for non-commercial research use; not for commercial use")

_PKU = "pku_mmd/pku_mmd_train.tar.xz"
_MSR_SCREEN = "msr_action3d/MSRAction3DSkeleton_20joints_screen.tar.gz"
_MSR_REAL3D = "msr_action3d/MSRAction3DSkeletonReal3D.tar.gz"


@dataclass(frozen=True)
class ResearchRecipe:
    """What goes into the research training set (module doc). The defaults are the recipe chosen on
    the validation split (``docs/accuracy.md``, "The research default model")."""

    fps: float = 15.0
    synthetic_per_class: int = 150
    synthetic_seed: int = 0
    chunk_s: float = 3.0
    pku_negatives: bool = True
    pku_views: int = 1
    msr_plain: bool = True
    msr_views: int = 4
    msr_negatives: bool = True
    augment_seed: int = 100

    def to_dict(self) -> dict:
        return asdict(self)


@dataclass
class TrainingSet:
    """Examples (canonical ``(T, J, 4)`` or ``(T, J, 3)`` poses at ``recipe.fps``), labels, how many
    of each label every part gave, and the data sources with their terms."""

    X: list
    y: list
    parts: dict
    sources: list
    recipe: dict = field(default_factory=dict)


@dataclass
class ResearchSources:
    """The train-split recordings a research training set is made from (camera space)."""

    pku: list
    msr_screen: list
    msr_real3d: list


def _need(data_dir: Path, rel: str) -> Path:
    path = data_dir / rel
    if not path.exists():
        raise FileNotFoundError(
            f"the research training set needs {rel} under the data folder {data_dir} (missing: {path}); "
            "see ../shared/data/README.md for the recordings and their terms, or build the synthetic-only "
            "model instead")
    return path


def load_research_sources(data_dir="../shared/data", progress=None) -> ResearchSources:
    """Load the TRAIN side of PKU-MMD and MSR Action3D from ``data_dir``. Raises
    ``FileNotFoundError`` naming what is missing."""
    from gesturelets.recognition import benchmark as B
    from gesturelets.recognition.datasets import load_msr_action3d, load_pku_mmd

    data_dir = Path(data_dir)
    if not data_dir.is_dir():
        raise FileNotFoundError(f"the research training set reads the real recordings in a data folder; "
                                f"{data_dir} is not a folder (expected ../shared/data with pku_mmd/ and msr_action3d/)")
    paths = [_need(data_dir, rel) for rel in (_PKU, _MSR_SCREEN, _MSR_REAL3D)]
    say = progress or (lambda msg: None)
    say("loading PKU-MMD (train recordings)")
    pku = [q for q in load_pku_mmd(paths[0], space="camera") if B.pku_split(q.meta["recording"]) == "train"]
    train = set(B.MSR_SUBJECTS["train"])
    say("loading MSR Action3D (train subjects)")
    screen = [q for q in load_msr_action3d(paths[1], mirror=True) if q.subject in train]
    real3d = [q for q in load_msr_action3d(paths[2]) if q.subject in train]
    return ResearchSources(pku=pku, msr_screen=screen, msr_real3d=real3d)


def _at_rate(seq, fps: float):
    from gesturelets.recognition.frame_rate import retime_sequence

    return retime_sequence(seq, fps) if abs(seq.fps - fps) > 1e-9 else seq


def negative_chunks(sequences, fps: float, chunk_s: float = 3.0, targets=None, margin_s: float = 0.5,
                    min_seen: float = 0.6, label: str = "neutral"):
    """Every track's time outside its ``targets`` segments (and ``margin_s`` around them), at
    ``fps``, cut into back-to-back chunks of ``chunk_s`` seconds in which the person is seen in at
    least ``min_seen`` of the frames. Returns (canonical poses, labels)."""
    from gesturelets.recognition.benchmark import GESTURES
    from gesturelets.skeletons.joints import to_canonical

    targets = GESTURES if targets is None else tuple(targets)
    n = int(round(chunk_s * fps))
    margin = int(round(margin_s * fps))
    X, y = [], []
    for seq in sequences:
        q = _at_rate(seq, fps)
        for t in q.tracks:
            kp = to_canonical(t.keypoints, q.joint_set)
            near = np.zeros(len(kp), bool)
            for s in q.segments:
                if s.track == t.id and s.label in targets:
                    near[max(0, s.start - t.start - margin):max(0, s.end - t.start + margin)] = True
            for a in range(0, len(kp) - n + 1, n):
                c = kp[a:a + n]
                if near[a:a + n].any() or (c[..., -1] > 0).any(axis=1).mean() < min_seen:
                    continue
                X.append(c)
                y.append(label)
    return X, y


def labelled_examples(sequences, fps: float, names: dict | None = None, min_frames: int = 5):
    """Every labelled segment at ``fps`` as canonical poses, its label renamed by ``names``."""
    from gesturelets.skeletons.joints import to_canonical

    X, y = [], []
    for seq in sequences:
        q = _at_rate(seq, fps)
        for s in q.segments:
            t = q.track(s.track)
            kp = to_canonical(t.keypoints, q.joint_set)[max(0, s.start - t.start):s.end - t.start]
            if len(kp) >= min_frames:
                X.append(kp)
                y.append((names or {}).get(s.label, s.label))
    return X, y


def _msr_examples(sequences, fps: float, negatives: bool):
    from gesturelets.recognition.benchmark import GESTURES, MSR_IGNORED, MSR_TARGETS

    X, y = [], []
    for x, label in zip(*labelled_examples(sequences, fps, MSR_TARGETS)):
        if label in MSR_IGNORED:
            continue
        if label in GESTURES:
            X.append(x)
            y.append(label)
        elif negatives:
            X.append(x)
            y.append("neutral")
    return X, y


def _rendered(sequences, views: int, seed: int):
    from gesturelets.recognition.augment import PoseNetworkNoise, VirtualCameras

    images = VirtualCameras(n_views=views, random_state=seed).transform(sequences)
    return PoseNetworkNoise(random_state=seed + 1).transform(images)


def research_training_set(data_dir="../shared/data", recipe: ResearchRecipe | None = None, progress=None,
                          sources: ResearchSources | None = None) -> TrainingSet:
    """The research recipe's training set (module doc) from ``data_dir`` (or already loaded
    ``sources``). Deterministic: the same data, recipe and seeds give the same examples in the same
    order. Raises ``FileNotFoundError`` when the data are missing."""
    from gesturelets.recognition import benchmark as B
    from gesturelets.recognition.synthetic import ALL_LABELS, generate_clips
    from gesturelets.skeletons.joints import to_canonical

    recipe = recipe or ResearchRecipe()
    say = progress or (lambda msg: None)
    src = sources if sources is not None else load_research_sources(data_dir, progress)
    fps = float(recipe.fps)
    X, y, parts = [], [], {}

    def add(part, Xp, yp):
        X.extend(Xp)
        y.extend(yp)
        parts[part] = {label: yp.count(label) for label in sorted(set(yp))}
        say(f"{part}: {len(Xp)} examples")

    if recipe.synthetic_per_class > 0:
        clips = generate_clips(int(recipe.synthetic_per_class), seed=int(recipe.synthetic_seed), labels=ALL_LABELS,
                               fps=fps)
        syn_X, syn_y = [], []
        for c in clips:
            for seg, kp in c.labelled_segments():
                syn_X.append(to_canonical(kp, c.joint_set))
                syn_y.append(seg.label)
        add("synthetic", syn_X, syn_y)
    if recipe.pku_negatives:
        add("pku-mmd", *negative_chunks([B.kinect_image(q, B.SMALL) for q in src.pku], fps, recipe.chunk_s))
        if recipe.pku_views > 0:
            add("pku-mmd virtual cameras",
                *negative_chunks(_rendered(src.pku, recipe.pku_views, recipe.augment_seed), fps, recipe.chunk_s))
    if recipe.msr_plain:
        add("msr-action3d", *_msr_examples(src.msr_screen, fps, recipe.msr_negatives))
    if recipe.msr_views > 0:
        add("msr-action3d virtual cameras",
            *_msr_examples(_rendered(src.msr_real3d, recipe.msr_views, recipe.augment_seed + 100), fps,
                           recipe.msr_negatives))
    if not X:
        raise ValueError("the recipe selects no training material")
    sources = []
    if recipe.synthetic_per_class > 0:
        sources.append({"name": "synthetic", "terms": "generated by gesturelets (licence-clean)"})
    if recipe.pku_negatives:
        sources.append({"name": "PKU-MMD phase 1, train recordings", "file": _PKU, "terms": "research use only"})
    if recipe.msr_plain or recipe.msr_views > 0:
        files = ([_MSR_SCREEN] if recipe.msr_plain else []) + ([_MSR_REAL3D] if recipe.msr_views > 0 else [])
        sources.append({"name": "MSR Action3D, subjects " + ", ".join(str(s) for s in B.MSR_SUBJECTS["train"]),
                        "file": ", ".join(files), "terms": "research use only"})
    return TrainingSet(X=X, y=y, parts=parts, sources=sources, recipe=recipe.to_dict())
