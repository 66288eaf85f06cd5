"""Online detector internals: the compiled and the numpy lanes give the batch descriptors bit for bit
(to one float32 ulp) and the batch scores; the Python Kadane state machine equals the vectorised
numpy one it replaced."""
import numpy as np
import pytest

from gesturelets.recognition.descriptor import raw_descriptors
from gesturelets.recognition.estimator import BagOfGesturelets
from gesturelets.recognition.online import DetectionCore, OnlineDetector
from gesturelets.recognition.synthetic import generate_clips, generate_streams

LABELS = ["clapping", "waving", "neutral"]


def _fit(**params):
    X, y = [], []
    for s in generate_clips(4, seed=31, labels=LABELS):
        for seg, kp in s.labelled_segments():
            X.append(kp)
            y.append(seg.label)
    return BagOfGesturelets(codebook_size=40, random_state=0, **params).fit(X, y)


@pytest.fixture(scope="module", params=["rms", "rms+angles", "rms-no-arm", "rms-no-posture", "rms-m8", "rms-height", "paper"])
def model(request):
    params = {"rms": {}, "rms+angles": {"use_angles": True}, "rms-no-arm": {"arm_weight": 0.0},
              "rms-no-posture": {"posture_words": 0},
              "rms-m8": {"neighbours": 8}, "rms-height": {"scale": "height"},
              "paper": {"normalisation": "paper", "use_angles": True, "neighbours": 3}}[request.param]
    return _fit(**params)


def _drop(k, rng, p):
    k = k.copy()
    drop = rng.random(k.shape[:2]) < p
    k[drop, :2] = np.nan
    k[drop, 2] = 0
    return k


@pytest.fixture(scope="module")
def tracks():
    """track id -> (first frame, poses): random dropped joints, legs never seen, a body that shows up
    late, a degenerate torso (neck on the hip centre) for a few frames, a close-up whose hips are
    never seen, camera-space-free 2D."""
    rng = np.random.default_rng(7)
    streams = [s.tracks[0].keypoints[:130] for s in generate_streams(4, seed=12)]
    out = {}
    out[0] = (0, _drop(streams[0], rng, 0.2))
    legs = _drop(streams[1], rng, 0.1)
    legs[:, 13:17, :2] = np.nan  # knees and ankles never seen
    legs[:, 13:17, 2] = 0
    out[4] = (9, legs)
    late = _drop(streams[2], rng, 0.3)
    late[:12, :, :2] = np.nan  # no body for 12 frames
    late[:12, :, 2] = 0
    out[7] = (20, late)
    flat = streams[3].copy()
    flat[50:53, [5, 6, 11, 12], :2] = flat[50:53, [5], :2]  # shoulders and hips on one point: no torso
    out[2] = (3, flat)
    close = _drop(streams[0][::-1], rng, 0.15)
    close[:, 11:, :2] = np.nan  # a close-up: hips, knees and ankles never seen (the hip centre falls back)
    close[:, 11:, 2] = 0
    out[9] = (5, close)
    return out


def _run(model, tracks, together: bool):
    """Per track: {frame id: (scores, descriptor)} from the detector's trace."""
    got = {t: {} for t in tracks}
    runs = [tracks] if together else [{t: v} for t, v in tracks.items()]
    for group in runs:
        det = OnlineDetector(model, max_idle_frames=1000)
        det._trace = []
        end = max(st + len(k) for st, k in group.values())
        for f in range(end):
            n0 = len(det._trace)
            det.update(f, {t: k[f - st] for t, (st, k) in group.items() if st <= f < st + len(k)})
            for t, (st, k) in group.items():
                if f == st + len(k) - 1:  # the track ends: its last frames come from the flush
                    slot_of = dict(det._slots)
                    n1 = len(det._trace)
                    det.drop_track(t)
                    for slots, fids, s, d in det._trace[n1:]:
                        for fid, row, drow in zip(fids, s, d):
                            got[t][int(fid)] = (row, drow)
                    del det._trace[n1:]
                    for slots, fids, s, d in det._trace[n0:n1]:
                        for slot, fid, row, drow in zip(slots, fids, s, d):
                            tr = [x for x, y in slot_of.items() if y == slot][0]
                            got[tr][int(fid)] = (row, drow)
                    n0 = len(det._trace)
            slot_of = dict(det._slots)
            for slots, fids, s, d in det._trace[n0:]:
                for slot, fid, row, drow in zip(slots, fids, s, d):
                    tr = [x for x, y in slot_of.items() if y == slot][0]
                    got[tr][int(fid)] = (row, drow)
    return got


