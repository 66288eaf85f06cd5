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


# -- a model with its own frame rate: every track re-timed to it, live and offline alike ---------------

@pytest.fixture(scope="module")
def at15(model):
    """The fixture's model told it runs at 15 fps (re-timing happens before the descriptor)."""
    m = BagOfGesturelets(**{**model.get_params(), "fps": 15.0})
    for k, v in vars(model).items():
        if k.endswith("_") and not k.startswith("__"):
            setattr(m, k, v)
    return m


@pytest.fixture(scope="module")
def stream30():
    clips = generate_clips(3, seed=22, labels=LABELS, fps=30.0)
    order = np.random.default_rng(0).permutation(len(clips))
    return np.concatenate([clips[i].tracks[0].keypoints for i in order])


@pytest.mark.parametrize("fps", [30.0, 15.0, 10.0, 5.0])
def test_retimed_online_equals_offline(at15, stream30, fps):
    a = stream30[::int(round(30 / fps))]
    b = a[len(a) // 8:].copy()   # a second person from a later frame, joints dropped, unseen for a while
    rng = np.random.default_rng(1)
    drop = rng.random(b.shape[:2]) < 0.15
    b[drop, :2] = np.nan
    b[drop, 2] = 0
    gap = slice(len(b) // 3, len(b) // 3 + max(1, int(0.7 * fps)))
    b[gap] = np.nan
    b[gap, :, 2] = 0
    st = 7
    offline = at15.detect(a, 0, 0, fps=fps) + at15.detect(b, 5, st, fps=fps)
    det = OnlineDetector(at15, source_fps=fps)
    online = []
    for f in range(len(a)):
        poses = {0: a[f]}
        if st <= f < st + len(b):
            poses[5] = b[f - st]
        online += det.update(f, poses)
    online += det.flush()
    assert offline and sorted(map(_key, online)) == sorted(map(_key, offline))
    for d in online:   # the stream's own frame numbers
        assert 0 <= d.start < d.end <= d.emitted + 1 and d.emitted < len(a)


def test_retimed_detects_alike_at_any_rate(at15, stream30):
    """The same motion seen at 30, 10 and 5 fps: the re-timed model's events are the 15-fps events
    (overlapping in seconds, same label; 30 fps re-timed is 15 fps exactly), while the untouched model
    reads a 30-fps stream's motion as half as fast and a 5-fps one's as three times faster."""
    def spans(est, fps):
        a = stream30[::int(round(30 / fps))]
        return [(d.label, d.start / fps, d.end / fps) for d in est.detect(a, fps=fps)]

    def agree(x, y):  # the share of events of each that the other has too
        hit = lambda e, ys: any(l == e[0] and a < e[2] and e[1] < b for l, a, b in ys)  # noqa: E731
        return min(sum(hit(e, y) for e in x) / max(1, len(x)), sum(hit(e, x) for e in y) / max(1, len(y)))

    plain = BagOfGesturelets(**{**at15.get_params(), "fps": None})
    for k, v in vars(at15).items():
        if k.endswith("_") and not k.startswith("__"):
            setattr(plain, k, v)
    ref = spans(at15, 15.0)
    assert len(ref) >= 5 and [e[:2] for e in spans(at15, 30.0)] == [e[:2] for e in ref]
    assert agree(spans(at15, 10.0), ref) >= 0.85 and agree(spans(at15, 5.0), ref) >= 0.75
    assert agree(spans(plain, 30.0), ref) < 0.8 and agree(spans(plain, 5.0), ref) < 0.6


def test_retimed_timestamps_with_dropped_frames(at15, stream30):
    """A live stream's frame times: jittered, frames dropped by a slow server; offline with the same
    times gives the same events."""
    rng = np.random.default_rng(4)
    times = 1765523000.0 + np.arange(len(stream30)) / 30.0 + rng.uniform(-0.004, 0.004, len(stream30))
    keep = rng.random(len(stream30)) > 0.3
    frames = np.flatnonzero(keep)
    det = OnlineDetector(at15)
    online = [e for i, f in enumerate(frames) for e in det.update(i, {1: stream30[f]}, time=times[f])] + det.flush()
    offline = at15.detect(stream30[frames], track=1, times=times[frames], origin=times[frames[0]])
    assert offline and sorted(map(_key, online)) == sorted(map(_key, offline))
    with pytest.raises(ValueError, match="time"):
        OnlineDetector(at15).update(0, {0: stream30[0]})


def test_live_detector_and_detect_sequence_retime(at15, stream30):
    from gesturelets.recognition.live import LiveDetector, detect_sequence
    from gesturelets.skeletons.sequence_file import SkeletonSequence, Track

    seq = SkeletonSequence("coco17", "image", 30.0, 320, 240, [Track(0, 3, stream30)]).validate()
    offline = at15.detect(stream30, 0, 3, fps=30.0)
    assert offline and sorted(map(_key, detect_sequence(at15, seq))) == sorted(map(_key, offline))
    live = LiveDetector(fps=30.0)
    live.set_model(at15)
    got = [e for f in range(len(stream30)) for e in live.update(3 + f, {0: stream30[f]}, "coco17")]
    got += live.flush()
    assert sorted(map(_key, got)) == sorted(map(_key, offline))


def test_fps_param_saved_and_checked(at15, tmp_path):
    from gesturelets.recognition.model_io import GestureModel, load_model, save_model

    save_model(GestureModel(at15), tmp_path / "m")
    assert load_model(tmp_path / "m").estimator.fps == 15.0
    with pytest.raises(ValueError, match="fps"):
        BagOfGesturelets(fps=0.5)._check_params()
    assert BagOfGesturelets().get_params()["fps"] is None


def test_trained_at_15_same_events_at_any_input_rate():
    """A model trained at 15 fps (train_model re-times the 30-fps clips) run over one recording given
    at 30, 15, 10 and 5 fps: live equals offline at each rate, the 30-fps events are the 15-fps ones
    and at 10 and 5 fps nearly all of them (same gesture, overlapping in seconds)."""
    from gesturelets.recognition.live import detect_sequence
    from gesturelets.recognition.training import train_model
    from gesturelets.skeletons.sequence_file import SkeletonSequence, Track

    model = train_model(generate_clips(12, seed=31, labels=LABELS, fps=30.0),
                        {"codebook_size": 100, "random_state": 0, "fps": 15.0})
    assert model.estimator.fps == 15.0 and model.training["fps"] == [30.0]
    clips = generate_clips(3, seed=32, labels=LABELS, fps=30.0)
    order = np.random.default_rng(3).permutation(len(clips))
    rec = np.concatenate([clips[i].tracks[0].keypoints for i in order])
    spans = {}
    for fps in (30.0, 15.0, 10.0, 5.0):
        kp = rec[::int(round(30 / fps))]
        seq = SkeletonSequence("coco17", "image", fps, 320, 240, [Track(0, 0, kp)]).validate()
        live = detect_sequence(model, seq)
        offline = model.estimator.detect(kp, 0, 0, fps=fps)
        assert sorted(map(_key, live)) == sorted(map(_key, offline))
        spans[fps] = [(d.label, d.start / fps, d.end / fps) for d in offline]
    ref = spans[15.0]
    assert len(ref) >= 5 and [e[:2] for e in spans[30.0]] == [e[:2] for e in ref]
    for fps in (10.0, 5.0):
        hit = [any(l == e[0] and a < e[2] and e[1] < b for l, a, b in spans[fps]) for e in ref]
        assert sum(hit) / len(ref) >= 0.75, (fps, spans[fps], ref)
