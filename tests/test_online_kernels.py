"""The online detector's compiled kernels: nearest words and soft weights as the codebook's own
assignment (ties included), which descriptors take the compiled lane, and the start-up warm-up."""
import logging

import numpy as np
import pytest

from gesturelets.recognition.codebook import Codebook
from gesturelets.recognition.estimator import BagOfGesturelets
from gesturelets.recognition.online import OnlineDetector, _Rings, warm_up
from gesturelets.recognition.online_kernels import soft_terms
from gesturelets.recognition.synthetic import generate_clips, generate_streams


def _codebook(K=300, W=24, seed=0, duplicates=0):
    rng = np.random.default_rng(seed)
    c = rng.normal(size=(K, W)).astype(np.float32)
    if duplicates:  # exact ties: the same word several times
        c[K - duplicates:] = c[:duplicates]
    return Codebook(size=K).set_centres(c, sigma2=float(rng.uniform(0.5, 4.0))), rng


def _terms(cb, table, x, m):
    cm2 = np.ascontiguousarray(-2.0 * cb.centres_t, dtype=np.float32)
    out = np.ones((len(x), table.shape[1] + 1), dtype=np.float32)
    soft_terms(x, cm2, cb.norms, 2.0 * cb.sigma2, table, np.empty((3, cb.size), dtype=np.float32),
               np.empty(m, dtype=np.int64), out)
    return out


@pytest.mark.parametrize("m", [1, 2, 3, 8])
def test_soft_terms_equal_the_codebook_assignment(m):
    cb, rng = _codebook()
    table = rng.normal(size=(cb.size, 7)).astype(np.float32)
    x = rng.normal(size=(200, cb.centres.shape[1])).astype(np.float32)
    idx, w = cb.assign(x, m)
    ref = (w[:, :, None] * table[idx]).sum(axis=1)
    out = _terms(cb, table, x, m)
    np.testing.assert_allclose(out[:, :-1], ref, rtol=1e-4, atol=1e-5)
    assert (out[:, -1] == 1).all()  # the step-count column is left alone


def test_soft_terms_ties_go_to_the_lower_index():
    cb, rng = _codebook(K=40, W=6, duplicates=10)
    table = np.eye(40, dtype=np.float32)  # the terms say which words were taken
    x = cb.centres[:10] + np.float32(1e-3)  # nearest: word i and its copy 30 + i, at equal distance
    for m in (1, 2):
        out = _terms(cb, table, x, m)
        idx, _ = cb.assign(x, m)
        np.testing.assert_array_equal(np.argsort(-out[:, :-1], axis=1, kind="stable")[:, :m], idx)
    out = _terms(cb, table, x, 1)
    assert (np.argmax(out[:, :-1], axis=1) == np.arange(10)).all()


def _fit(**params):
    X, y = [], []
    for s in generate_clips(3, seed=31, labels=["clapping", "neutral"]):
        for seg, kp in s.labelled_segments():
            X.append(kp)
            y.append(seg.label)
    return BagOfGesturelets(codebook_size=30, random_state=0, **params).fit(X, y)


@pytest.mark.parametrize("params, compiled", [({}, True), ({"arm_weight": 0.0}, True),
                                              ({"use_angles": True}, False), ({"normalisation": "paper"}, False)])
def test_the_usual_descriptor_takes_the_compiled_lane(monkeypatch, params, compiled):
    """Every frame of the usual descriptor, close-ups without hips included, goes through the kernels;
    other descriptor forms through the numpy paths."""
    est = _fit(**params)
    calls = {"numpy": 0, "compiled": 0}
    for name in ("push_numpy", "push_compiled"):
        orig = getattr(_Rings, name)

        def counted(self, *a, _orig=orig, _key=name.split("_")[1], **k):
            calls[_key] += 1
            return _orig(self, *a, **k)
        monkeypatch.setattr(_Rings, name, counted)
    det = OnlineDetector(est)
    poses = generate_streams(1, seed=4)[0].tracks[0].keypoints[:40]
    close = poses.copy()
    close[:, 11:, 2] = 0  # hips, knees and ankles out of the frame
    for f, p in enumerate(poses):
        det.update(f, {0: p, 1: close[f]} if f > 20 else {0: p})
    assert det._rings.compiled is compiled
    if compiled:
        assert calls == {"numpy": 0, "compiled": 40}
    else:
        assert calls == {"numpy": 40, "compiled": 0}


def test_warm_up_compiles_the_kernels_and_the_service_runs_it(caplog):
    from gesturelets.app.active_model import ActiveModel
    from gesturelets.app.main import warm_up_detector
    from gesturelets.recognition import online
    from gesturelets.recognition.online_kernels import pose_frame, track_frame

    est = _fit()
    assert warm_up(est) >= 0.0
    assert pose_frame.signatures and track_frame.signatures  # the raw-pose and the projected-pose calls
    holder = ActiveModel()
    assert warm_up_detector(holder) is None  # no active model: nothing to warm up
    holder.set("m", "test", est)
    with caplog.at_level(logging.INFO, logger="gesturelets.app"):
        thread = warm_up_detector(holder)
        thread.join(60)
    assert not thread.is_alive() and not online.warming_up()
    assert "online detector ready" in caplog.text


def test_warm_up_runs_a_model_with_its_own_frame_rate():
    # a re-timing model needs the frames' times or a frame rate; the warm-up gave neither, failed at every
    # start with the research model active, and left the kernels to the first stream's pose worker
    est = _fit()
    est.set_params(fps=15.0)
    assert warm_up(est) >= 0.0

def test_warming_up_is_true_from_the_call_until_the_warm_up_ends(monkeypatch):
    import threading

    from gesturelets.recognition import online

    release = threading.Event()
    monkeypatch.setattr(online, "warm_up", lambda model: release.wait(30) and 0.5)
    done = []
    thread = online.warm_up_in_background("model", lambda t, err: done.append((t, err)))
    assert online.warming_up()  # already at return, before the thread has done anything
    release.set()
    thread.join(30)
    assert not online.warming_up() and done == [(0.5, None)]


def test_a_failed_warm_up_is_reported_and_clears_the_flag():
    from gesturelets.recognition import online

    got = []
    thread = online.warm_up_in_background(object(), lambda t, err: got.append(err))  # not a model
    thread.join(60)
    assert not online.warming_up()
    assert len(got) == 1 and got[0] is not None
