"""The evaluation protocols' wiring: ``continuous`` runs each labelled track as recorded and scores
it against its own segments (absolute frame numbers, a track that starts late, unlabelled time
negative); ``streams`` joins trimmed segments. Checked against Ward counts computed here from the
detector's own events. The 95 % intervals: a bootstrap over the test items, checked against drawing
the recordings again and scoring each draw with ``ward_counts``."""
import numpy as np
import pytest

from gesturelets.recognition.estimator import BagOfGesturelets
from gesturelets.recognition.evaluation import (bootstrap_intervals, evaluate_continuous, evaluate_recognition,
                                                evaluate_streams, format_annex_table)
from gesturelets.skeletons.sequence_file import Segment, SkeletonSequence, Track
from gesturelets.recognition.synthetic import generate_clips, generate_streams
from gesturelets.recognition.ward import SEGMENT_TYPES, frame_types, rates_from_counts, ward_counts

LABELS = ["waving", "clapping", "neutral"]


@pytest.fixture(scope="module")
def model():
    clips = generate_clips(8, seed=21, labels=LABELS)
    X = [c.tracks[0].keypoints for c in clips]
    y = [c.segments[0].label for c in clips]
    return BagOfGesturelets(codebook_size=60, random_state=0).fit(X, y)


def _moved(seq: SkeletonSequence, offset: int) -> SkeletonSequence:
    """The same recording with its track starting ``offset`` frames later (segments follow)."""
    tr = seq.tracks[0]
    return SkeletonSequence(joint_set=seq.joint_set, space=seq.space, fps=seq.fps, width=seq.width,
                            height=seq.height, tracks=[Track(tr.id, tr.start + offset, tr.keypoints)],
                            segments=[Segment(g.track, g.label, g.start + offset, g.end + offset)
                                      for g in seq.segments], meta=seq.meta)


def test_continuous_scores_each_track_against_its_own_segments(model):
    streams = generate_streams(3, seed=4, labels=["waving", "clapping"])
    # the middle recording's track starts late: its segments are absolute frame numbers
    seqs = [streams[0], _moved(streams[1], 37), streams[2]]
    # a gap in the labels: the second gesture's segment removed, its frames become negative time
    seqs[2].segments = [g for i, g in enumerate(seqs[2].segments) if i != 1]
    res = evaluate_continuous(model, seqs)

    truths, dets = {c: [] for c in ("clapping", "waving")}, {c: [] for c in ("clapping", "waving")}
    false = 0
    for s in (streams[0], streams[1], seqs[2]):
        kp = s.tracks[0].keypoints
        found = model.detect(kp)
        for c in truths:
            t = np.zeros(len(kp), bool)
            d = np.zeros(len(kp), bool)
            for g in s.segments:
                if g.label == c:
                    t[g.start:g.end] = True
            for e in found:
                if e.label == c:
                    d[max(0, e.start):e.end] = True
            truths[c].append(t)
            dets[c].append(d)
        false += sum(1 for e in found if not any(g.label == e.label and g.start < e.end and e.start < g.end
                                                 for g in s.segments))
    assert res["protocol"] == "continuous" and res["tracks"] == 3
    assert res["frames"] == sum(len(s.tracks[0].keypoints) for s in streams)
    for c in truths:
        want = rates_from_counts(ward_counts(truths[c], dets[c]))
        for k, v in want.items():
            assert res["per_class"][c][k] == pytest.approx(v, abs=1e-4), (c, k)
    assert sum(e["false"] for e in res["events"].values()) == false
    assert "3 tracks as recorded" in format_annex_table(res)


def test_continuous_of_trimmed_clips_is_each_clip_alone(model):
    """A folder of trimmed clips is a set of recordings, one segment each: no seams between them."""
    clips = generate_clips(3, seed=22, labels=LABELS)
    res = evaluate_continuous(model, clips)
    found = [model.detect(c.tracks[0].keypoints) for c in clips]
    hits = sum(any(e.label == c.segments[0].label for e in f) for c, f in zip(clips, found)
               if c.segments[0].label != "neutral")
    assert sum(res["events"][c]["correct"] for c in ("waving", "clapping")) == hits
    joined = evaluate_streams(model, clips, repeats=1)
    assert joined["frames"] == res["frames"]


