"""The detector tuning's compiled loops against the Python they replace: the running sums and the
event-threshold costs against numpy loops (the form :func:`learn_thresholds` had), the many-settings
state machine against :class:`DetectionCore` itself."""
import numpy as np
import pytest

from gesturelets.recognition.online import DetectionCore
from gesturelets.recognition.tuning_kernels import running_sums, settings_events, threshold_costs


def _numpy_running_sums(s):
    r, out = np.zeros(s.shape[1]), np.empty_like(s)
    for t in range(len(s)):
        r = np.maximum(r + s[t], 0.0)
        out[t] = r
    return out


def _numpy_threshold_costs(s, truth, seg, cand, weight_factor):
    C, K = cand.shape
    n_seg = int(seg.max()) + 1
    hit = np.zeros((C, K, n_seg), dtype=bool)
    fp = np.zeros((C, K))
    r = np.zeros((C, K))
    for t in range(len(s)):
        r += s[t][:, None]
        np.maximum(r, 0.0, out=r)
        fire = r >= cand
        if fire.any():
            ci, ki = np.nonzero(fire)
            good = truth[t] == ci
            fp[ci[~good], ki[~good]] += 1.0
            g_c, g_k = ci[good], ki[good]
            again = hit[g_c, g_k, seg[t]]
            fp[g_c[again], g_k[again]] += 0.5
            hit[g_c, g_k, seg[t]] = True
            r[fire] = 0.0
    cost = np.zeros((C, K))
    for c in range(C):
        segs_c = np.unique(seg[truth == c])
        missed = len(segs_c) - hit[c][:, segs_c].sum(axis=1)
        cost[c] = weight_factor * missed + fp[c]
    return cost


def _labelled_stream(rng, T, C):
    """Scores, truth (-1 for negatives) and segment ids of a stream of segments, each segment's own
    class scoring higher."""
    s, truth, seg = [], [], []
    j = 0
    while sum(map(len, s)) < T:
        n = int(rng.integers(8, 40))
        c = int(rng.integers(-1, C))
        x = rng.normal(-0.3, 0.6, size=(n, C))
        if c >= 0:
            x[:, c] += rng.uniform(0.0, 1.2)
        s.append(x)
        truth.append(np.full(n, c))
        seg.append(np.full(n, j))
        j += 1
    return np.concatenate(s)[:T], np.concatenate(truth)[:T], np.concatenate(seg)[:T]


def test_running_sums_and_threshold_costs_equal_the_numpy_loops():
    rng = np.random.default_rng(3)
    s, truth, seg = _labelled_stream(rng, 3000, 5)
    np.testing.assert_array_equal(running_sums(s), _numpy_running_sums(s))
    cand = np.sort(rng.uniform(0.2, 6.0, size=(5, 16)), axis=1)
    cand[4] = np.inf  # a class without candidates never fires
    got = threshold_costs(s, truth, seg, cand, 3.0)
    np.testing.assert_array_equal(got, _numpy_threshold_costs(s, truth, seg, cand, 3.0))
    assert (got[:4] % 1 == 0.5).any()  # repeated alarms within a segment are counted
    assert (got[4] == 3.0 * len(np.unique(seg[truth == 4]))).all()


def _core_events(s, shift, theta, wait, neutral_index):
    """The tuning's settings run through :class:`DetectionCore`, one slot per setting (the reference)."""
    n, C = shift.shape
    T = len(s)
    core = DetectionCore(np.ones(C), np.zeros(1), np.zeros(C, dtype=np.int64), wait, wait <= 0,
                         neutral_index, False, capacity=n)
    slots, u, events = np.arange(n), np.zeros((n, 1)), []
    for t in range(T):
        events += core.step(slots, np.full(n, t), (s[t][None, :] + shift) / theta, u, min(t + 2, T - 1))
    for k in range(n):
        events += core.finish(k, T - 1)
    return np.array([e[:4] for e in events], dtype=np.int64).reshape(-1, 4)