@pytest.mark.parametrize("together", [False, True], ids=["one-by-one", "together"])
def test_descriptors_and_scores_equal_batch(model, tracks, together):
    got = _run(model, tracks, together)
    est = model
    C = len(est.classes_)
    # the weighted forms without angles, torso or height scale, take the compiled lane
    assert OnlineDetector(est)._rings.compiled == (est.normalisation == "rms" and not est.use_angles)
    for t, (st, k) in tracks.items():
        raw, valid = raw_descriptors(k, est.descriptor_config_)
        ref = est.weigh_descriptors(raw[valid])
        frames = np.flatnonzero(valid)
        assert sorted(got[t]) == [st + int(i) for i in frames], f"track {t}: frames scored"
        online_d = np.stack([got[t][st + int(i)][1] for i in frames])
        # the batch operations in the batch order (bit for bit where the CPU fuses multiply-adds as
        # BLAS does; one float32 ulp allowed for a CPU where numpy's matmul and the kernel differ)
        np.testing.assert_array_max_ulp(online_d, ref, maxulp=1)
        # scores: the batch formula on each row (float32 rounding apart: Codebook.nearest adds |x|²
        # before the soft weights, and several people share one product)
        rows = [est._soft_assign(ref[i:i + 1]) for i in range(len(ref))]
        idx, w = np.concatenate([r[0] for r in rows]), np.concatenate([r[1] for r in rows])
        s_ref = (w[:, :, None] * est.word_table_[idx]).sum(axis=1)[:, :C] + est.b_
        online_s = np.stack([got[t][st + int(i)][0] for i in frames])
        np.testing.assert_allclose(online_s, s_ref, rtol=1e-4, atol=1e-4)
        # and the batch path itself (one product for the whole track: float32 rounding only)
        s_batch = est.frame_scores(k)[0][valid]
        assert np.mean(np.abs(online_s - s_batch) < 1e-4) > 0.98


def test_short_tracks_equal_batch(model):
    """Tracks of 1, 2 and 3 frames and a whole clip, with a wrist gap: every valid frame gets the batch
    descriptor, the last two from the flush (padded with the last frame, as the batch pads)."""
    k = generate_clips(1, seed=4, labels=["waving"])[0].tracks[0].keypoints.copy()
    k[3:6, 9] = np.nan  # a wrist gap
    k[3:6, 9, 2] = 0
    for n in (1, 2, 3, len(k)):
        got = _run(model, {0: (0, k[:n])}, together=True)[0]
        raw, valid = raw_descriptors(k[:n], model.descriptor_config_)
        frames = np.flatnonzero(valid)
        assert sorted(got) == frames.tolist()
        online_d = np.stack([got[int(i)][1] for i in frames])
        np.testing.assert_array_max_ulp(online_d, model.weigh_descriptors(raw[valid]), maxulp=1)


def test_detections_equal_batch_with_missing_joints(tracks):
    est = _fit()
    det = OnlineDetector(est, max_idle_frames=1000)
    online = []
    end = max(st + len(k) for st, k in tracks.values())
    for f in range(end):
        online += det.update(f, {t: k[f - st] for t, (st, k) in tracks.items() if st <= f < st + len(k)})
    online += det.flush()
    offline = [d for t, (st, k) in tracks.items() for d in est.detect(k, track=t, start_frame=st)]
    key = lambda d: (d.track, d.label, d.start, d.end)  # noqa: E731
    assert sorted(map(key, online)) == sorted(map(key, offline))


# -- the state machine against the vectorised numpy version it replaced -----------------------------

