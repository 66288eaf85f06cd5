import time

import numpy as np
import pytest

from gesturelets.recognition import synthetic as S
from gesturelets.skeletons.joints import get_joint_set, to_canonical
from gesturelets.skeletons.sequence_file import read_skeleton_file, write_skeleton_file

COCO = get_joint_set("coco17")
J = {n: i for i, n in enumerate(COCO.joints)}


def _kp(seq):
    return seq.tracks[0].keypoints


def test_clips_shapes_labels_and_meta():
    clips = S.generate_clips(2, seed=0)
    assert len(clips) == 2 * len(S.ALL_LABELS)
    assert [c.segments[0].label for c in clips[::2]] == list(S.ALL_LABELS)
    for c in clips:
        c.validate()
        k = _kp(c)
        assert c.joint_set == "coco17" and c.space == "image" and (c.width, c.height) == (320, 240)
        assert c.fps == 15.0 and k.dtype == np.float32 and k.shape[1:] == (17, 3)
        assert len(c.tracks) == 1 and len(c.segments) == 1
        s = c.segments[0]
        assert (s.start, s.end) == (0, len(k))
        assert c.subject == c.meta["subject"] and c.meta["source"] == "synthetic"
        assert c.meta["kind"] == ("distractor" if S.is_distractor(s.label) else
                                  "neutral" if s.label == "neutral" else "gesture")
        missing = k[..., 2] == 0
        assert np.isnan(k[missing][:, :2]).all() and np.isfinite(k[~missing]).all()
        assert (k[~missing][:, 2] > 0).all() and (k[..., 2] <= 1).all()
        seen = k[~missing][:, :2]
        assert (seen[:, 0] >= -20).all() and (seen[:, 0] < 340).all()


def test_deterministic_and_independent_of_other_labels():
    a = S.generate_clips(3, seed=7, labels=["waving", "clapping"])
    b = S.generate_clips(3, seed=7, labels=["clapping"])
    c = S.generate_clips(3, seed=8, labels=["clapping"])
    for x, y in zip(a[3:], b):
        np.testing.assert_array_equal(_kp(x), _kp(y))
    assert not all(_kp(x).shape == _kp(y).shape and np.array_equal(_kp(x), _kp(y), equal_nan=True)
                   for x, y in zip(b, c))
    s1, s2 = S.generate_streams(2, seed=3), S.generate_streams(2, seed=3)
    for x, y in zip(s1, s2):
        np.testing.assert_array_equal(_kp(x), _kp(y))
        assert [g.to_dict() for g in x.segments] == [g.to_dict() for g in y.segments]


def test_labels_and_joint_set_errors():
    with pytest.raises(ValueError, match="known labels"):
        S.generate_clips(1, labels=["dancing"])
    with pytest.raises(ValueError, match="coco17"):
        S.generate_clips(1, labels=["waving"], joint_set="msr20")
    # distractors may be named without the prefix
    assert S.generate_clips(1, labels=["walking"])[0].segments[0].label == "other:walking"
    assert S.is_negative("neutral") and S.is_negative("other:pointing") and not S.is_negative("waving")


def test_openpose18_and_fps():
    c15 = S.generate_clips(4, seed=1, labels=["waving"])
    c30 = S.generate_clips(4, seed=1, labels=["waving"], fps=30)
    for a, b in zip(c15, c30):
        assert abs(len(_kp(b)) - 2 * len(_kp(a))) <= 2 and b.fps == 30
    op = S.generate_clips(2, seed=1, labels=["waving"], joint_set="openpose18")
    k, ref = _kp(op[0]), _kp(c15[0])
    js = get_joint_set("openpose18")
    assert k.shape[1:] == (18, 3) and op[0].joint_set == "openpose18"
    np.testing.assert_array_equal(k[:, js.index("r_wrist")], ref[:, J["r_wrist"]])
    both = (ref[:, J["l_shoulder"], 2] > 0) & (ref[:, J["r_shoulder"], 2] > 0)
    np.testing.assert_allclose(k[both, js.index("neck"), :2],
                               (ref[both, J["l_shoulder"], :2] + ref[both, J["r_shoulder"], :2]) / 2, rtol=1e-5)


def test_round_trip_through_file(tmp_path):
    seq = S.generate_streams(1, seed=2)[0]
    back = read_skeleton_file(write_skeleton_file(seq, tmp_path / "s.json"))
    assert back.meta == seq.meta and back.subject == seq.subject
    assert [s.to_dict() for s in back.segments] == [s.to_dict() for s in seq.segments]
    np.testing.assert_allclose(_kp(back), _kp(seq), atol=0.01, equal_nan=True)


def test_close_people_lose_their_legs_far_people_do_not():
    far = S.generate_clips(10, seed=3, labels=["neutral"], noise=0, distance=(2.8, 3.0))
    close = S.generate_clips(10, seed=3, labels=["neutral"], noise=0, distance=(0.5, 0.6))
    ankles = [J["l_ankle"], J["r_ankle"]]
    far_seen = np.mean([(_kp(c)[:, ankles, 2] > 0).mean() for c in far])
    close_seen = np.mean([(_kp(c)[:, ankles, 2] > 0).mean() for c in close])
    assert far_seen > 0.75 and close_seen < 0.05
    # the head stays in view when close (the robot looks at people's faces)
    assert np.mean([(_kp(c)[:, J["nose"], 2] > 0).mean() for c in close]) > 0.7


