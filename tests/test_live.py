"""Live detection over tracked poses of any joint set (recognition.live): joint mappings, the
warning for a stream that cannot feed the model, tracks that end or time out, model switches, and
a recording run track by track."""
import numpy as np
import pytest

from gesturelets.recognition.live import (LiveDetector, detect_sequence, estimator_of, model_joint_set,
                                          model_labels, recording_reader, stream_mapping)
from gesturelets.recognition.model_io import load_shipped_model
from gesturelets.recognition.online import OnlineDetector
from gesturelets.recognition.synthetic import generate_streams
from gesturelets.skeletons.joints import get_joint_set, to_canonical
from gesturelets.skeletons.sequence_file import SkeletonSequence, Track


@pytest.fixture(scope="module")
def model():
    # these tests are written around a coco17 model without its own frame rate: the synthetic one
    return load_shipped_model("synthetic")


@pytest.fixture(scope="module")
def stream():
    seq = generate_streams(1, seed=3, gestures_per_stream=(4, 4), distractors=0.0)[0]
    return seq, np.asarray(seq.tracks[0].keypoints, dtype=np.float32)


def _key(d):
    return (d.track, d.label, d.start, d.end, d.emitted, d.score, d.probability)


def _as_openpose18(kp: np.ndarray) -> np.ndarray:
    """COCO-17 poses in OpenPose's order, with a neck of its own (between the shoulders, a bit higher)."""
    coco, op = get_joint_set("coco17"), get_joint_set("openpose18")
    out = np.zeros(kp.shape[:-2] + (op.size, kp.shape[-1]), dtype=np.float32)
    for j, name in enumerate(op.joints):
        if name == "neck":
            out[..., j, :] = kp[..., [coco.index("l_shoulder"), coco.index("r_shoulder")], :].mean(axis=-2)
            out[..., j, 1] -= 7.0
        else:
            out[..., j, :] = kp[..., coco.index(name), :]
    return out


def test_the_estimator_of_a_model_and_what_it_reads(model):
    est = estimator_of(model)
    assert est is model.estimator and estimator_of(est) is est
    assert model_labels(model) == model_labels(est) == [str(c) for c in est.classes_]
    assert model_joint_set(model) == "coco17"
    same, canonical = recording_reader(model, ["coco17"])
    assert same is est and not canonical
    other, canonical = recording_reader(model, ["coco17", "msr20"])  # one other source: all through canonical
    assert canonical and other.joint_set == "canonical" and other.W_ is est.W_


def test_stream_mappings():
    assert stream_mapping("coco17", "coco17").order is None and not stream_mapping("coco17", "coco17").canonical
    by_name = stream_mapping("openpose18", "coco17")
    assert by_name.order is not None and list(by_name.order[:7]) == [0, 15, 14, 17, 16, 5, 2]
    pose = np.arange(18 * 3, dtype=np.float32).reshape(18, 3)
    assert np.array_equal(by_name(pose), pose[by_name.order])
    assert stream_mapping("coco17", "openpose18") is None  # coco17 has no neck
    assert stream_mapping("msr20", "coco17") is None
    through = stream_mapping("msr20", "canonical")
    assert through.canonical
    kp = np.random.default_rng(0).uniform(0, 100, (20, 3)).astype(np.float32)
    assert np.array_equal(through(kp), to_canonical(kp[None], "msr20")[0], equal_nan=True)


def test_an_openpose_stream_gives_the_coco_model_its_own_joints(model, stream):
    _, kp = stream
    coco, op = LiveDetector(), LiveDetector()
    coco.set_model(model)
    op.set_model(model)
    op_kp = _as_openpose18(kp)
    got_coco, got_op = [], []
    for f in range(len(kp)):
        got_coco += coco.update(f, {0: kp[f]}, "coco17")
        got_op += op.update(f, {0: op_kp[f]}, "openpose18")
    got_coco += coco.flush()
    got_op += op.flush()
    assert got_coco, "no gesture in a stream of four synthetic gestures"
    assert [_key(d) for d in got_op] == [_key(d) for d in got_coco]