class _NumpyCore:
    """The previous DetectionCore.step / finish (numpy over (slots, classes)), kept as the reference."""

    def __init__(self, core: DetectionCore, cap: int):
        self.k = core
        C, L = core.C, core.L
        self.R = np.zeros((cap, C))
        self.S = np.zeros((cap, C), dtype=np.int64)
        self.Rmax = np.zeros((cap, C))
        self.E = np.zeros((cap, C), dtype=np.int64)
        self.armed = np.zeros((cap, C), dtype=bool)
        self.neg = np.zeros((cap, C), dtype=np.int64)
        self.hold = np.full((cap, C), -1, dtype=np.int64)
        self.cum = np.zeros((cap, L + 1))
        self.snapS = np.zeros((cap, C, L + 1))
        self.snapE = np.zeros((cap, C, L + 1))

    def _event(self, slot, c, emitted):
        k = self.k
        d = self.snapE[slot, c] - self.snapS[slot, c]
        z = d[:-1] / max(d[-1], 1.0) + k.lr_bias
        p = np.exp(z - z.max())
        return (int(slot), int(c), int(self.S[slot, c]), int(self.E[slot, c]) + 1, int(emitted),
                float(self.Rmax[slot, c]), float(p[k.lr_index[c]] / p.sum()))

    def _clear(self, slot):
        self.R[slot] = 0.0
        self.Rmax[slot] = 0.0
        self.armed[slot] = False
        self.neg[slot] = 0

    def step(self, slots, fids, s, u, emitted):
        k = self.k
        cum_prev = self.cum[slots].copy()
        cum = cum_prev.copy()
        cum[:, :-1] += u
        cum[:, -1] += 1.0
        self.cum[slots] = cum
        R0 = self.R[slots].copy()
        Rn = R0 + s
        fid = fids[:, None]
        starting = (R0 <= 0.0) & (Rn > 0.0)
        if starting.any():
            self.S[slots] = np.where(starting, fid, self.S[slots])
            si, ci = np.nonzero(starting)
            self.snapS[slots[si], ci] = cum_prev[si]
        armed0 = self.armed[slots].copy()
        hold = self.hold[slots].copy()
        held = hold >= 0
        if held.any():
            hold = np.where(held, np.where(s < 0.0, hold + 1, 0), -1)
            hold[hold >= k.hold_frames] = -1
            self.hold[slots] = hold
            held = hold >= 0
        arming = ~armed0 & ~held & (Rn >= k.theta)
        armed = armed0 | arming
        if not armed.any():
            self.R[slots] = np.maximum(Rn, 0.0)
            return []
        Rmax = self.Rmax[slots].copy()
        peak = armed & (Rn > Rmax)
        neg = np.where(armed & ~peak, np.where(s < 0.0, self.neg[slots] + 1, 0), 0)
        self.neg[slots] = neg
        if peak.any():
            self.Rmax[slots] = np.where(peak, Rn, Rmax)
            self.E[slots] = np.where(peak, fid, self.E[slots])
            si, ci = np.nonzero(peak)
            self.snapE[slots[si], ci] = cum[si]
        self.armed[slots] = armed
        self.R[slots] = np.maximum(Rn, 0.0)
        fire = arming.copy() if k.fire_at_crossing else armed & ((neg >= k.wait) | (Rn <= 0.0))
        if k.neutral_index >= 0:
            fire[:, k.neutral_index] = arming[:, k.neutral_index]
        events = []
        for i in np.flatnonzero(fire.any(axis=1)):
            slot = slots[i]
            cs = np.flatnonzero(fire[i])
            if k.neutral_index >= 0 and fire[i, k.neutral_index]:
                g = np.flatnonzero(armed[i])
                g = g[g != k.neutral_index]
                if len(g):
                    cs = g
            c = int(cs[np.argmax(self.Rmax[slot, cs] / np.maximum(k.theta[cs], 1e-12))])
            if c != k.neutral_index or k.emit_neutral:
                events.append(self._event(slot, c, emitted))
            self._clear(slot)
            self.hold[slot, c] = 0
        return events

    def finish(self, slot, emitted):
        k = self.k
        events = []
        if self.armed[slot].any():
            cs = np.flatnonzero(self.armed[slot])
            c = int(cs[np.argmax(self.Rmax[slot, cs] / np.maximum(k.theta[cs], 1e-12))])
            if c != k.neutral_index or k.emit_neutral:
                events.append(self._event(slot, c, emitted))
        for name in ("R", "S", "Rmax", "E", "armed", "neg", "cum", "snapS", "snapE"):
            getattr(self, name)[slot] = 0
        self.hold[slot] = -1
        return events