def test_noise_drops_wrists_most():
    clips = S.generate_clips(20, seed=4, labels=["neutral", "waving", "clapping"], distance=(2.0, 3.0))
    k = np.concatenate([_kp(c) for c in clips])
    miss = (k[..., 2] == 0).mean(0)
    wrists = miss[[J["l_wrist"], J["r_wrist"]]].mean()
    shoulders = miss[[J["l_shoulder"], J["r_shoulder"]]].mean()
    others = [miss[J[n]] for n in ("nose", "l_eye", "l_elbow", "r_elbow", "l_hip", "r_hip", "l_knee")]
    assert wrists > 3 * shoulders and wrists > max(others)
    assert 0.1 < wrists < 0.6
    exact = S.generate_clips(5, seed=4, labels=["neutral"], noise=0, distance=(2.8, 3.0), yaw_deg=0)
    assert np.mean([(_kp(c)[:, [J["l_wrist"], J["r_wrist"]], 2] > 0).mean() for c in exact]) > 0.95


def _joints3d(action, style="", hand="r", seed=0):
    body = S.sample_body(np.random.default_rng(seed))
    ctx = S._Ctx(rng=np.random.default_rng(seed), fps=15.0, body=body, hand=hand, style=style)
    return S.body_joints_3d(S._ACTIONS[action](ctx), body), body


@pytest.mark.parametrize("seed", range(5))
def test_gestures_do_what_they_say(seed):
    j, body = _joints3d("waving", hand="l", seed=seed)        # the raised wrist is above the shoulder
    mid = len(j) // 2
    assert j[mid, J["l_wrist"], 1] > j[mid, J["l_shoulder"], 1] - 0.05
    assert j[mid, J["r_wrist"], 1] < j[mid, J["r_hip"], 1] + 0.15 or j[mid, J["r_wrist"], 1] > j[mid, J["r_shoulder"], 1]
    j, body = _joints3d("drinking", hand="r", seed=seed)      # the hand comes to the mouth
    d = np.linalg.norm(j[:, J["r_wrist"]] - j[:, J["nose"]], axis=1)
    assert d.min() < 0.2 and d[0] > 0.5 and d[-1] > 0.5
    j, body = _joints3d("bowing", seed=seed)                  # the head comes forward and down
    assert j[:, J["nose"], 2].max() - j[0, J["nose"], 2] > 0.15
    assert j[:, J["nose"], 1].min() < j[0, J["nose"], 1] - 0.05
    j, body = _joints3d("jumping", seed=seed)                 # both feet leave the ground
    lift = np.minimum(j[:, J["l_ankle"], 1], j[:, J["r_ankle"], 1]) - body.ankle_h
    assert lift.max() > 0.05 and abs(lift[0]) < 1e-6
    j, body = _joints3d("clapping", seed=seed)                # the hands meet in front
    sep = np.linalg.norm(j[:, J["l_wrist"]] - j[:, J["r_wrist"]], axis=1)
    assert sep.min() < 0.12 and (j[sep < 0.12, J["l_wrist"], 2] > 0.1).all()


def test_streams_have_gestures_separated_by_negatives():
    streams = S.generate_streams(4, seed=5, labels=["waving", "bowing"])
    for s in streams:
        s.validate()
        labels = [g.label for g in s.segments]
        assert labels[0] == "neutral" and set(labels) - {"waving", "bowing", "neutral"} <= {
            "other:" + d for d in S.DISTRACTORS}
        gestures = [g for g in s.segments if not S.is_negative(g.label)]
        assert 4 <= len(gestures) <= 8
        segs = sorted(s.segments, key=lambda g: g.start)
        for a, b in zip(segs, segs[1:]):
            assert b.start > a.end                     # unlabelled transitions between actions
            assert not (S.is_negative(a.label) is False and S.is_negative(b.label) is False)
        assert s.num_frames == segs[-1].end
    only = S.generate_streams(1, seed=5, label_negatives=False)[0]
    assert only.segments and all(not S.is_negative(g.label) for g in only.segments)


def test_canonical_mapping_and_body_proportions_are_sane():
    clips = S.generate_clips(10, seed=6, labels=["neutral"], noise=0, distance=(2.5, 3.0), yaw_deg=0)
    ratios = []
    for c in clips:
        can = to_canonical(_kp(c), "coco17")
        torso = np.linalg.norm(can[:, 1, :2] - can[:, 14, :2], axis=1)
        leg = np.linalg.norm(can[:, 8, :2] - can[:, 12, :2], axis=1)
        ratios.append(np.nanmedian(leg / torso))
    assert 1.3 < np.median(ratios) < 2.0


def test_fast():
    t = time.perf_counter()
    clips = S.generate_clips(30, seed=9)
    assert len(clips) == 300 and time.perf_counter() - t < 15


def test_fisheye_bends_straight_lines_and_keeps_people_in_view():
    pin = S.generate_clips(6, seed=11, labels=["neutral"], noise=0, distance=(0.8, 1.0))
    fish = S.generate_clips(6, seed=11, labels=["neutral"], noise=0, distance=(0.8, 1.0), fisheye=1.0)
    assert all(c.meta["fisheye"] for c in fish) and not any(c.meta["fisheye"] for c in pin)
    seen = lambda cs: np.mean([(_kp(c)[..., 2] > 0).mean() for c in cs])  # noqa: E731
    assert seen(fish) > seen(pin) + 0.1          # the wide lens sees legs a close pinhole camera cuts off
    for c in fish:
        k = _kp(c)
        v = k[..., 2] > 0
        assert (k[..., 0][v] >= 0).all() and (k[..., 0][v] < 320).all()