def test_a_stream_that_cannot_feed_the_model_is_told_once(model, stream):
    _, kp = stream
    said = []
    live = LiveDetector(warn=said.append)
    live.set_model(model)
    msr = np.zeros((20, 3), dtype=np.float32)  # MSR Action3D's 20 joints: no nose, eyes or ears
    assert live.update(0, {}, "msr20") == [] and said == []  # nobody in view: nothing to say yet
    for f in range(1, 30):
        assert live.update(f, {0: msr, 1: msr}, "msr20") == []
    assert said == ["the gesture model expects coco17 joints, the stream gives msr20: no gestures detected"]
    events = []
    for f in range(30, 30 + len(kp)):  # the same detector still takes the model's own joints
        events += live.update(f, {7: kp[f - 30]}, "coco17")
    assert events and len(said) == 1


def _armed_cut(model, kp):
    """A frame after which dropping the track emits a gesture (the detector had armed or held it)."""
    est = estimator_of(model)
    for cut in range(20, len(kp), 5):
        det = OnlineDetector(est)
        for f in range(cut + 1):
            det.update(f, {0: kp[f]})
        last = det.drop_track(0)
        if last:
            return cut, last
    pytest.fail("no frame of the stream has an armed gesture")


def test_a_track_that_ends_or_times_out_emits_its_armed_gesture(model, stream):
    _, kp = stream
    cut, expected = _armed_cut(model, kp)

    def run(ended_at_next: bool, timeout: int = 90):
        live = LiveDetector(track_timeout=timeout)
        live.set_model(model)
        out = []
        for f in range(cut + 1):
            out += live.update(f, {0: kp[f]}, "coco17")
        before = list(out)
        f = cut + 1
        if ended_at_next:
            out += live.update(f, {}, "coco17", ended=[0])
            return before, out, f
        while len(out) == len(before) and f < cut + 200:
            out += live.update(f, {}, "coco17")
            f += 1
        return before, out, f - 1
    before, ended, at = run(True)
    assert at == cut + 1 and [_key(d) for d in ended[len(before):]] == [_key(d) for d in expected]
    before, timed_out, at = run(False, timeout=10)
    assert at == cut + 11, "dropped before (or long after) its timeout"
    assert [_key(d) for d in timed_out[len(before):]] == [_key(d) for d in expected]


def test_a_model_switch_carries_the_old_models_last_events(model, stream):
    _, kp = stream
    cut, expected = _armed_cut(model, kp)
    live = LiveDetector()
    live.set_model(model)
    for f in range(cut + 1):
        live.update(f, {0: kp[f]}, "coco17")
    live.set_model(model, labels=[])  # detect nothing from now on: the old model's events still come
    assert live.detector is None
    got = live.update(cut + 1, {0: kp[cut + 1]}, "coco17")
    assert [_key(d) for d in got] == [_key(d) for d in expected]
    assert live.update(cut + 2, {0: kp[cut + 2]}, "coco17") == []
    with pytest.raises(ValueError, match="dancing"):
        live.set_model(model, labels=["dancing"])


