"""The bag-of-gesturelets estimator (Meshry, Hussein & Torki, WACV 2016), scikit-learn style.

``fit(X, y)``: X a list of ``(T, J, C)`` pose arrays of one joint set (param ``joint_set``), y their
labels. Training:

1. gesturelet descriptors of every example and of its left/right mirror (``mirror``);
2. block RMS (the ``"rms"`` form) and a k-means codebook of ``codebook_size`` words, plus a small
   codebook of posture words (``posture_words``);
3. soft-binned (``neighbours`` nearest words) L1 histograms per example → one linear SVM per class
   (one-vs-all; examples of no target class are negatives for all) → per-word class weights;
   a frame's class score is its soft-assigned word weights plus the SVM bias, so the mean score of a
   segment is the SVM decision on its histogram and the best segment is a maximum subarray;
   the detector's SVMs also train on ``part_histograms`` histograms of short stretches of each
   example (:func:`part_histograms`), so that the frame scores rise over every part of a gesture,
   not only over a whole one; the trimmed-clip recognition head trains on whole examples only;
4. the detector's tuning (:mod:`.tuning`) on *streams* built from the training examples
   (concatenated in random order, negatives included) with scores from a cross-fit, so that it
   sees held-out scores: per-class thresholds on the running maximum-subarray sum, then
   (``detector_tuning="segments"``, the default) per-class frame-score shifts, thresholds and event
   widenings chosen by running the detector itself;
5. a multinomial logistic regression on histograms gives each detection's probability.

Variants: ``vanilla`` fires when the running sum crosses the threshold; ``generated`` adds mixing
histograms (the end of one example joined to the start of another) as negatives and waits for
``negative_wait`` consecutive negative frame scores before emitting, so an event ends where the
gesture ends; ``neutral`` trains a neutral class (the ``neutral_label`` examples and every
non-target label) whose detection resets all detectors, and emits when the score has turned
negative (``negative_wait``).

Why each default is what it is, with the measurements: ``docs/method.md``.
"""
from __future__ import annotations

from typing import Callable, Sequence

import numpy as np
from sklearn.base import BaseEstimator, ClassifierMixin

from gesturelets.recognition.cancellation import check_cancelled
from gesturelets.recognition.codebook import Codebook, histogram
from gesturelets.recognition.descriptor import (DescriptorConfig, apply_weights, block_rms, posture, raw_descriptors,
                                                weigh, weight_vector)
from gesturelets.recognition.tuning import first_frames, kadane, learn_thresholds, tune_detector
from gesturelets.skeletons.joints import get_joint_set, mirror as mirror_poses

__all__ = ["BagOfGesturelets", "VARIANTS", "DEFAULT_WAIT", "PAPER_PARAMS", "DETECTOR_TUNINGS"]

VARIANTS = ("neutral", "vanilla", "generated")
DETECTOR_TUNINGS = ("segments", "events")
DEFAULT_WAIT = {"vanilla": 0, "neutral": 3, "generated": 6}
OTHER = "_other"
PAPER_PARAMS = dict(normalisation="paper", use_angles=True, alpha=0.8, beta=0.4, gamma=1.0, codebook_size=2000,
                    neighbours=2, weight_factor=3.0, arm_weight=0.0, part_histograms=0, posture_words=0)


def is_negative_label(label: str) -> bool:
    """Labels ``other`` and ``other:...`` (distractors) are negatives unless named in ``labels``."""
    return label == "other" or label.startswith("other:")


