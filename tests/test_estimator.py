"""BagOfGesturelets: fit/predict/score, sklearn compatibility, bad input, held events, the cross-fit,
tuning repeats, part histograms, posture words (the tuning's own functions: test_tuning)."""
import numpy as np
import pytest
from sklearn.base import clone
from sklearn.model_selection import GridSearchCV
from sklearn.pipeline import Pipeline

from gesturelets.recognition.estimator import BagOfGesturelets
from gesturelets.recognition.synthetic import generate_clips

LABELS = ["clapping", "jumping", "waving", "neutral"]


def _examples(seqs):
    X, y = [], []
    for s in seqs:
        for seg, kp in s.labelled_segments():
            X.append(kp)
            y.append(seg.label)
    return X, y


@pytest.fixture(scope="module")
def data():
    return _examples(generate_clips(8, seed=11, labels=LABELS)), _examples(generate_clips(4, seed=12, labels=LABELS))


@pytest.fixture(scope="module")
def fitted(data):
    (X, y), _ = data
    return BagOfGesturelets(codebook_size=60, random_state=0).fit(X, y)


def test_fit_predict_score(fitted, data):
    (X, y), (Xt, yt) = data
    assert list(fitted.classes_) == ["clapping", "jumping", "waving", "neutral"]
    assert fitted.W_.shape == (4, fitted.codebook_.size + fitted.posture_codebook_.size) == (4, fitted.n_words_)
    pred = fitted.predict(Xt)
    assert set(pred) <= set(fitted.classes_)
    assert fitted.decision_function(Xt).shape == (len(Xt), 4)
    assert fitted.score(X, y) > 0.8          # training data
    assert fitted.score(Xt, yt) > 0.5        # held out, 4 classes (chance 0.25)
    p = fitted.predict_proba(Xt)
    np.testing.assert_allclose(p.sum(1), 1.0)
    assert np.isfinite(fitted.thresholds_).all() and (fitted.thresholds_ > 0).all()


def test_frame_scores_mean_is_decision(fitted, data):
    (_, _), (Xt, _) = data
    s, _, valid = fitted.frame_scores(Xt[0])
    np.testing.assert_allclose(s[valid].mean(0), fitted.frame_decision([Xt[0]])[0], rtol=1e-4, atol=1e-4)
    lin = BagOfGesturelets(**{**fitted.get_params(), "recognition_head": "linear"}).fit(*data[0])
    np.testing.assert_allclose(lin.decision_function([Xt[0]]), lin.frame_decision([Xt[0]]), rtol=1e-6)


def test_sklearn_compatibility(data):
    (X, y), _ = data
    est = BagOfGesturelets(codebook_size=40, alpha=2.0)
    params = est.get_params()
    assert params["alpha"] == 2.0 and params["codebook_size"] == 40 and params["variant"] == "neutral"
    assert clone(est).get_params() == params
    assert not hasattr(est, "W_")
    gs = GridSearchCV(est, {"alpha": [1.0, 3.0]}, cv=2, n_jobs=1)
    gs.fit(X, y)
    assert gs.best_params_["alpha"] in (1.0, 3.0)
    pipe = Pipeline([("bog", BagOfGesturelets(codebook_size=40))]).fit(X, y)
    assert len(pipe.predict(X[:3])) == 3


@pytest.mark.parametrize("variant", ["vanilla", "generated"])
def test_variants(data, variant):
    (X, y), (Xt, yt) = data
    m = BagOfGesturelets(variant=variant, codebook_size=40).fit(X, y)
    assert "neutral" not in m.classes_ and m.neutral_index_ == -1
    assert m.negative_wait_ == (0 if variant == "vanilla" else 6)
    assert list(m.lr_classes_)[-1] == "_other"  # neutral examples are negatives
    gest = [i for i, l in enumerate(yt) if l != "neutral"]
    assert m.score([Xt[i] for i in gest], [yt[i] for i in gest]) > 0.5


def test_bad_input(data):
    (X, y), _ = data
    with pytest.raises(ValueError, match="empty training set"):
        BagOfGesturelets().fit([], [])
    with pytest.raises(ValueError, match="no training examples: drinking"):
        BagOfGesturelets(labels=["waving", "drinking"], codebook_size=20).fit(X, y)
    with pytest.raises(ValueError, match="variant"):
        BagOfGesturelets(variant="fancy").fit(X, y)
    with pytest.raises(ValueError, match="joint set"):
        BagOfGesturelets(joint_set="kinect99").fit(X, y)
    with pytest.raises(ValueError, match="shape"):
        BagOfGesturelets().fit([np.zeros((10, 12, 3))], ["waving"])
    nan = np.full((20, 17, 3), np.nan, np.float32)
    nan[..., 2] = 0
    with pytest.raises(ValueError, match="missing"):
        BagOfGesturelets().fit([nan, nan], ["waving", "clapping"])
    with pytest.raises(ValueError, match="examples but"):
        BagOfGesturelets().fit(X[:3], y[:2])
    from sklearn.exceptions import NotFittedError
    with pytest.raises(NotFittedError):
        BagOfGesturelets().predict(X[:1])