def _gesture_like_scores(rng, T, C):
    """Class scores that are mostly negative, with bursts of one class (and some noise bursts)."""
    s = rng.normal(-0.4, 0.5, size=(T, C))
    t = 0
    while t < T:
        n = int(rng.integers(5, 40))
        s[t:t + n, rng.integers(C)] += rng.uniform(0.3, 1.5)
        t += n + int(rng.integers(0, 30))
    return s


@pytest.mark.parametrize("wait,neutral_index", [(0, -1), (0, 3), (3, -1), (3, 3), (8, 3), (1, 0)])
def test_the_tuning_kernel_gives_the_detection_cores_events(wait, neutral_index):
    rng = np.random.default_rng(wait * 10 + neutral_index + 1)
    C, n, T = 4, 9, 1500
    s = _gesture_like_scores(rng, T, C)
    shift = rng.uniform(-0.2, 0.6, size=(n, C))
    theta = rng.uniform(0.5, 4.0, size=(n, C))
    theta[0] = 1e12  # a setting that never fires
    ref = _core_events(s, shift, theta, wait, neutral_index)
    got = settings_events(s, shift, theta, wait, neutral_index)
    assert len(ref) > 50 and set(ref[:, 1]) - {neutral_index}  # the case is not trivial
    np.testing.assert_array_equal(got, ref)


def test_the_tuning_kernel_keeps_events_past_its_first_buffer():
    rng = np.random.default_rng(7)
    s = np.tile([[2.0, -1.0], [-1.0, -1.0], [-1.0, 2.0], [-1.0, -1.0]], (300, 1)) + rng.normal(0, 0.01, (1200, 2))
    shift, theta = np.zeros((2, 2)), np.ones((2, 2))
    got = settings_events(s, shift, theta, 0, -1)
    assert len(got) > 256
    np.testing.assert_array_equal(got, _core_events(s, shift, theta, 0, -1))


def test_warm_up_compiles_every_kernel():
    from gesturelets.recognition import tuning_kernels

    assert tuning_kernels.warm_up() >= 0.0
    for name in ("running_sums", "threshold_costs", "settings_events"):
        assert getattr(tuning_kernels, name).signatures, name  # compiled for the types a fit uses


def _dense_cover(runs, n, C, lead, tail):
    """Coverage the plain way: mark every frame of every (widened) event, count the marks."""
    from gesturelets.recognition.online import widen

    tp, fp = np.zeros((n, C)), np.zeros((n, C))
    pos, neg = np.zeros(C), np.zeros(C)
    for truth, ev in runs:
        T = len(truth)
        covered = np.zeros((n, C, T), dtype=bool)
        for k, c, a, b in ev:
            if lead is not None:
                a, b = widen(a, b, lead[k, c], tail[k, c])
            covered[k, c, max(a, 0):max(min(b, T), 0)] = True
        for c in range(C):
            tp[:, c] += covered[:, c, truth == c].sum(axis=1)
            fp[:, c] += covered[:, c, truth != c].sum(axis=1)
            pos[c] += (truth == c).sum()
            neg[c] += (truth != c).sum()
    return tp, fp, pos, neg


def test_the_tuning_coverage_equals_marking_every_frame():
    from gesturelets.recognition.tuning import _cover

    rng = np.random.default_rng(3)
    for _ in range(60):
        C, n = int(rng.integers(1, 7)), int(rng.integers(1, 12))
        runs = []
        for _ in range(int(rng.integers(1, 4))):
            T = int(rng.integers(1, 200))
            E = int(rng.integers(0, 50))
            a = rng.integers(-5, T + 5, E)
            # overlapping, nested, touching, empty and reversed events, some past either end
            ev = np.stack([rng.integers(0, n, E), rng.integers(0, C, E), a, a + rng.integers(-2, 40, E)], axis=1)
            runs.append((rng.integers(-1, C, T), ev.astype(np.int64).reshape(-1, 4)))
        lead = rng.choice([0.0, 0.2, 0.4, 0.6], size=(n, C))
        tail = rng.choice([0.0, 0.2, 0.4], size=(n, C))
        for widening in ((None, None), (lead, tail)):
            got = _cover(runs, n, C, *widening)
            want = _dense_cover(runs, n, C, *widening)
            for g, w in zip(got, want):
                np.testing.assert_array_equal(g, w)