class BagOfGesturelets(ClassifierMixin, BaseEstimator):
    """Bag-of-gesturelets gesture recogniser and online detector.

    Defaults are the best measured here (``docs/method.md``); the paper's are :data:`PAPER_PARAMS`
    (unit norm, angles, alpha 0.8, beta 0.4, gamma 1, no arm block, K 2000, m 2, weight 3, whole
    clips, no posture words).

    Parameters
    ----------
    variant : {"neutral", "vanilla", "generated"}, default="neutral"
        How events are emitted (module docstring): at the threshold crossing (``vanilla``), or once
        the score has been negative ``negative_wait`` frames, with mixing histograms as negatives
        (``generated``) or a neutral class that resets every detector (``neutral``).
    alpha, beta, gamma : float, default=3.0, 1.5, 1.0
        Weights of the velocity, acceleration and joint-angle velocity blocks (paper: 0.8, 0.4, 1).
    codebook_size : int, default=1000
        Words K of the k-means codebook.
    neighbours : int, default=2
        Soft binning: each frame votes for its m nearest words (and m nearest posture words).
    weight_factor : float, default=3.0
        Weight of a missed gesture against a false alarm in the thresholds and the tuning.
    normalisation : {"rms", "paper"}, default="rms"
        ``rms``: each block divided by its training RMS, then weighted; ``paper``: one unit norm.
    use_angles : bool, default=False
        Add the joint-angle velocity block.
    scale : {"torso", "height"}, default="torso"
        The body scale positions and derivatives are divided by.
    use_3d : bool, default=False
        Camera-space input: use x, y, z instead of the pinhole projection.
    negative_wait : int or None, default=None
        Frames of negative score before an armed detection is emitted; None: the variant's
        (:data:`DEFAULT_WAIT`).
    svm_c : float, default=1.0
        ``C`` of the one-vs-all linear SVMs.
    mirror : bool, default=True
        Also train on each example's left/right mirror (off for data where the side matters).
    joint_set : str, default="coco17"
        Joint set of the poses (``"canonical"`` takes canonical poses).
    labels : sequence of str or None, default=None
        Target gestures; other labels become negatives (the neutral class of ``neutral``). None:
        every label but ``neutral_label`` and ``other`` / ``other:...``.
    neutral_label : str, default="neutral"
        The label of standing still.
    threshold_streams : int, default=2
        Streams per draw of the tuning streams.
    random_state : int or None, default=0
        Seeds the codebooks, the cross-fit folds, the stream draws and the part histograms.
    max_codebook_samples : int, default=60000
        k-means fits on at most this many descriptors.
    block_clip : float or None, default=None
        ``rms`` form: cap each block's norm at this many times its training RMS.
    max_threshold_frames : int, default=40000
        Frames of each tuning stream (a random subset of the examples; 0: all).
    recognition_head : {"sqrt", "linear"}, default="sqrt"
        Trimmed-clip classifier: SVMs on square-rooted histograms of the main words, or the
        detector's SVMs (the mean frame score).
    detector_tuning : {"segments", "events"}, default="segments"
        ``segments``: per-class frame-score shift, threshold and event widening chosen by running the
        detector on the tuning streams (:func:`~.tuning.tune_detector`); ``events``: thresholds from
        hit / false-alarm counts only (:func:`~.tuning.learn_thresholds`).
    max_tuning_frames : int, default=12000
        Frames of the tuning streams the ``segments`` tuning runs the detector over.
    max_false_rate : float, default=0.02
        ``segments`` tuning: the most false-alarm time (a fraction of the streams' negative time) a
        class may add over the untuned detector's.
    arm_weight : float, default=1.5
        Weight of the arm block (elbows and wrists relative to their shoulder); 0 drops it.
    cross_fit_folds : int, default=2
        Folds of the cross-fit that gives the tuning held-out frame scores.
    tuning_repeats : int, default=6
        Draws of the tuning streams; thresholds, shifts and widenings are their means.
    part_histograms : int, default=3
        Histograms of random stretches (10-30 % of its frames) of each example the detector's SVMs
        also train on; 0: whole examples only.
    posture_words : int, default=128
        Words of the posture codebook (:func:`~.descriptor.posture`: the neck over the shoulder
        width), whose bins follow the main words' in every histogram and word table; 0: none.
    posture_weight : float, default=0.15
        The share of each frame's vote that goes to its posture words.
    fps : float or None, default=None
        The model's own frame rate: every track is re-timed to it before the descriptor, in
        training (:func:`~.training.train_model`), offline (:meth:`detect` given the poses' rate)
        and live (:class:`~.online.OnlineDetector`), so the model detects the same gestures at any
        camera rate (:mod:`.frame_rate`). None: poses are read at whatever rate they come (models
        written before this parameter).

    Attributes
    ----------
    classes_ : ndarray of str, shape (C,)
        The detector's classes: the target gestures, then the neutral class where there is one.
    descriptor_config_ : DescriptorConfig
        The descriptor's joint set, scale and angle block.
    dim_ : int
        Coordinates per joint (2, or 3 with ``use_3d`` on camera-space poses).
    rms_ : ndarray, shape (5,)
        Training RMS of the P, dP, d²P, dΘ and arm blocks.
    codebook_, posture_codebook_ : Codebook, Codebook or None
        The main words and the posture words (None when ``posture_words`` is 0).
    n_words_ : int
        Histogram bins: the main words, then the posture words.
    hist_scale_ : float
        Histograms are multiplied by this (1 / their median norm) before the SVMs.
    W_, b_ : ndarray, shape (C, n_words_) float32 and (C,)
        Per-word class weights of the detector's SVMs (times ``hist_scale_``) and the biases,
        ``frame_shift_`` included: a frame's class score is its soft-assigned rows of ``W_`` plus ``b_``.
    Wr_, br_, rec_scale_ : ndarray, ndarray, float
        The trimmed-clip recognition head (``decision_function``).
    lr_classes_, V_, c_ : ndarray, ndarray (L, n_words_) float32, ndarray (L,)
        The probability model: its classes (``classes_``, plus ``"_other"`` where negatives exist),
        per-word weights and intercepts.
    word_table_ : ndarray, shape (n_words_, C + L) float32
        ``W_`` and ``V_`` side by side: what a frame's words add up to.
    negative_wait_, neutral_index_ : int, int
        Frames of negative score before emitting; the neutral class's index (-1: none).
    thresholds_, frame_shift_, extend_ : ndarray (C,), (C,), (C, 2)
        Per class: the threshold on the running maximum-subarray sum, the frame-score shift and the
        event widening (lead, tail: fractions of its length) the tuning chose.
    untuned_classes_ : list of str
        Classes whose held-out scores gave no threshold (a fallback from their training examples).
    training_summary_ : dict
        Counts and tuning results, stored in the model file.
    """

    def __init__(self, variant: str = "neutral", alpha: float = 3.0, beta: float = 1.5, gamma: float = 1.0,
                 codebook_size: int = 1000, neighbours: int = 2, weight_factor: float = 3.0,
                 normalisation: str = "rms", use_angles: bool = False, scale: str = "torso",
                 use_3d: bool = False, negative_wait: int | None = None, svm_c: float = 1.0,
                 mirror: bool = True, joint_set: str = "coco17", labels: Sequence[str] | None = None,
                 neutral_label: str = "neutral", threshold_streams: int = 2, random_state: int | None = 0,
                 max_codebook_samples: int = 60_000, block_clip: float | None = None,
                 max_threshold_frames: int = 40_000, recognition_head: str = "sqrt",
                 detector_tuning: str = "segments", max_tuning_frames: int = 12_000,
                 max_false_rate: float = 0.02, arm_weight: float = 1.5, cross_fit_folds: int = 2,
                 tuning_repeats: int = 6, part_histograms: int = 3, posture_words: int = 128,
                 posture_weight: float = 0.15, fps: float | None = None):
        self.variant = variant
        self.alpha = alpha
        self.beta = beta
        self.gamma = gamma
        self.codebook_size = codebook_size
        self.neighbours = neighbours
        self.weight_factor = weight_factor
        self.normalisation = normalisation
        self.use_angles = use_angles
        self.scale = scale
        self.use_3d = use_3d
        self.negative_wait = negative_wait
        self.svm_c = svm_c
        self.mirror = mirror
        self.joint_set = joint_set
        self.labels = labels
        self.neutral_label = neutral_label
        self.threshold_streams = threshold_streams
        self.random_state = random_state
        self.max_codebook_samples = max_codebook_samples
        self.block_clip = block_clip
        self.max_threshold_frames = max_threshold_frames
        self.recognition_head = recognition_head
        self.detector_tuning = detector_tuning
        self.max_tuning_frames = max_tuning_frames
        self.max_false_rate = max_false_rate
        self.arm_weight = arm_weight
        self.cross_fit_folds = cross_fit_folds
        self.tuning_repeats = tuning_repeats
        self.part_histograms = part_histograms
        self.posture_words = posture_words
        self.posture_weight = posture_weight
        self.fps = fps

    # -- validation ------------------------------------------------------------------------
    def _check_params(self):
        if self.variant not in VARIANTS:
            raise ValueError(f"variant must be one of {', '.join(VARIANTS)}, got {self.variant!r}")
        for name in ("alpha", "beta", "gamma", "weight_factor", "svm_c", "arm_weight"):
            v = getattr(self, name)
            if not (isinstance(v, (int, float)) and np.isfinite(v) and v >= 0):
                raise ValueError(f"{name} must be a non-negative number, got {v!r}")
        if int(self.codebook_size) < 2:
            raise ValueError(f"codebook_size must be >= 2, got {self.codebook_size!r}")
        if int(self.neighbours) < 1:
            raise ValueError(f"neighbours must be >= 1, got {self.neighbours!r}")
        if not (isinstance(self.cross_fit_folds, (int, np.integer)) and self.cross_fit_folds >= 2):
            raise ValueError(f"cross_fit_folds must be an integer >= 2, got {self.cross_fit_folds!r}")
        if not (isinstance(self.tuning_repeats, (int, np.integer)) and self.tuning_repeats >= 1):
            raise ValueError(f"tuning_repeats must be an integer >= 1, got {self.tuning_repeats!r}")
        if not (isinstance(self.part_histograms, (int, np.integer)) and self.part_histograms >= 0):
            raise ValueError(f"part_histograms must be an integer >= 0, got {self.part_histograms!r}")
        if not (isinstance(self.posture_words, (int, np.integer)) and self.posture_words >= 0):
            raise ValueError(f"posture_words must be an integer >= 0, got {self.posture_words!r}")
        if not (isinstance(self.posture_weight, (int, float)) and 0.0 <= self.posture_weight < 1.0):
            raise ValueError(f"posture_weight must be within [0, 1), got {self.posture_weight!r}")
        if self.recognition_head not in ("sqrt", "linear"):
            raise ValueError(f"recognition_head must be 'sqrt' or 'linear', got {self.recognition_head!r}")
        if self.detector_tuning not in DETECTOR_TUNINGS:
            raise ValueError(f"detector_tuning must be one of {', '.join(DETECTOR_TUNINGS)}, "
                             f"got {self.detector_tuning!r}")
        if not (isinstance(self.max_false_rate, (int, float)) and 0.0 <= self.max_false_rate < 1.0):
            raise ValueError(f"max_false_rate must be within [0, 1), got {self.max_false_rate!r}")
        if self.fps is not None and not (isinstance(self.fps, (int, float)) and not isinstance(self.fps, bool)
                                         and np.isfinite(self.fps) and 1.0 <= self.fps <= 240.0):
            raise ValueError(f"fps must be None or a frame rate within 1..240, got {self.fps!r}")
        if self.normalisation not in ("rms", "paper"):
            raise ValueError(f"normalisation must be 'rms' or 'paper', got {self.normalisation!r}")
        get_joint_set(self.joint_set)

    def _config(self) -> DescriptorConfig:
        return DescriptorConfig(joint_set=self.joint_set, scale=self.scale, use_3d=bool(self.use_3d),
                                angles=bool(self.use_angles))

    def _check_x(self, X) -> list[np.ndarray]:
        if isinstance(X, np.ndarray) and X.ndim == 3:
            X = [X]
        out = []
        js = get_joint_set(self.joint_set)
        for i, x in enumerate(X):
            x = np.asarray(x, dtype=np.float32)
            if x.ndim != 3 or x.shape[1] != js.size or x.shape[2] not in (3, 4):
                raise ValueError(f"example {i}: expected a ({'{T}'}, {js.size}, 3|4) pose array of joint set "
                                 f"{js.name!r}, got shape {x.shape}")
            out.append(x)
        return out

    # -- descriptors -----------------------------------------------------------------------
    def _raw(self, x: np.ndarray):
        return raw_descriptors(x, self.descriptor_config_)

    def weigh_descriptors(self, raw: np.ndarray) -> np.ndarray:
        """Weighted descriptors (float32) of raw descriptor rows (:func:`~.descriptor.raw_descriptors`):
        this model's block weights, normalisation and cap. The weight vector is cached: the online
        detector's numpy lane calls this every frame."""
        if not self.block_clip:
            key = (self.dim_, self.alpha, self.beta, self.gamma, self.normalisation, self.use_angles,
                   self.arm_weight, tuple(np.asarray(self.rms_).tolist()))
            cache = self.__dict__.get("_wcache")
            if cache is None or cache[0] != key:
                cols, w = weight_vector(self.dim_, self.alpha, self.beta, self.gamma, self.normalisation,
                                        self.rms_, self.use_angles, self.arm_weight)
                cache = self.__dict__["_wcache"] = (key, cols, w)
            return apply_weights(raw, cache[1], cache[2], self.normalisation)
        return weigh(raw, self.dim_, self.alpha, self.beta, self.gamma, self.normalisation, self.rms_,
                     self.use_angles, self.block_clip, self.arm_weight)

    def _assign(self, x: np.ndarray):
        raw, valid = self._raw(x)
        idx, w = self._soft_assign(self.weigh_descriptors(raw))
        w = w * valid[:, None]
        return idx, w, valid

    def _soft_assign(self, d: np.ndarray):
        """Word indices and weights of weighted descriptors ``d``: the m nearest words of the main
        codebook and, with a posture codebook, the m nearest of its words (indices after the main
        ones), weighted ``1 - posture_weight`` and ``posture_weight``."""
        m = int(self.neighbours)
        idx, w = self.codebook_.assign(d, m)
        pc = getattr(self, "posture_codebook_", None)
        if pc is None:
            return idx, w
        pi, pw = pc.assign(posture(d, self.dim_), m)
        share = np.float32(self.posture_weight)
        return (np.concatenate([idx, pi + self.codebook_.size], axis=1),
                np.concatenate([w * (np.float32(1.0) - share), pw * share], axis=1))

    @property
    def n_words_(self) -> int:
        """Histogram bins: the main codebook's words, then the posture codebook's."""
        pc = getattr(self, "posture_codebook_", None)
        return self.codebook_.size + (pc.size if pc is not None else 0)

    # -- fitting ---------------------------------------------------------------------------
    def fit(self, X, y, progress: Callable[[float, str], None] | None = None,
            cancelled: Callable[[], bool] | None = None):
        """Fit on pose arrays ``X`` and labels ``y``. ``progress(fraction, stage)``; ``cancelled()``
        returning true raises :class:`~.cancellation.Cancelled`. Returns self."""
        from threadpoolctl import threadpool_limits

        # small problems: one BLAS thread (threads only fight each other on a busy machine)
        frames = sum(len(x) for x in X) if isinstance(X, (list, tuple)) else 0
        with threadpool_limits(limits=1 if frames < 200_000 else None):
            return self._fit(X, y, progress, cancelled)

    def _fit(self, X, y, progress, cancelled):
        from sklearn.linear_model import LogisticRegression

        self._check_params()
        say = progress or (lambda f, msg="": None)
        X = self._check_x(X)
        y = np.asarray([str(v) for v in y])
        if len(X) == 0:
            raise ValueError("empty training set: no labelled examples")
        if len(X) != len(y):
            raise ValueError(f"{len(X)} examples but {len(y)} labels")
        rng = np.random.default_rng(self.random_state)
        self.descriptor_config_ = self._config()

        present = sorted(set(y.tolist()))
        if self.labels is not None:
            targets = [str(l) for l in self.labels if str(l) != self.neutral_label]
            missing = [l for l in targets if l not in present]
            if missing:
                raise ValueError(f"label(s) with no training examples: {', '.join(missing)} "
                                 f"(present: {', '.join(present)})")
        else:
            targets = [l for l in present if l != self.neutral_label and not is_negative_label(l)]
        if not targets:
            raise ValueError("no gesture label to learn (only neutral examples)")
        negatives = [l for l in present if l not in targets]
        classes = list(targets)
        if self.variant == "neutral" and negatives:
            classes.append(self.neutral_label)
        cls_of = {l: classes.index(l) for l in targets}
        if self.variant == "neutral":
            for l in negatives:
                cls_of[l] = classes.index(self.neutral_label)
        yi = np.array([cls_of.get(l, -1) for l in y])  # -1: negative for every class
        if len(classes) < 2 and not (yi < 0).any():
            raise ValueError("need at least two labels (or negative examples) to train a detector")

        # 1. descriptors (+ mirror)
        say(0.02, "descriptors")
        raws, owner, skipped = [], [], []
        for i, x in enumerate(X):
            r, v = raw_descriptors(x, self.descriptor_config_)
            if not v.any():
                skipped.append(i)
                continue
            raws.append((r, v))
            owner.append(i)
            if self.mirror:
                raws.append(raw_descriptors(mirror_poses(x, self.joint_set), self.descriptor_config_))
                owner.append(i)
            check_cancelled(cancelled)
        if not raws:
            raise ValueError("no training example shows a body: every joint of every frame is missing "
                             "(or too few joints to measure the body's scale)")
        if skipped:
            import logging
            logging.getLogger(__name__).warning(
                "skipped %d of %d training examples that show no measurable body (e.g. example %d, %s)",
                len(skipped), len(X), skipped[0], y[skipped[0]])
        for l in classes:
            if not any(yi[o] == classes.index(l) for o in owner):
                raise ValueError(f"label {l!r}: none of its examples shows a body")
        owner = np.array(owner)
        self.dim_ = 3 if (self.use_3d and X[0].shape[2] == 4) else 2
        self.rms_ = block_rms([r[v] for r, v in raws], self.dim_)
        descs = [self.weigh_descriptors(r) for r, _ in raws]

        # 2. codebook
        say(0.15, "codebook")
        allv = np.concatenate([d[v] for d, (_, v) in zip(descs, raws)])
        self.codebook_ = Codebook(int(self.codebook_size), self.random_state,
                                  max_fit_samples=int(self.max_codebook_samples)).fit(allv)
        # posture words: a second, small codebook of the body's shape alone (descriptor.posture), so a
        # held bow gets words of its own without taking the main words' resolution from the arms
        self.posture_codebook_ = None
        if int(self.posture_words):
            self.posture_codebook_ = Codebook(int(self.posture_words), self.random_state,
                                              max_fit_samples=int(self.max_codebook_samples)).fit(posture(allv, self.dim_))
        check_cancelled(cancelled)
        say(0.45, "histograms")
        assigns = []
        for d, (_, v) in zip(descs, raws):
            idx, w = self._soft_assign(d)
            assigns.append((idx, w * v[:, None], v))
        K = self.n_words_
        H = np.stack([histogram(i, w, K, v) for i, w, v in assigns])
        ya = yi[owner]
        row_example = np.arange(len(assigns))  # the example each histogram row comes from (-1: mixed)
        if int(self.part_histograms):
            parts, part_of = part_histograms(assigns, int(self.part_histograms), K, rng)
            if len(parts):
                H = np.vstack([H, parts])
                ya = np.concatenate([ya, ya[part_of]])
                row_example = np.concatenate([row_example, part_of])
        # generated: mixing histograms (end of one example + start of another) as negatives
        if self.variant == "generated":
            mix = []
            n = len(assigns)
            for _ in range(n):
                a, b = rng.integers(n, size=2)
                if ya[a] == ya[b]:
                    continue
                ia, wa, va = assigns[a]
                ib, wb, vb = assigns[b]
                ha, hb = len(ia) // 2, len(ib) // 2
                mi = np.concatenate([ia[ha:], ib[:hb]])
                mw = np.concatenate([wa[ha:], wb[:hb]])
                mv = np.concatenate([va[ha:], vb[:hb]])
                if mv.any():
                    mix.append(histogram(mi, mw, K, mv))
            if mix:
                H = np.vstack([H, np.stack(mix)])
                ya = np.concatenate([ya, np.full(len(mix), -1)])
                row_example = np.concatenate([row_example, np.full(len(mix), -1)])
        # rows: the examples' own histograms, then their stretches, then the mixes (of no example)
        mixed = row_example < 0
        stretch = (np.arange(len(H)) >= len(assigns)) & ~mixed
        whole = ~stretch
        nrm = np.median(np.linalg.norm(H, axis=1))
        self.hist_scale_ = float(1.0 / nrm) if nrm > 0 else 1.0
        Hs = H * self.hist_scale_

        say(0.6, "classifiers")
        self.classes_ = np.array(classes)
        self.W_, self.b_ = self._fit_svms(Hs, ya, len(classes))
        check_cancelled(cancelled)
        # trimmed-clip recognition head: SVMs on square-rooted (Hellinger) histograms classify whole
        # clips better; the detector keeps the linear per-word weights above
        if self.recognition_head == "sqrt":
            # the main words only: posture words tell a held bow from standing still in a stream; on
            # whole trimmed clips they only add noise
            R = np.sqrt(H[whole][:, :self.codebook_.size])
            nr = np.median(np.linalg.norm(R, axis=1))
            self.rec_scale_ = float(1.0 / nr) if nr > 0 else 1.0
            Wr, br = self._fit_svms(R * self.rec_scale_, ya[whole], len(classes), scale=1.0)
            self.Wr_ = np.zeros((len(classes), K))
            self.Wr_[:, :R.shape[1]] = Wr * self.rec_scale_
            self.br_ = br
        else:
            self.rec_scale_ = 0.0
            self.Wr_, self.br_ = self.W_.astype(np.float64), self.b_.copy()
        check_cancelled(cancelled)

        # probability model
        lr_classes = list(classes) + ([OTHER] if (ya < 0).any() else [])
        ylr = np.where(ya >= 0, ya, len(classes))
        coef = np.zeros((len(lr_classes), K))
        icpt = np.zeros(len(lr_classes))
        present_lr = np.unique(ylr)
        if len(present_lr) >= 2:
            lr = LogisticRegression(C=1.0, max_iter=2000)
            # the probability model fits in seconds on a few thousand histograms per class; a
            # million-descriptor training set would spend most of its time budget here otherwise
            keep = _per_class_subset(ylr, PROBABILITY_EXAMPLES_PER_CLASS, rng)
            lr.fit(Hs[keep], ylr[keep])
            if len(lr.classes_) == 2:
                coef[lr.classes_[1]], icpt[lr.classes_[1]] = lr.coef_[0], lr.intercept_[0]
            else:
                coef[lr.classes_] = lr.coef_
                icpt[lr.classes_] = lr.intercept_
        self.lr_classes_ = np.array(lr_classes)
        self.V_ = (coef * self.hist_scale_).astype(np.float32)
        self.c_ = icpt
        check_cancelled(cancelled)

        # thresholds learned on streams of held-out scores
        say(0.75, "thresholds")
        self.negative_wait_ = int(DEFAULT_WAIT[self.variant] if self.negative_wait is None else self.negative_wait)
        self.neutral_index_ = classes.index(self.neutral_label) if self.neutral_label in classes else -1
        self.thresholds_, shift, self.extend_, self.untuned_classes_ = self._learn_thresholds(
            assigns, owner, yi, Hs[~mixed], ya[~mixed], row_example[~mixed], rng, cancelled)
        self.b_ = self.b_ + shift
        self.frame_shift_ = shift
        if self.recognition_head == "linear":  # the linear head is the detector's mean frame score
            self.br_ = self.b_.copy()
        self._prepare()
        self.training_summary_ = {
            "examples": int(len(X)), "frames": int(sum(len(x) for x in X)),
            "per_label": {l: int((y == l).sum()) for l in present},
            "descriptors": int(len(allv)), "codebook_size": int(self.codebook_.size),
            "posture_words": int(K - self.codebook_.size),
            "skipped_examples": int(len(skipped)),
            "part_histograms": int(stretch.sum()),
            "untuned_classes": list(self.untuned_classes_),
            "frame_shift": [round(float(v), 6) for v in self.frame_shift_],
            "extend": np.round(self.extend_, 3).tolist(),
        }
        say(1.0, "done")
        return self

    def _fit_svms(self, Hs: np.ndarray, ya: np.ndarray, n_classes: int, scale: float | None = None):
        from sklearn.svm import LinearSVC

        K = Hs.shape[1]
        W = np.zeros((n_classes, K))
        b = np.zeros(n_classes)
        for c in range(n_classes):
            t = (ya == c).astype(int)
            if t.all() or not t.any():  # degenerate (a cross-fit fold without this class)
                b[c] = 1.0 if t.all() else -1.0
                continue
            svm = LinearSVC(C=float(self.svm_c), class_weight="balanced", max_iter=5000,
                            random_state=0)
            svm.fit(Hs, t)
            W[c], b[c] = svm.coef_[0], svm.intercept_[0]
        return (W * (self.hist_scale_ if scale is None else scale)).astype(np.float32), b

    def _learn_thresholds(self, assigns, owner, yi, Hs, ya, row_example, rng, cancelled):
        """The detector's tuning on streams of cross-fit (held-out) frame scores: per class the
        threshold, the frame-score shift and the widening (lead, tail), each the mean over
        ``tuning_repeats`` random draws of the streams. Returns (thresholds, shift, widening,
        untuned classes).

        Why repeats: the tuning sees a random share of the training streams (``max_tuning_frames``),
        and which share moved a gesture's tpr by up to 0.11 (``docs/method.md``)."""
        n_classes = len(self.classes_)
        n_ex = int(owner.max()) + 1
        # k-fold cross-fit over original examples (a mirror goes with its original), per class
        k_folds = int(self.cross_fit_folds)
        folds = np.zeros(n_ex, dtype=int)
        for c in np.unique(yi):
            members = np.flatnonzero(yi == c)
            rng.shuffle(members)
            folds[members] = np.arange(len(members)) % k_folds
        scored = [None] * len(assigns)
        for f in range(k_folds):
            train = folds[owner] != f
            rows = train[row_example]
            if len(np.unique(ya[rows])) < 2:
                W, b = self.W_, self.b_
            else:
                W, b = self._fit_svms(Hs[rows], ya[rows], n_classes)
            for k in np.flatnonzero(~train):
                idx, w, v = assigns[k]
                scored[k] = _assigned_scores(idx, w, W, b) * v[:, None]
        originals = np.flatnonzero(np.r_[True, owner[1:] != owner[:-1]])  # first copy of each example
        total = sum(len(scored[k]) for k in originals)
        cap = int(self.max_threshold_frames)
        untuned: set[int] = set()
        fallback: dict[int, float] = {}
        runs = []
        for _ in range(int(self.tuning_repeats)):
            streams = []
            for _ in range(max(1, int(self.threshold_streams))):
                order = rng.permutation(originals)
                if cap and total > cap:  # a random subset of about cap frames
                    lens = np.array([len(scored[k]) for k in order])
                    order = order[:max(1, int(np.searchsorted(np.cumsum(lens), cap)))]
                s = np.concatenate([scored[k] for k in order])
                truth = np.concatenate([np.full(len(scored[k]), yi[owner[k]]) for k in order])
                seg = np.concatenate([np.full(len(scored[k]), j) for j, k in enumerate(order)])
                streams.append((s, truth, seg))
                check_cancelled(cancelled)
            thresholds = learn_thresholds(streams, n_classes, float(self.weight_factor))
            for c in np.flatnonzero(~np.isfinite(thresholds)):
                # a class whose held-out scores never turn positive on its own frames (a handful of
                # examples): the median best segment score of its training examples under the fitted
                # SVMs, so that the model stays usable and says so in its summary
                if c not in fallback:
                    sums = [kadane(_assigned_scores(idx, w, self.W_, self.b_)[v, c])[0]
                            for k, (idx, w, v) in enumerate(assigns) if yi[owner[k]] == c]
                    sums = [x for x in sums if x > 0]
                    fallback[c] = float(np.median(sums)) if sums else 1e12
                thresholds[c] = fallback[c]
                untuned.add(int(c))
            shift, extend = np.zeros(n_classes), np.zeros((n_classes, 2))
            if self.detector_tuning == "segments":
                # a bounded share of the threshold streams: the tuning runs ~100 settings times 13
                # widenings over every frame it sees (all frames: +1.6 s a fit of 10^5 descriptors)
                shift, thresholds, extend = tune_detector(
                    first_frames(streams, int(self.max_tuning_frames)), thresholds, float(self.weight_factor),
                    self.negative_wait_, self.neutral_index_, max_false_rate=float(self.max_false_rate),
                    cancelled=cancelled)
            runs.append((thresholds, shift, extend))
        mean = [np.mean([r[i] for r in runs], axis=0) for i in range(3)]
        return mean[0], mean[1], mean[2], [str(self.classes_[c]) for c in sorted(untuned)]

    def with_joint_set(self, joint_set: str) -> "BagOfGesturelets":
        """The same fitted model reading poses of another joint set (everything after the mapping
        to canonical joints is shared); ``"canonical"`` takes canonical poses."""
        import copy

        from gesturelets.skeletons.joints import get_joint_set
        get_joint_set(joint_set)
        other = copy.copy(self)
        other.joint_set = joint_set
        if hasattr(self, "descriptor_config_"):
            other.descriptor_config_ = DescriptorConfig(joint_set=joint_set, scale=self.scale,
                                                        use_3d=bool(self.use_3d), angles=bool(self.use_angles))
        return other

    # -- scoring ---------------------------------------------------------------------------
    def _prepare(self):
        """Combined per-word table (K, C + L) of class weights and probability-model weights."""
        self.word_table_ = np.ascontiguousarray(np.concatenate([self.W_.T, self.V_.T], axis=1), dtype=np.float32)

    def _check_fitted(self):
        if not hasattr(self, "W_"):
            from sklearn.exceptions import NotFittedError
            raise NotFittedError("this BagOfGesturelets is not fitted yet; call fit first")

    def frame_scores(self, poses: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Per-frame class scores ``(T, C)``, probability-model terms ``(T, L)`` and validity ``(T,)``
        (invalid frames score 0)."""
        self._check_fitted()
        x = self._check_x([poses])[0]
        idx, w, valid = self._assign(x)
        both = (w[:, :, None] * self.word_table_[idx]).sum(axis=1)
        C = len(self.classes_)
        s = (both[:, :C] + self.b_) * valid[:, None]
        return s, both[:, C:], valid

    def histograms(self, X) -> np.ndarray:
        self._check_fitted()
        out = []
        for x in self._check_x(X):
            idx, w, valid = self._assign(x)
            out.append(histogram(idx, w, self.n_words_, valid))
        return np.stack(out) * self.hist_scale_ if out else np.zeros((0, self.n_words_))

    def decision_function(self, X) -> np.ndarray:
        """Trimmed-clip decisions ``(n, C)``: the recognition head on each sequence's histogram
        (``recognition_head="linear"``: the detector's SVMs, i.e. the mean per-frame score)."""
        H = self.histograms(X) / self.hist_scale_
        if self.recognition_head == "sqrt" and getattr(self, "rec_scale_", 0.0) > 0:
            H = np.sqrt(H)
        return H @ self.Wr_.T + self.br_

    def frame_decision(self, X) -> np.ndarray:
        """The detector's SVM decisions on whole sequences (= mean per-frame score), ``(n, C)``."""
        H = self.histograms(X)
        return H @ (self.W_.T.astype(np.float64) / self.hist_scale_) + self.b_

    def predict(self, X) -> np.ndarray:
        self._check_fitted()
        return self.classes_[np.argmax(self.decision_function(X), axis=1)]

    def map_labels(self, y) -> np.ndarray:
        """Truth labels as the model's classes: a label it does not know becomes its neutral class
        where it has one, else None."""
        known = set(map(str, self.classes_))
        neutral = str(self.classes_[self.neutral_index_]) if self.neutral_index_ >= 0 else None
        return np.array([str(l) if str(l) in known else neutral for l in y], dtype=object)

    def score(self, X, y, sample_weight=None) -> float:
        """Accuracy over the examples whose label the model can name (see :meth:`map_labels`)."""
        self._check_fitted()
        X = list(X) if not (isinstance(X, np.ndarray) and X.ndim == 3) else [X]
        t = self.map_labels(y)
        keep = [i for i, v in enumerate(t) if v is not None]
        if not keep:
            return 0.0
        pred = self.predict([X[i] for i in keep])
        w = None if sample_weight is None else np.asarray(sample_weight)[keep]
        return float(np.average(pred.astype(str) == t[keep].astype(str), weights=w))

    def predict_proba(self, X) -> np.ndarray:
        """Probabilities over ``lr_classes_`` (the classes, plus ``_other`` where negatives exist)."""
        H = self.histograms(X)
        z = H @ (self.V_.T.astype(np.float64) / self.hist_scale_) + self.c_
        z -= z.max(axis=1, keepdims=True)
        e = np.exp(z)
        return e / e.sum(axis=1, keepdims=True)

    def detect(self, poses: np.ndarray, track: int = 0, start_frame: int = 0, fps: float | None = None,
               times: np.ndarray | None = None, origin: float = 0.0) -> list:
        """Offline detections on one track from absolute frame ``start_frame`` (the online state
        machine over batch scores). A model with its own rate (``self.fps``) re-times the track to it
        first when given the poses' rate ``fps`` (or each frame's time in seconds, ``times``; the
        model's clock starts at ``origin``), as the online detector does, and its events are in the
        poses' frame numbers (:mod:`.frame_rate`)."""
        if self.fps is None or (fps is None and times is None):
            return self._detect_frames(poses, track, start_frame)
        from dataclasses import replace

        from gesturelets.recognition.frame_rate import resample_track

        model_poses, adapter = resample_track(np.asarray(poses), start_frame, fps, self.fps, times, origin)
        # the model frames the adapter produced: across a gap it skips some, which the online
        # detector never sees, so they are not scored here either
        produced = np.flatnonzero((model_poses[..., -1] > 0).any(axis=1))
        if not len(produced):
            return []
        found = self._detect_frames(model_poses[produced], track, produced + adapter.first_k)
        return [replace(e, start=a, end=b, emitted=em) for e in found
                for a, b, em in [adapter.source_frames(e.start, e.end, e.emitted)]]

    def _detect_frames(self, poses: np.ndarray, track: int, start_frame) -> list:
        """:meth:`detect` without re-timing; ``start_frame`` the first frame's number, or every
        frame's (an increasing array)."""
        return self.detect_scored(self.frame_scores(poses), track, start_frame)

    def detect_scored(self, scored: tuple, track: int = 0, start_frame=0) -> list:
        """:meth:`detect` (without re-timing) from one track's :meth:`frame_scores`: what runs the
        state machine again without scoring again (e.g. for other thresholds, on a copy)."""
        from gesturelets.recognition.online import DetectionCore, Detection

        s, u, valid = scored
        core = DetectionCore.from_estimator(self, capacity=1)
        slot = np.array([0])
        events = []
        n = len(valid)
        ids = (np.arange(n) + int(start_frame)) if np.ndim(start_frame) == 0 else np.asarray(start_frame)
        ids = ids.astype(np.int64).tolist()
        frames = np.flatnonzero(valid)
        last = ids[-1] if n else int(start_frame)
        for t in frames.tolist():
            # the online detector sees frame t's descriptor when frame t + 2 arrives
            emitted = ids[min(t + 2, n - 1)]
            events += core.step(slot, np.array([ids[t]]), s[t:t + 1], u[t:t + 1], emitted)
        events += core.finish(0, last)
        return [Detection(track=track, label=str(self.classes_[c]), start=a, end=b, emitted=e, score=sc,
                          probability=p) for (_, c, a, b, e, sc, p) in events]


def _assigned_scores(idx: np.ndarray, w: np.ndarray, W: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Per-frame class scores ``(T, C)`` of soft assignments (word indices and weights ``(T, m)``)
    under one-vs-all weights ``W`` ``(C, K)`` and biases ``b``."""
    return np.einsum("tm,tmc->tc", w, W.T[idx]) + b


PROBABILITY_EXAMPLES_PER_CLASS = 600
# at most this many part_histograms rows: the default model's training set (2 000 examples with
# their mirrors) gets 3 a piece; a 10^6-descriptor one would get ~130 000 dense rows and take the
# SVMs past the training-time budget
MAX_PART_ROWS = 12_000
# a stretch of part_histograms is this fraction of its example's length (uniform): see part_histograms
PART_FRACTIONS = (0.1, 0.3)


def part_histograms(assigns, per_example: int, size: int, rng, fractions=None, max_rows: int | None = None):
    """Histograms of random stretches of each example: ``per_example`` stretches of each, of a
    length drawn from ``fractions`` (default :data:`PART_FRACTIONS`) of the example's, anywhere in
    it; at most ``max_rows`` (default :data:`MAX_PART_ROWS`) in all, one stretch each of as many
    examples drawn at random, when there are more. Returns the histograms ``(n, size)`` and the
    example each comes from ``(n,)``.

    Why: the online detector scores a gesture frame by frame while it unfolds, but a histogram of a
    whole example only teaches the SVM which words a whole gesture holds; a word that marks only part
    of it (a bow's way down) gets little weight. Stretches of a fraction of a clip as extra training
    rows of its class lift the frame scores over the gesture's parts."""
    lo, hi = PART_FRACTIONS if fractions is None else fractions
    cap = MAX_PART_ROWS if max_rows is None else int(max_rows)
    if per_example * len(assigns) <= cap:
        draws = np.repeat(np.arange(len(assigns)), per_example)
    else:  # a large training set: its SVM rows (dense K-wide histograms) would outgrow the budget
        draws = np.sort(rng.choice(len(assigns), size=cap, replace=cap > len(assigns)))
    rows, of = [], []
    for k in draws.tolist():
        idx, w, valid = assigns[k]
        n_frames = len(idx)
        n = int(round(rng.uniform(lo, hi) * n_frames))
        if n < 2 or n >= n_frames:
            continue
        a = int(rng.integers(0, n_frames - n + 1))
        if valid[a:a + n].any():
            rows.append(histogram(idx[a:a + n], w[a:a + n], size, valid[a:a + n]))
            of.append(k)
    if not rows:
        return np.zeros((0, size)), np.zeros(0, dtype=np.int64)
    return np.stack(rows), np.array(of, dtype=np.int64)


def _per_class_subset(y: np.ndarray, per_class: int, rng) -> np.ndarray:
    """Indices of at most ``per_class`` random examples of each label (all of a smaller class), sorted."""
    keep = []
    for c in np.unique(y):
        members = np.flatnonzero(y == c)
        keep.append(members if len(members) <= per_class else rng.choice(members, per_class, replace=False))
    return np.sort(np.concatenate(keep))