def test_widen_and_held_events():
    from gesturelets.recognition.online import DetectionCore, widen

    assert widen(10, 20, 0.5, 0.25) == (5, 23) and widen(10, 20, 0.0, 0.0) == (10, 20)
    core = DetectionCore([2.0], np.zeros(1), np.zeros(1, dtype=np.int64), 2, False, extend=[[0.5, 1.0]])
    scores = [-1.0] * 10 + [1.0] * 4 + [-1.0] * 20
    out = []
    for t, v in enumerate(scores):
        for e in core.step(np.array([0]), np.array([t]), np.array([[v]]), np.zeros((1, 1)), t + 2):
            out.append((t, e))
    # the run 10..13 fired at frame 15 (two negative scores); widened to 8..18, held until frame 17
    assert [(t, e[2], e[3], e[4]) for t, e in out] == [(17, 8, 18, 19)]
    with pytest.raises(ValueError, match="extend"):
        DetectionCore([2.0], np.zeros(1), np.zeros(1, dtype=np.int64), 2, False, extend=[[-1.0, 0.0]])


def test_held_event_cut_at_track_end():
    from gesturelets.recognition.online import DetectionCore

    core = DetectionCore([2.0], np.zeros(1), np.zeros(1, dtype=np.int64), 2, False, extend=[[0.0, 3.0]])
    events = []
    for t, v in enumerate([1.0] * 4 + [-1.0] * 3):
        events += core.step(np.array([0]), np.array([t]), np.array([[v]]), np.zeros((1, 1)), t)
    assert events == []  # fired at frame 5, widened to frame 16: held
    events += core.finish(0, 6)
    assert [(e[2], e[3], e[4]) for e in events] == [(0, 7, 6)]


def test_events_tuning_keeps_svm_bias(data):
    (X, y), _ = data
    a = BagOfGesturelets(codebook_size=40, detector_tuning="events").fit(X, y)
    assert np.all(a.frame_shift_ == 0)
    with pytest.raises(ValueError, match="detector_tuning"):
        BagOfGesturelets(detector_tuning="magic").fit(X, y)


def test_class_without_held_out_detections_gets_a_finite_threshold(data, monkeypatch, tmp_path):
    # few examples: the 2-fold cross-fit may never score a class positive on its own frames, and
    # learn_thresholds then has no candidate; the model must still be finite, saveable, and say so
    import gesturelets.recognition.estimator as E
    from gesturelets.recognition.model_io import GestureModel, load_model, save_model

    real = E.learn_thresholds

    def without_waving(streams, n_classes, weight_factor, **kw):
        out = real(streams, n_classes, weight_factor, **kw)
        out[2] = np.inf  # "waving"
        return out
    monkeypatch.setattr(E, "learn_thresholds", without_waving)
    (X, y), _ = data
    est = BagOfGesturelets(codebook_size=40, random_state=0).fit(X, y)
    assert np.isfinite(est.thresholds_).all() and est.training_summary_["untuned_classes"] == ["waving"]
    save_model(GestureModel(estimator=est, name="m"), tmp_path / "m")
    assert load_model(tmp_path / "m").estimator.thresholds_[2] == pytest.approx(est.thresholds_[2])


def test_cross_fit_folds(data):
    (X, y), (Xt, yt) = data
    est = BagOfGesturelets(codebook_size=40, random_state=0, cross_fit_folds=3).fit(X, y)
    assert np.isfinite(est.thresholds_).all() and est.score(Xt, yt) > 0.5
    with pytest.raises(ValueError, match="cross_fit_folds"):
        BagOfGesturelets(cross_fit_folds=1).fit(X, y)


def test_tuning_repeats_average_the_tuned_detector(data, monkeypatch):
    """The detector is tuned on ``tuning_repeats`` draws of the training streams and keeps the mean
    of their thresholds, frame shifts and widenings; one draw is the plain tuning."""
    from gesturelets.recognition import estimator as est_mod

    (X, y), (Xt, yt) = data
    tuned = []

    def recording(*a, **k):
        out = orig(*a, **k)
        tuned.append(out)
        return out
    orig = est_mod.tune_detector
    monkeypatch.setattr(est_mod, "tune_detector", recording)
    svm_only = BagOfGesturelets(codebook_size=40, random_state=0, detector_tuning="events").fit(X, y)
    assert not tuned
    est = BagOfGesturelets(codebook_size=40, random_state=0, tuning_repeats=3).fit(X, y)
    assert len(tuned) == 3
    shifts, thresholds, extends = (np.array([t[i] for t in tuned]) for i in range(3))
    assert not np.allclose(thresholds[0], thresholds[1])  # different draws
    np.testing.assert_allclose(est.thresholds_, thresholds.mean(axis=0))
    np.testing.assert_allclose(est.frame_shift_, shifts.mean(axis=0))
    np.testing.assert_allclose(est.extend_, extends.mean(axis=0))
    np.testing.assert_allclose(est.b_, svm_only.b_ + shifts.mean(axis=0), rtol=1e-6)  # the same SVMs
    assert est.get_params()["tuning_repeats"] == 3 and est.score(Xt, yt) > 0.5
    with pytest.raises(ValueError, match="tuning_repeats"):
        BagOfGesturelets(tuning_repeats=0).fit(X, y)