def test_a_recording_runs_track_by_track_and_through_canonical_joints_for_another_source(model, stream):
    seq, kp = stream
    # two people: the stream, and a second one from frame 40 to 40 + 150 (it ends mid-recording)
    tracks = [Track(id=0, start=0, keypoints=kp), Track(id=3, start=40, keypoints=kp[100:250])]
    rec = SkeletonSequence(joint_set="coco17", space="image", fps=seq.fps, width=seq.width, height=seq.height,
                           tracks=tracks)
    est = estimator_of(model)
    det = OnlineDetector(est)
    expected = []
    for f in range(len(kp)):
        expected += det.update(f, {t.id: t.keypoints[f - t.start] for t in tracks
                                   if t.start <= f < t.start + len(t.keypoints)})
        if f == 40 + 150 - 1:
            expected += det.drop_track(3)
    expected += det.flush()
    got = detect_sequence(model, rec)
    assert got and [_key(d) for d in got] == [_key(d) for d in expected]
    assert {d.track for d in got} == {0, 3}
    # the same people from OpenPose: model and poses both through the canonical joints
    op = SkeletonSequence(joint_set="openpose18", space="image", fps=seq.fps, width=seq.width, height=seq.height,
                          tracks=[Track(id=t.id, start=t.start, keypoints=_as_openpose18(t.keypoints)) for t in tracks])
    det = OnlineDetector(est.with_joint_set("canonical"))
    expected = []
    for f in range(len(kp)):
        expected += det.update(f, {t.id: to_canonical(t.keypoints, "openpose18")[f - t.start] for t in op.tracks
                                   if t.start <= f < t.start + len(t.keypoints)})
        if f == 40 + 150 - 1:
            expected += det.drop_track(3)
    expected += det.flush()
    assert [_key(d) for d in detect_sequence(model, op)] == [_key(d) for d in expected]
    assert [d.label for d in detect_sequence(model, rec, labels=[got[0].label])] == \
        [d.label for d in got if d.label == got[0].label]


def _run_live(model, kp, fps=15.0, **settings):
    live = LiveDetector(fps=fps)
    live.set_model(model, **settings)
    out = []
    for f in range(len(kp)):
        out += live.update(f, {0: kp[f]}, "coco17")
    return out + live.flush()


def test_refractory_time_sends_no_second_event_of_a_gesture_for_a_person_within_it(model, stream):
    seq, kp = stream
    twice = np.concatenate([kp, kp])  # the same four gestures again at once: each one repeats
    every = _run_live(model, twice)
    assert len({d.label for d in every}) >= 2 and len(every) >= 4
    wait = len(kp) / 15.0 * 0.75   # shorter than a pass, longer than most gaps between repeats
    expected, last = [], {}
    for d in every:  # the rule, applied to the events the detector gives without it
        key = (d.track, d.label)
        if key in last and d.emitted / 15.0 - last[key] < wait:
            continue
        last[key] = d.emitted / 15.0
        expected.append(d)
    assert len(expected) < len(every)
    assert [_key(d) for d in _run_live(model, twice, refractory_s=wait)] == [_key(d) for d in expected]
    # off by default; per person: another track's same gesture is not held back
    assert [_key(d) for d in _run_live(model, twice, refractory_s=0.0)] == [_key(d) for d in every]
    live = LiveDetector(fps=15.0)
    live.set_model(model, refractory_s=1e6)
    out = []
    for f in range(len(kp)):
        out += live.update(f, {0: kp[f], 1: kp[f]}, "coco17")
    out += live.flush()
    for track in (0, 1):
        labels = [d.label for d in out if d.track == track]
        assert len(labels) == len(set(labels)) and labels


def test_refractory_time_follows_the_frames_clock_and_restarts_when_it_goes_back(model, stream):
    _, kp = stream
    twice = np.concatenate([kp, kp])
    live = LiveDetector(fps=15.0)
    live.set_model(model, refractory_s=1e6)
    out = []
    for f in range(len(twice)):  # a file that loops: its time starts again at 0
        out += live.update(f, {0: twice[f]}, "coco17", time=(f % len(kp)) / 15.0)
    out += live.flush()
    first = [d.label for d in out if d.emitted < len(kp)]
    assert [d.label for d in out if d.emitted >= len(kp)] and len(first) == len(set(first))


def test_per_gesture_minimum_probability(model, stream):
    _, kp = stream
    every = _run_live(model, kp)
    label = every[0].label
    strict = _run_live(model, kp, min_probabilities={label: 1.01})
    assert [_key(d) for d in strict] == [_key(d) for d in every if d.label != label]
    # a gesture's own minimum below the stream's lets it through while the others are held to it
    loose = _run_live(model, kp, min_probability=1.01, min_probabilities={label: 0.0})
    assert [_key(d) for d in loose] == [_key(d) for d in every if d.label == label]