@pytest.mark.parametrize("wait,neutral,emit_neutral", [(0, -1, False), (4, -1, False), (3, 2, False), (3, 2, True)])
def test_core_equals_numpy_reference(wait, neutral, emit_neutral):
    rng = np.random.default_rng(wait * 10 + neutral + 1)
    C, L, slots_n = 4, 5, 5
    core = DetectionCore(rng.uniform(1.0, 4.0, C), rng.normal(size=L), [0, 1, 2, 3], wait, wait <= 0,
                         neutral, emit_neutral, capacity=2)
    core.grow(slots_n)
    ref = _NumpyCore(core, slots_n)
    got, want = [], []
    for f in range(600):
        # bursts of positive scores for one class at a time, per slot, and noise
        slots = np.sort(rng.choice(slots_n, size=rng.integers(1, slots_n + 1), replace=False))
        s = rng.normal(-0.4, 0.6, size=(len(slots), C))
        s[:, (f // 23) % C] += rng.uniform(0.0, 1.6)
        s[rng.random(s.shape) < 0.02] = 0.0
        u = rng.normal(size=(len(slots), L)).astype(np.float32)
        fids = np.full(len(slots), f)
        got += core.step(slots, fids, s, u, f + 2)
        want += ref.step(slots, fids, s, u, f + 2)
        if f % 97 == 96:
            sl = int(rng.integers(slots_n))
            got += core.finish(sl, f + 2)
            want += ref.finish(sl, f + 2)
    assert len(want) > 10
    assert got == want


# -- camera-space joints: projected for a 2D model, as they are for a 3D one --------------------------

def _camera_space(k: np.ndarray) -> np.ndarray:
    """Image-space poses (T, J, 3) -> camera space (T, J, 4) in metres: a person about 2.5 m away."""
    t = np.arange(len(k))[:, None]
    z = 2.5 + 0.2 * np.sin(t / 9.0) + 0.01 * np.arange(k.shape[1])[None, :]
    out = np.empty(k.shape[:2] + (4,), dtype=np.float32)
    out[..., 0] = (k[..., 0] - 160.0) / 300.0 * z
    out[..., 1] = (k[..., 1] - 120.0) / 300.0 * z
    out[..., 2] = z
    out[..., 3] = k[..., 2]
    return out


@pytest.mark.parametrize("use_3d", [False, True], ids=["projected", "3d"])
def test_camera_space_tracks_equal_batch(tracks, use_3d):
    X, y = [], []
    for s in generate_clips(4, seed=31, labels=LABELS):
        for seg, kp in s.labelled_segments():
            X.append(_camera_space(kp))
            y.append(seg.label)
    est = BagOfGesturelets(codebook_size=40, random_state=0, use_3d=use_3d).fit(X, y)
    assert est.dim_ == (3 if use_3d else 2)
    cam = {t: (st, _camera_space(k)) for t, (st, k) in tracks.items()}
    got = _run(est, cam, together=True)
    assert OnlineDetector(est)._rings.compiled
    for t, (st, k) in cam.items():
        raw, valid = raw_descriptors(k, est.descriptor_config_)
        ref = est.weigh_descriptors(raw[valid])
        online_d = np.stack([got[t][st + int(i)][1] for i in np.flatnonzero(valid)])
        np.testing.assert_array_max_ulp(online_d, ref, maxulp=1)
    det = OnlineDetector(est, max_idle_frames=1000)
    online = []
    for f in range(max(st + len(k) for st, k in cam.values())):
        online += det.update(f, {t: k[f - st] for t, (st, k) in cam.items() if st <= f < st + len(k)})
    online += det.flush()
    offline = [d for t, (st, k) in cam.items() for d in est.detect(k, track=t, start_frame=st)]
    key = lambda d: (d.track, d.label, d.start, d.end)  # noqa: E731
    assert offline and sorted(map(key, online)) == sorted(map(key, offline))
