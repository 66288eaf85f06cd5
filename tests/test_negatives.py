"""Negatives from continuous recordings: the time outside every target segment (other actions,
idling, transitions, a second body) as neutral examples; the thresholds' false-alarm budget on real
negative time; hard-negative mining."""
import numpy as np
import pytest

from gesturelets.recognition.datasets import (NEGATIVE_LABEL, labelled_examples, negative_chunks, negative_runs,
                                              target_labels)
from gesturelets.recognition.synthetic import generate_clips
from gesturelets.recognition.training import train_model
from gesturelets.recognition.tuning import false_events_per_minute
from gesturelets.skeletons.sequence_file import Segment, SkeletonSequence, Track

LABELS = ["clapping", "waving", "neutral"]
DISTRACTORS = ["other:walking", "other:pointing", "other:scratching_head", "other:using_phone"]


def _recording(fully=True):
    kp = np.ones((300, 17, 3), np.float32)
    kp[..., 0] = np.arange(300)[:, None]
    second = kp[:200].copy()
    second[150:] = np.nan      # the second body leaves for good at frame 160 + 150
    second[150:, :, 2] = 0
    return SkeletonSequence("coco17", "image", 30.0, 320, 240, [Track(0, 0, kp), Track(1, 160, second)],
                            [Segment(0, "waving", 30, 90), Segment(0, "kicking", 120, 180),
                             Segment(0, "clapping", 200, 290)],
                            meta={"fully_labelled": fully, "subject": 3}).validate()


def test_negative_runs_and_chunks():
    seq = _recording()
    runs = negative_runs(seq, ["waving", "clapping"])
    # track 0: [0, 30 - 8), (90 + 8, 200 - 8) with the kicking inside, (290 + 8, 300) is too short;
    # track 1 (no target): its seen frames [160, 310)
    assert [(t, a, len(kp)) for t, a, kp in runs] == [(0, 0, 22), (0, 98, 94), (1, 160, 150)]
    assert np.array_equal(runs[1][2][:, 0, 0], np.arange(98, 192))
    # the kicking is a target when asked: it is no negative then (the 14 frames before it are under 0.5 s)
    assert [(a, len(kp)) for t, a, kp in negative_runs(seq, ["waving", "clapping", "kicking"]) if t == 0] == \
        [(0, 22)]
    assert [(a, len(kp)) for t, a, kp in negative_runs(seq, ["waving", "clapping", "kicking"], min_s=0.1)
            if t == 0] == [(0, 22), (98, 14), (188, 4)]
    X, groups = negative_chunks([seq], ["waving", "clapping"], seconds=1.0)
    # 22 -> one piece; 94 -> 30, 30, 34 (the last 4 frames join the one before); 150 -> 5 x 30
    assert [len(x) for x in X] == [22, 30, 30, 34, 30, 30, 30, 30, 30] and set(groups) == {3}
    Xc, _ = negative_chunks([seq], ["waving", "clapping"], joint_set="canonical")
    assert Xc[0].shape[1] != 17
    assert target_labels([seq]) == ["clapping", "kicking", "waving"]


def test_labelled_examples_negatives_only_from_fully_labelled():
    full, part = _recording(True), _recording(False)
    X, y, g = labelled_examples([full, part], negatives=True, targets=["waving", "clapping"])
    assert list(y).count(NEGATIVE_LABEL) == len(negative_chunks([full], ["waving", "clapping"])[0]) > 0
    assert list(y[:6]) == ["waving", "kicking", "clapping"] * 2
    X0, y0, _ = labelled_examples([full, part])
    assert len(X0) == 6 and NEGATIVE_LABEL not in list(y0)
    # labels= restricts the segments; the targets follow it
    _, y1, _ = labelled_examples([full], labels=["waving"], negatives=True)
    assert list(y1).count("waving") == 1 and list(y1).count(NEGATIVE_LABEL) == \
        len(negative_chunks([full], ["waving"])[0])


@pytest.fixture(scope="module")
def data():
    train = generate_clips(8, seed=41, labels=LABELS)
    # distractor recordings of 8 people: continuous, no target in them (the detector fires on some)
    negs = []
    for s in range(8):
        clips = generate_clips(2, seed=100 + s, labels=DISTRACTORS)
        kp = np.concatenate([c.tracks[0].keypoints for c in clips])
        negs.append(SkeletonSequence("coco17", "image", 15.0, 320, 240, [Track(0, 0, kp)],
                                     meta={"subject": s}).validate())
    return train, negs


def test_train_with_negatives_budget_and_mining(data):
    train, negs = data
    params = {"codebook_size": 60, "random_state": 0}
    plain = train_model(train, params)
    with_negs = train_model(train, params, negatives=negs)
    info = with_negs.training["negatives"]
    assert info["recordings"] == 8 and info["from_negative_data"] == 8 and info["chunks"] > 20
    assert with_negs.training["per_label"]["neutral"] == plain.training["per_label"]["neutral"] + info["chunks"]

    runs = [kp for s in negs for _, _, kp in negative_runs(s, ["clapping", "waving"])]
    base = false_events_per_minute(plain.estimator, runs, 15.0)[0][0]
    assert base.sum() > 1.0   # the synthetic-only model fires on distractors: something to cut

    budget = 0.5
    m = train_model(train, params, negatives=negs, max_false_per_minute=budget)
    fb = m.training["false_alarm_budget"]
    held = fb["held_out"]
    assert held == ["negatives 3", "negatives 7"]
    held_runs = [kp for i, s in enumerate(negs) if f"negatives {s.subject}" in held
                 for _, _, kp in negative_runs(s, ["clapping", "waving"])]
    after = false_events_per_minute(m.estimator, held_runs, 15.0)[0][0]
    for c, label in enumerate(m.estimator.classes_):
        assert fb["false_per_minute_after"][label] == pytest.approx(after[c], abs=1e-3)
        if fb["multipliers"][label] < 6.0:   # the largest step may still be over budget
            assert after[c] <= budget + 1e-9
        assert fb["multipliers"][label] >= 1.0
    assert fb["negative_minutes"] == pytest.approx(sum(len(k) for k in held_runs) / 15 / 60, abs=0.01)

    mined = train_model(train, params, negatives=negs, hard_negative_rounds=2)
    rounds = mined.training["hard_negative_mining"]["mined_per_round"]
    assert rounds[0] > 0
    assert mined.training["per_label"]["neutral"] == with_negs.training["per_label"]["neutral"] + sum(rounds[:2])
    fit_runs = [kp for s in negs for _, _, kp in negative_runs(s, ["clapping", "waving"])]
    assert false_events_per_minute(mined.estimator, fit_runs, 15.0)[0][0].sum() < \
        false_events_per_minute(with_negs.estimator, fit_runs, 15.0)[0][0].sum()


def test_bad_negative_options(data):
    train, _ = data
    with pytest.raises(ValueError, match="hard_negative_rounds"):
        train_model(train, {"codebook_size": 30}, hard_negative_rounds=-1)
    with pytest.raises(ValueError, match="negative time"):
        train_model(train, {"codebook_size": 30}, max_false_per_minute=0.5)
    with pytest.raises(ValueError, match="max_false_per_minute"):
        train_model(train, {"codebook_size": 30}, max_false_per_minute=-1)
