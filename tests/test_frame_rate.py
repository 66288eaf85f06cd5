"""Re-timing tracks to the model's frame rate (recognition.frame_rate): live equals offline, time kept
(frame numbers or timestamps with dropped frames), gaps, a clock that goes back, mapping back."""
import numpy as np
import pytest

from gesturelets.recognition.frame_rate import (MAX_GAP_S, FrameRateAdapter, resample_track, retime_sequence,
                                                to_source_frames)
from gesturelets.skeletons.sequence_file import Segment, SkeletonSequence, Track


def _track(n=40, seed=0):
    rng = np.random.default_rng(seed)
    kp = rng.normal(100, 10, (n, 17, 3)).astype(np.float32)
    kp[..., 2] = 1
    kp[7, 3, :2], kp[7, 3, 2] = np.nan, 0       # a joint lost in one frame
    kp[20:23] = np.nan                           # the person unseen for three frames
    kp[20:23, :, 2] = 0
    return kp


@pytest.mark.parametrize("src,dst", [(30.0, 15.0), (5.0, 15.0), (10.0, 15.0), (15.0, 15.0), (12.5, 15.0)])
def test_live_equals_offline(src, dst):
    kp = _track()
    offline, ad = resample_track(kp, 100, src, dst)
    live = FrameRateAdapter(dst, src)
    rows = {}
    for i in range(len(kp)):
        if (kp[i, :, 2] > 0).any():
            rows.update(live.push(100 + i, kp[i]))
    produced = np.flatnonzero((offline[..., 2] > 0).any(axis=1)) + ad.first_k
    assert sorted(rows) == produced.tolist() and (live.first_k, live.last_k) == (ad.first_k, ad.last_k)
    assert np.array_equal(np.stack([rows[k] for k in sorted(rows)]), offline[produced - ad.first_k], equal_nan=True)
    # one clock for every track: model frame k at k / dst s; the first at or before the track's first frame
    assert ad.first_k == int(np.floor(100 / src * dst + 1e-6))
    assert ad.last_k == int(np.floor(139 / src * dst + 1e-6))
    gap = 4 / src > MAX_GAP_S  # frames 19 -> 23 unseen: a gap over 0.5 s is not filled in
    skipped = np.flatnonzero(~(offline[..., 2] > 0).any(axis=1))
    if gap:
        assert len(skipped) and ad.first_k + skipped[0] > 119 / src * dst and ad.first_k + skipped[-1] < 123 / src * dst
    else:
        assert not len(skipped)


def test_interpolation_same_rate_and_mapping_back():
    kp = _track()
    seen = (kp[..., 2] > 0).any(1)
    same, ad = resample_track(kp, 100, 15.0, 15.0)   # the same rate: the frames as they are, a short gap filled
    assert len(same) == 40 and ad.first_k == 100 and np.array_equal(same[seen], kp[seen], equal_nan=True)
    assert np.allclose(same[21], (2 * kp[19] + 2 * kp[23]) / 4, equal_nan=True)
    up, ad = resample_track(kp[:3], 0, 5.0, 15.0)    # 5 -> 15 fps: two frames between each pair
    assert len(up) == 7 and np.allclose(up[1, 0, :2], kp[0, 0, :2] + (kp[1, 0, :2] - kp[0, 0, :2]) / 3)
    # model frames [1, 4): from source frame 0 (at or before 1/15 s) to frame 2 (at or after 3/15 s), plus
    # one; model frame 4 was produced when source frame 2 arrived
    assert to_source_frames(ad, 1, 4, 4) == (0, 2, 2) == ad.source_frames(1, 4, 4)
    assert ad.source_frames(0, 1, 0) == (0, 1, 0) and ad.source_frames(6, 7, 6) == (2, 3, 2)
    # a joint lost at one end takes the nearer frame's value
    assert np.isnan(resample_track(kp[6:9], 0, 5.0, 15.0)[0][2, 3, 0])
    with pytest.raises(ValueError, match="frames must increase"):
        live = FrameRateAdapter(15, 30)
        live.push(5, kp[0])
        live.push(5, kp[1])
    with pytest.raises(ValueError, match="source_fps"):
        FrameRateAdapter(15).push(0, kp[0])
    with pytest.raises(ValueError, match="positive"):
        FrameRateAdapter(0)


def test_timestamps_dropped_frames_and_a_clock_that_goes_back():
    """A live stream: frames dropped (latest frame wins) keep their place in time; the model frames
    are the motion at the model's instants, whatever frames got through."""
    T = 60
    x = np.linspace(0.0, 300.0, T)   # a joint moving at a constant speed at 30 fps: x = 150 * t px
    kp = np.ones((T, 17, 3), np.float32)
    kp[..., 0] = x[:, None]
    times = 1000.0 + np.arange(T) / 30.0   # the client's clock
    keep = np.ones(T, bool)
    keep[[3, 4, 5, 11, 12, 30, 31, 32, 33]] = False   # dropped by a slow server
    ad = FrameRateAdapter(15.0, origin=times[0])
    out = []
    for i in np.flatnonzero(keep):
        out += ad.push(int(i), kp[i], float(times[i]))
    ks = [k for k, _ in out]
    assert ks == list(range(ks[0], ks[-1] + 1)) and ks[0] == 0 and ks[-1] == 29
    for k, p in out:   # model frame k is the pose at k / 15 s after the first frame, interpolated
        assert p[0, 0] == pytest.approx(x[0] + 300.0 / (T - 1) * 2 * k, abs=1e-3)
    # a frame at the same instant replaces the pose, produces nothing; a clock set back continues the
    # track at its next model frame
    assert ad.push(60, kp[0], float(times[-1])) == []
    back = ad.push(61, kp[1], 5.0)
    assert [k for k, _ in back] == [30]
    nxt = ad.push(62, kp[2], 5.0 + 2 / 15)
    assert [k for k, _ in nxt] == [31, 32]
    assert ad.source_frames(30, 33, 32) == (61, 63, 62)


def test_history_is_bounded_live():
    ad = FrameRateAdapter(15.0, 30.0, keep=50)
    pose = np.ones((17, 3), np.float32)
    for f in range(1000):
        ad.push(f, pose)
    assert len(ad._frames) <= 100 and ad._frames[-1] == 999
    # an event older than what is kept starts at the oldest frame kept
    assert ad.source_frames(0, 499, 499)[0] == ad._frames[0]


def test_retime_sequence_maps_segments():
    kp = np.ones((90, 17, 3), np.float32)
    kp[..., 0] = np.arange(90)[:, None]
    seq = SkeletonSequence("coco17", "image", 30.0, 320, 240, [Track(2, 10, kp)],
                           [Segment(2, "waving", 20, 41), Segment(2, "neutral", 41, 42), Segment(2, "clapping", 42, 60)],
                           meta={"fully_labelled": True}).validate()
    q = retime_sequence(seq, 15.0)
    t = q.tracks[0]
    assert q.fps == 15.0 and t.start == 5 and len(t.keypoints) == 45 and q.meta["fully_labelled"]
    assert np.array_equal(t.keypoints[:, 0, 0], np.arange(0, 90, 2))
    # [a, b) -> the model frames whose time lies in it: waving [20, 41) -> [10, 21); a one-frame segment
    # keeps one model frame; clapping [42, 60) -> [21, 30)
    assert [(s.label, s.start, s.end) for s in q.segments] == [("waving", 10, 21), ("neutral", 21, 22),
                                                              ("clapping", 22, 30)]
    assert retime_sequence(q, 15.0) is q