def test_part_histograms_are_stretches_of_their_example():
    from gesturelets.recognition.codebook import histogram
    from gesturelets.recognition.estimator import part_histograms

    rng = np.random.default_rng(0)
    K = 12
    assigns = []
    for n in (30, 8, 1, 50):
        idx = rng.integers(0, K, size=(n, 2))
        valid = rng.random(n) > 0.2
        assigns.append((idx, rng.random((n, 2)) * valid[:, None], valid))
    H, of = part_histograms(assigns, 4, K, np.random.default_rng(1), fractions=(0.25, 0.5))
    assert H.shape == (len(of), K) and 2 not in of  # a one-frame example has no stretch
    assert np.bincount(of, minlength=4).max() <= 4
    for h, k in zip(H, of):
        idx, w, valid = assigns[k]
        n = len(idx)
        # some stretch of the allowed lengths gives exactly this histogram
        found = any(np.allclose(h, histogram(idx[a:a + m], w[a:a + m], K, valid[a:a + m]))
                    for m in range(2, n) if 0.25 * n - 0.5 <= m <= 0.5 * n + 0.5 for a in range(n - m + 1))
        assert found
    capped, of = part_histograms(assigns, 4, K, np.random.default_rng(1), max_rows=3)
    assert len(capped) <= 3 and np.bincount(of).max() == 1  # one stretch each of examples drawn at random
    empty, none = part_histograms(assigns[2:3], 3, K, rng)
    assert empty.shape == (0, K) and none.shape == (0,)


def test_part_histograms_train_the_detector_not_the_recognition_head(data, monkeypatch):
    """The detector's SVMs see each example's whole histogram and its stretches; the trimmed-clip
    head sees whole histograms only; each cross-fit fold trains on the stretches of its own
    training examples only (the two folds' rows add up to all rows: nothing held out leaks in)."""
    (X, y), (Xt, yt) = data
    calls = []
    orig = BagOfGesturelets._fit_svms

    def recording(self, Hs, ya, n_classes, scale=None):
        calls.append(len(Hs))
        return orig(self, Hs, ya, n_classes, scale)
    monkeypatch.setattr(BagOfGesturelets, "_fit_svms", recording)
    BagOfGesturelets(codebook_size=40, random_state=0, part_histograms=0).fit(X, y)
    detector, head, fold_a, fold_b = calls
    assert detector == head and fold_a + fold_b == detector
    calls.clear()
    est = BagOfGesturelets(codebook_size=40, random_state=0, part_histograms=2).fit(X, y)
    detector, head, fold_a, fold_b = calls
    assert head == 2 * len(X)  # whole histograms: each example and its mirror
    assert head < detector <= 3 * head and fold_a + fold_b == detector
    assert est.get_params()["part_histograms"] == 2 and est.score(Xt, yt) > 0.5
    assert est.training_summary_["part_histograms"] == detector - head
    with pytest.raises(ValueError, match="part_histograms"):
        BagOfGesturelets(part_histograms=-1).fit(X, y)


def test_posture_words_are_bins_after_the_main_words(data):
    """With posture words each frame votes for its m nearest main words and its m nearest posture
    words (weights 1 - posture_weight and posture_weight); without them the histograms are the main
    codebook's alone."""
    from gesturelets.recognition.descriptor import posture

    (X, y), (Xt, yt) = data
    est = BagOfGesturelets(codebook_size=40, random_state=0, posture_words=16, posture_weight=0.25).fit(X, y)
    assert est.posture_codebook_.size == 16 and est.n_words_ == 56 and est.W_.shape[1] == 56
    assert est.training_summary_["posture_words"] == 16 and est.training_summary_["codebook_size"] == 40
    raw, valid = est._raw(np.asarray(Xt[0], dtype=np.float32))
    d = est.weigh_descriptors(raw[valid])
    idx, w = est._soft_assign(d)
    assert idx.shape == (len(d), 4) and (idx[:, :2] < 40).all() and (idx[:, 2:] >= 40).all()
    np.testing.assert_allclose(w[:, :2].sum(1), 0.75, rtol=1e-6)
    np.testing.assert_allclose(w[:, 2:].sum(1), 0.25, rtol=1e-6)
    np.testing.assert_array_equal(idx[:, 2], est.posture_codebook_.nearest(posture(d, 2), 1)[0][:, 0] + 40)
    assert est.get_params()["posture_words"] == 16 and est.score(Xt, yt) > 0.5
    off = BagOfGesturelets(codebook_size=40, random_state=0, posture_words=0).fit(X, y)
    assert off.posture_codebook_ is None and off.n_words_ == 40 and off.histograms(Xt).shape == (len(Xt), 40)
    for bad in ({"posture_words": -1}, {"posture_words": 2.5}, {"posture_weight": 1.0}, {"posture_weight": -0.1}):
        with pytest.raises(ValueError, match=next(iter(bad))):
            BagOfGesturelets(**bad).fit(X, y)
