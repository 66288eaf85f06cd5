"""Online detector: equals the offline (batch) detections, multi-track, bad input."""
import numpy as np
import pytest

from gesturelets.recognition.estimator import BagOfGesturelets
from gesturelets.recognition.online import Detection, OnlineDetector
from gesturelets.recognition.synthetic import generate_clips

LABELS = ["clapping", "jumping", "waving", "neutral"]


@pytest.fixture(scope="module")
def model():
    X, y = [], []
    for s in generate_clips(6, seed=21, labels=LABELS):
        for seg, kp in s.labelled_segments():
            X.append(kp)
            y.append(seg.label)
    return BagOfGesturelets(codebook_size=50, random_state=0).fit(X, y)


@pytest.fixture(scope="module")
def stream():
    clips = generate_clips(3, seed=22, labels=LABELS)
    order = np.random.default_rng(0).permutation(len(clips))
    return np.concatenate([clips[i].tracks[0].keypoints for i in order])


def _key(d):
    return (d.track, d.label, d.start, d.end, d.emitted)


@pytest.mark.parametrize("variant,widen", [("neutral", False), ("vanilla", False), ("generated", False),
                                           ("neutral", True), ("generated", True)])
def test_online_equals_offline(model, stream, variant, widen):
    m = model
    if variant != "neutral" or widen:  # same codebook/weights, different state machine
        m = BagOfGesturelets(**{**model.get_params(), "variant": variant})
        for k, v in vars(model).items():
            if k.endswith("_") and not k.startswith("__"):
                setattr(m, k, v)
        if variant != "neutral":
            m.negative_wait_ = 0 if variant == "vanilla" else 5
            m.neutral_index_ = -1
        if widen:  # events widened well past the frames that fired them: held until seen
            m.extend_ = np.tile([0.5, 0.8], (len(m.classes_), 1))
    # two tracks: the stream, and a shifted copy starting later, with dropped joints
    b = stream[40:].copy()
    rng = np.random.default_rng(1)
    drop = rng.random(b.shape[:2]) < 0.15
    b[drop, :2] = np.nan
    b[drop, 2] = 0
    offline = m.detect(stream, track=0, start_frame=0) + m.detect(b, track=5, start_frame=30)
    det = OnlineDetector(m)
    online = []
    for f in range(len(stream)):
        poses = {0: stream[f]}
        if 30 <= f < 30 + len(b):
            poses[5] = b[f - 30]
        online += det.update(f, poses)
    online += det.flush()
    assert len(offline) > 0
    assert sorted(map(_key, online)) == sorted(map(_key, offline))
    if widen:
        plain = {(d.track, d.label, d.start, d.end) for d in model.detect(stream)}
        assert plain and any(d.start < a for d in online for (t, l, a, b) in plain if t == d.track == 0
                             and l == d.label and a < d.end and d.start < b)
    by = {_key(d): d for d in offline}
    for d in online:
        assert d.score == pytest.approx(by[_key(d)].score, rel=1e-6)
        assert d.probability == pytest.approx(by[_key(d)].probability, rel=1e-6, abs=1e-9)
        assert d.end <= d.emitted + 1 and d.start < d.end and 0 <= d.probability <= 1
        assert d.label in m.classes_
        if m.neutral_index_ >= 0:
            assert d.label != "neutral"  # the neutral class resets, it is not reported


def test_detection_dict_and_filters(model, stream):
    det = OnlineDetector(model, labels=["waving"], min_probability=0.0)
    out = [e for f in range(len(stream)) for e in det.update(f, {3: stream[f]})] + det.flush()
    assert all(e.label == "waving" for e in out)
    d = Detection(track=1, label="waving", start=3, end=9, emitted=11, score=2.5, probability=0.8)
    assert d.to_dict() == {"track": 1, "label": "waving", "start": 3, "end": 9, "emitted": 11, "score": 2.5,
                           "probability": 0.8}
    strict = OnlineDetector(model, min_probability=1.01)
    assert not [e for f in range(len(stream)) for e in strict.update(f, {0: stream[f]})] + strict.flush()


def test_many_tracks_missing_and_dropped(model, stream):
    det = OnlineDetector(model, max_idle_frames=5)
    nan = np.full((17, 3), np.nan, np.float32)
    nan[:, 2] = 0
    for f in range(60):
        poses = {t: stream[(f + 7 * t) % len(stream)] for t in range(12)}  # grows past the 8 initial slots
        poses[99] = nan  # a track that never shows a body
        if f > 30:
            poses.pop(4)  # disappears: dropped after 5 idle frames
        det.update(f, poses)
    assert 4 not in det.tracks and 99 in det.tracks and len(det.tracks) == 12
    det.drop_track(99)
    det.drop_track(12345)  # unknown: no error
    det.reset()
    assert det.tracks == []


def test_bad_input(model):
    with pytest.raises(ValueError, match="no label"):
        OnlineDetector(model, labels=["dancing"])
    det = OnlineDetector(model)
    with pytest.raises(ValueError, match="shape"):
        det.update(0, {0: np.zeros((12, 3))})
    from sklearn.exceptions import NotFittedError
    with pytest.raises(NotFittedError):
        OnlineDetector(BagOfGesturelets())
