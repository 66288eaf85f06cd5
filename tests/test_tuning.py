"""Detector tuning: the maximum subarray, thresholds on running sums, and the segments tuning's
shifts, thresholds and widenings on streams (the compiled loops: test_tuning_kernels)."""
import numpy as np
import pytest

from gesturelets.recognition.tuning import _coverage, kadane, learn_thresholds, tune_detector


def test_kadane_matches_brute_force():
    rng = np.random.default_rng(3)
    for _ in range(50):
        s = rng.normal(size=rng.integers(1, 30))
        best, a, b = kadane(s)
        brute = max([(s[i:j].sum(), i, j) for i in range(len(s)) for j in range(i + 1, len(s) + 1)],
                    key=lambda t: t[0])
        if brute[0] <= 0:
            assert best == 0.0
        else:
            assert best == pytest.approx(brute[0]) and s[a:b].sum() == pytest.approx(brute[0])


def test_learn_thresholds_separates():
    # class 0 scores +1 inside its segments, -1 elsewhere: any threshold <= segment length works and
    # the chosen one fires once per segment and never outside
    truth = np.array([-1] * 20 + [0] * 10 + [-1] * 20 + [0] * 10 + [-1] * 5)
    seg = np.cumsum(np.r_[0, np.diff(truth) != 0])
    s = np.where(truth == 0, 1.0, -1.0)[:, None]
    th = learn_thresholds([(s, truth, seg)], 1, 3.0)
    assert 0 < th[0] <= 10


def _edge_stream():
    # class 0 scores +1 in the middle of its 20-frame segments, slightly negative at their edges
    # (where an SVM bias puts a gesture's onset and end), -2 on negatives
    one = [-1] * 30 + [0] * 20
    truth = np.array(one * 6 + [-1] * 30)
    seg = np.cumsum(np.r_[0, np.diff(truth) != 0])
    inner = np.tile(np.r_[[-0.3] * 5, [1.0] * 10, [-0.3] * 5], 6)
    s = np.full(len(truth), -2.0)
    s[truth == 0] = inner
    return s[:, None], truth, seg


def test_tune_detector_covers_whole_segments():
    s, truth, seg = _edge_stream()
    streams = [(s, truth, seg)]
    th = learn_thresholds(streams, 1, 3.0)
    shift, th2, ext = tune_detector(streams, th, 3.0, wait=3, lead_steps=(0.0,), tail_steps=(0.0,))
    assert shift[0] > 0 and np.isfinite(th2).all() and (ext == 0).all()
    tp0, fp0, pos, neg = _coverage(streams, np.zeros((1, 1)), th[None], 3, -1)
    tp1, fp1, _, _ = _coverage(streams, shift[None], th2[None], 3, -1)
    assert tp1[0, 0] > tp0[0, 0] and tp1[0, 0] / pos[0] > 0.9   # the edges are covered now
    assert fp1[0, 0] == 0                                          # and nothing outside


@pytest.mark.parametrize("n_classes", [2, 9])  # 9: more classes than the exhaustive combination search
def test_tune_detector_never_worse_than_untouched(n_classes):
    rng = np.random.default_rng(5)
    truth = np.repeat(rng.integers(-1, n_classes, size=40), rng.integers(8, 25, size=40))
    seg = np.cumsum(np.r_[0, np.diff(truth) != 0])
    s = np.stack([np.where(truth == c, 0.5, -0.5) for c in range(n_classes)], axis=1) + \
        rng.normal(0, 1.0, (len(truth), n_classes))
    streams = [(s, truth, seg)]
    th = learn_thresholds(streams, n_classes, 3.0)
    shift, th2, ext = tune_detector(streams, th, 3.0, wait=3)
    assert shift.shape == th2.shape == (n_classes,) and ext.shape == (n_classes, 2)
    present = [c for c in range(n_classes) if (truth == c).any()]

    def cost(sh, t, e=np.zeros((n_classes, 2))):
        tp, fp, pos, neg = _coverage(streams, sh[None], t[None], 3, -1, lead=e[None, :, 0], tail=e[None, :, 1])
        return float((3.0 * (1 - tp / pos) + fp / neg)[0, present].sum())
    assert cost(shift, th2, ext) <= cost(np.zeros(n_classes), th) + 1e-9


def test_tune_detector_widens_events_to_the_gesture():
    # the middle half of each gesture scores; a shift cannot help (the edges score far below zero)
    one = [-1] * 30 + [0] * 20
    truth = np.array(one * 6 + [-1] * 30)
    seg = np.cumsum(np.r_[0, np.diff(truth) != 0])
    s = np.full(len(truth), -2.0)
    s[truth == 0] = np.tile(np.r_[[-3.0] * 5, [1.0] * 10, [-3.0] * 5], 6)
    streams = [(s[:, None], truth, seg)]
    th = learn_thresholds(streams, 1, 3.0)
    shift, th2, ext = tune_detector(streams, th, 3.0, wait=3, shift_steps=(0.0,))
    assert ext[0, 0] > 0 and ext[0, 1] > 0
    tp0, _, pos, _ = _coverage(streams, np.zeros((1, 1)), th[None], 3, -1)
    tp1, fp1, _, _ = _coverage(streams, shift[None], th2[None], 3, -1, lead=ext[None, :, 0], tail=ext[None, :, 1])
    assert tp0[0, 0] / pos[0] == pytest.approx(0.5) and tp1[0, 0] / pos[0] >= 0.9 and fp1[0, 0] == 0


def test_tune_detector_false_alarm_allowance_is_relative():
    # 12-frame gestures whose middle 10 score (widening covers one gesture frame and one negative
    # frame per side), and a negative stretch that scores like a gesture: the untouched detector
    # already has 1.4 % false-alarm time
    g = [-3.0] + [1.0] * 10 + [-3.0]
    truth, s = [], []
    for k in range(6):
        truth += [-1] * 100
        s += [-2.0] * 45 + ([1.0] * 10 if k == 2 else [-2.0] * 10) + [-2.0] * 45
        truth += [0] * 12
        s += g
    truth = np.array(truth + [-1] * 100)
    s = np.array(s + [-2.0] * 100)[:, None]
    streams = [(s, truth, np.cumsum(np.r_[0, np.diff(truth) != 0]))]
    th = learn_thresholds(streams, 1, 3.0)
    tp0, fp0, pos, neg = _coverage(streams, np.zeros((1, 1)), th[None], 3, -1)
    assert fp0[0, 0] / neg[0] > 0.01
    for allowance in (0.0, 0.01, 0.03):
        shift, th2, ext = tune_detector(streams, th, 3.0, wait=3, max_false_rate=allowance, shift_steps=(0.0,))
        tp1, fp1, _, _ = _coverage(streams, shift[None], th2[None], 3, -1, lead=ext[None, :, 0], tail=ext[None, :, 1])
        # never more than the allowance on top of the untouched detector's false alarms
        assert (fp1[0, 0] - fp0[0, 0]) / neg[0] <= allowance + 1e-9
        if allowance < 0.02:
            assert (ext == 0).all() and tp1[0, 0] == tp0[0, 0]
        else:  # widened to whole gestures, above an absolute 3 % cap but within 3 % more than before
            assert ext[0].sum() > 0 and tp1[0, 0] == pos[0] and fp1[0, 0] / neg[0] > 0.03