def test_continuous_errors_name_the_problem(model):
    s = generate_streams(1, seed=5, labels=["waving"])[0]
    s.segments = []
    with pytest.raises(ValueError, match="no sequence has labelled segments"):
        evaluate_continuous(model, [s])
    t = generate_streams(1, seed=5, labels=["waving"])[0]
    t.segments = [g for g in t.segments if g.label not in ("waving", "clapping")]
    with pytest.raises(ValueError, match="shares no gesture with the model"):
        evaluate_continuous(model, [t])


def _random_recordings(rng, n, classes=2):
    """``n`` recordings: per class a truth and a detection mask of random runs, and false events."""
    recs = []
    for _ in range(n):
        length = int(rng.integers(20, 120))
        masks = []
        for _ in range(classes):
            t = np.repeat(rng.random(8) < 0.3, length // 8 + 1)[:length]
            d = np.repeat(rng.random(16) < 0.3, length // 16 + 1)[:length]
            masks.append((t, d))
        recs.append((masks, int(rng.integers(0, 4))))
    return recs


def test_frame_types_split_ward_counts_over_any_grouping():
    rng = np.random.default_rng(0)
    for _ in range(30):
        n = int(rng.integers(1, 200))
        t, d = rng.random(n) < 0.4, rng.random(n) < 0.4
        ft = frame_types(t, d)
        assert dict(zip(SEGMENT_TYPES, np.bincount(ft, minlength=10).tolist())) == ward_counts(t, d)
        cut = int(rng.integers(0, n + 1))  # two clips of one stream: their counts add up to the stream's
        parts = np.bincount(ft[:cut], minlength=10) + np.bincount(ft[cut:], minlength=10)
        assert parts.tolist() == [ward_counts(t, d)[k] for k in SEGMENT_TYPES]


def test_bootstrap_intervals_are_the_recordings_drawn_again():
    rng = np.random.default_rng(1)
    recs = _random_recordings(rng, 15)
    fps, classes, resamples = 15.0, ["a", "b"], 300
    counts = np.array([[np.bincount(frame_types(t, d), minlength=10) for t, d in masks] for masks, _ in recs])
    frames = np.array([len(masks[0][0]) for masks, _ in recs])
    false = np.array([f for _, f in recs])
    got = bootstrap_intervals(counts, frames, false, fps, classes, resamples=resamples, seed=7)

    draws = np.random.default_rng(7).integers(0, len(recs), size=(resamples, len(recs)))
    tpr = {c: [] for c in classes}
    tnr = {c: [] for c in classes}
    fa = []
    for row in draws:
        for i, c in enumerate(classes):
            r = rates_from_counts(ward_counts([recs[k][0][i][0] for k in row], [recs[k][0][i][1] for k in row]))
            tpr[c].append(r["tpr"])
            tnr[c].append(r["tnr"])
        fa.append(false[row].sum() / (frames[row].sum() / fps / 60))
    for c in classes:
        for name, v in (("tpr", tpr[c]), ("tnr", tnr[c])):
            v = np.array(v)
            want = np.percentile(v[np.isfinite(v)], [2.5, 97.5])
            assert got["per_class"][c][name] == pytest.approx(want.tolist(), abs=1e-4), (c, name)
    assert got["false_alarms_per_min"] == pytest.approx(np.percentile(fa, [2.5, 97.5]).tolist(), abs=1e-3)
    assert got["items"] == 15 and got["resamples"] == resamples and got["confidence"] == 0.95
    # one item only: every draw is the same, so the interval is the figure itself
    one = bootstrap_intervals(counts[:1], frames[:1], false[:1], fps, classes, resamples=50)
    r = rates_from_counts(ward_counts(recs[0][0][1][0], recs[0][0][1][1]))
    if np.isfinite(r["tnr"]):
        assert one["per_class"]["b"]["tnr"] == [round(r["tnr"], 4)] * 2


def test_evaluations_give_intervals_around_their_figures(model):
    clips = generate_clips(4, seed=23, labels=LABELS)
    joined = evaluate_streams(model, clips, repeats=2)
    iv = joined["intervals"]
    assert iv["items"] == len(clips)  # the clips, not the repeats: a clip is the same in every repeat
    for c, v in joined["per_class"].items():
        for k in ("tpr", "tnr"):
            if v[k] is not None:
                lo, hi = iv["per_class"][c][k]
                assert lo - 1e-4 <= v[k] <= hi + 1e-4, (c, k, lo, v[k], hi)
    lo, hi = iv["false_alarms_per_min"]
    assert lo - 1e-3 <= joined["false_alarms_per_min"] <= hi + 1e-3
    assert "bootstrap over 12 clips" in format_annex_table(joined)
    cont = evaluate_continuous(model, generate_streams(3, seed=4, labels=["waving", "clapping"]))
    assert cont["intervals"]["items"] == 3
    assert "bootstrap over 3 tracks" in format_annex_table(cont)


def _renamed(seqs, names):
    for s in seqs:
        s.segments = [Segment(g.track, names.get(g.label, g.label), g.start, g.end) for g in s.segments]
    return seqs


def test_test_data_that_shares_no_gesture_with_the_model_is_refused(model):
    # the shipped model on MSR Action3D: every label unknown, formerly 73 % "accuracy" (all neutral)
    clips = _renamed(generate_clips(3, seed=31, labels=LABELS), {"waving": "high arm wave", "clapping": "hand clap"})
    for evaluate in (evaluate_recognition, evaluate_streams, evaluate_continuous):
        with pytest.raises(ValueError, match="shares no gesture with the model: the model knows clapping, waving; "
                                             "the test data has hand clap, high arm wave, neutral"):
            evaluate(model, clips)


def _others(res):
    """The warnings besides the few-test-examples one (these tests evaluate a handful of clips)."""
    return [w for w in res["warnings"] if not w.startswith("few test examples")]


def test_labels_the_model_does_not_know_are_left_out_and_named(model):
    clips = _renamed(generate_clips(4, seed=32, labels=LABELS), {"clapping": "hand clap"})
    res = evaluate_recognition(model, clips)
    # only waving and neutral are scored: the hand claps are neither counted as neutral nor as errors
    assert res["examples"] == 8 and res["skipped"] == 4
    assert set(res["per_class"]) <= {"waving", "neutral"} and res["confusion"]["matrix"][0] == [0, 0, 0]
    assert res["unknown_labels"] == {"hand clap": 4} and res["shared_labels"] == ["waving"]
    assert len(_others(res)) == 1 and "hand clap (4)" in res["warnings"][0]
    streams = evaluate_streams(model, clips, repeats=2)
    assert list(streams["per_class"]) == ["waving"] and streams["unknown_labels"] == {"hand clap": 4}
    assert "negative time" in streams["warnings"][0]
    # the neutral and distractor labels are the neutral class: no warning for them
    quiet = _renamed(generate_clips(2, seed=33, labels=LABELS), {"clapping": "other:pointing"})
    assert _others(evaluate_recognition(model, quiet)) == []


def test_test_data_of_another_joint_set_is_scored_with_a_warning(model):
    clips = generate_clips(2, seed=34, labels=LABELS, joint_set="openpose18")
    for evaluate in (evaluate_recognition, evaluate_continuous):
        res = evaluate(model, clips)
        assert len(_others(res)) == 1
        assert "trained on coco17 joints, the test data has openpose18 joints" in res["warnings"][0]
    assert _others(evaluate_recognition(model, generate_clips(2, seed=34, labels=LABELS))) == []


def test_a_rate_of_few_test_examples_is_flagged(model):
    """Two test segments of a gesture give a rate of 0, 50 or 100 %: said so, next to the figure."""
    few = evaluate_recognition(model, generate_clips(2, seed=35, labels=LABELS))
    assert [w for w in few["warnings"] if w.startswith("few test examples")] == [
        few["warnings"][-1]] and "clapping (2), waving (2)" in few["warnings"][-1]
    many = evaluate_recognition(model, generate_clips(10, seed=35, labels=LABELS))
    assert many["warnings"] == []


def test_plot_pies_paint_each_rate_in_the_dashboards_colour(tmp_path):
    import matplotlib.image as mpimg

    from gesturelets.recognition.evaluation import RATE_COLOURS, plot_pies

    rates = {"tpr": 0.5, "uer": 0.0, "usr": 0.0, "fr": 0.0, "dr": 0.5, "tnr": 1.0, "oer": 0, "osr": 0, "mr": 0, "ir": 0}
    (png,) = plot_pies({"per_class": {"waving": rates}}, tmp_path)
    pixels = (mpimg.imread(png)[..., :3] * 255).round().astype(int).reshape(-1, 3)
    present = {tuple(p) for p in pixels}
    for k in ("tpr", "dr", "tnr"):
        rgb = tuple(int(RATE_COLOURS[k][i:i + 2], 16) for i in (1, 3, 5))
        assert rgb in present, k
