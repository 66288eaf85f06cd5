"""Gesturelet descriptor: shapes, invariances, missing joints, codebook (online == batch: test_online_paths)."""
import numpy as np
import pytest

from gesturelets.recognition.codebook import Codebook, histogram
from gesturelets.recognition.descriptor import (DescriptorConfig, block_rms, block_slices, canonical_coords,
                                                raw_descriptors, weigh)
from gesturelets.skeletons.joints import UnknownJointSetError, mirror
from gesturelets.recognition.synthetic import generate_clips


@pytest.fixture(scope="module")
def clip():
    return generate_clips(1, seed=4, labels=["waving"])[0].tracks[0].keypoints


def test_shapes_and_blocks(clip):
    raw, valid = raw_descriptors(clip, DescriptorConfig())
    assert raw.shape == (len(clip), block_slices(2)[-1].stop) == (len(clip), 14 * 2 + 15 * 2 * 2 + 9 + 4 * 2)
    assert valid.any() and np.isfinite(raw).all()
    # the arm block: elbows and wrists less their own shoulder, from the P block
    p = raw[valid][:, block_slices(2)[0]].reshape(-1, 14, 2)
    arm = raw[valid][:, block_slices(2)[4]].reshape(-1, 4, 2)
    np.testing.assert_allclose(arm[:, 3], p[:, 7] - p[:, 3])  # right wrist less right shoulder


def test_translation_and_scale_invariance(clip):
    cfg = DescriptorConfig()
    raw, _ = raw_descriptors(clip, cfg)
    moved = clip.copy()
    moved[..., :2] = moved[..., :2] * 1.7 + np.array([40.0, -25.0])
    raw2, _ = raw_descriptors(moved, cfg)
    np.testing.assert_allclose(raw, raw2, atol=1e-4)


def test_missing_joints_never_nan(clip):
    rng = np.random.default_rng(0)
    k = clip.copy()
    drop = rng.random(k.shape[:2]) < 0.4
    k[drop, :2] = np.nan
    k[drop, 2] = 0
    k[:4] = np.nan
    k[:4, :, 2] = 0
    raw, valid = raw_descriptors(k, DescriptorConfig())
    assert np.isfinite(raw).all()
    assert not valid[:4].any() and valid[4:].all()
    assert (raw[~valid] == 0).all()


def test_nan_only_track_is_all_invalid(clip):
    k = np.full_like(clip, np.nan)
    k[..., 2] = 0
    raw, valid = raw_descriptors(k, DescriptorConfig())
    assert not valid.any() and (raw == 0).all()


def test_bad_input():
    with pytest.raises(UnknownJointSetError):
        DescriptorConfig(joint_set="kinect99")
    with pytest.raises(ValueError, match="shape"):
        canonical_coords(np.zeros((5, 12, 3)), "coco17")
    with pytest.raises(ValueError, match="shape"):
        canonical_coords(np.zeros((5, 17)), "coco17")


def test_block_rms_is_over_the_valid_rows_of_all_examples(clip):
    raw, valid = raw_descriptors(clip, DescriptorConfig())
    pieces = [raw[:7], np.zeros((5, raw.shape[1])), raw[7:]]  # zero rows (invalid frames) do not count
    rows = raw[np.any(raw != 0, axis=1)]
    expected = [np.sqrt(np.mean(np.sum(rows[:, s] ** 2, axis=1))) for s in block_slices(2)]
    expected = [v if v > 1e-12 else 1.0 for v in expected]  # an empty block (angles off) keeps weight 1
    np.testing.assert_allclose(block_rms(pieces, 2), expected, rtol=1e-12)
    np.testing.assert_allclose(block_rms(raw, 2), expected, rtol=1e-12)
    assert (block_rms([np.zeros((3, raw.shape[1]))], 2) == 1.0).all()


def test_forms_and_mirror(clip):
    cfg = DescriptorConfig()
    raw, valid = raw_descriptors(clip, cfg)
    rms = block_rms([raw[valid]], 2)
    d = weigh(raw[valid], 2, 0.8, 0.4, 1.0, "rms", rms, use_angles=False)
    assert d.shape[1] == block_slices(2)[2].stop
    d5 = weigh(raw[valid], 2, 0.8, 0.4, 1.0, "rms", rms, use_angles=False, arm_weight=1.5)
    assert d5.shape[1] == block_slices(2)[2].stop + 8
    np.testing.assert_allclose(d5[:, :d.shape[1]], d)
    a = d5[:, d.shape[1]:]
    assert np.sqrt((a ** 2).sum(1).mean()) == pytest.approx(1.5, rel=1e-3)
    # each block has unit RMS before weighting: the weighted P block has RMS norm ~1 on training data
    p = d[:, block_slices(2)[0]]
    assert np.sqrt((p ** 2).sum(1).mean()) == pytest.approx(1.0, rel=1e-3)
    paper = weigh(raw[valid], 2, 0.8, 0.4, 1.0, "paper", use_angles=True)
    np.testing.assert_allclose(np.linalg.norm(paper, axis=1), 1.0, atol=1e-5)
    # mirroring swaps sides: mirrored twice is the original
    m2 = mirror(mirror(clip, "coco17"), "coco17")
    np.testing.assert_allclose(raw_descriptors(m2, cfg)[0], raw, atol=1e-6)
    with pytest.raises(ValueError):
        weigh(raw, 2, 1, 1, 1, "rms", None)


def test_codebook_nearest_and_soft_weights():
    rng = np.random.default_rng(0)
    x = rng.normal(size=(3000, 8)).astype(np.float32)
    cb = Codebook(50, random_state=0).fit(x)
    assert cb.centres.shape == (50, 8)
    idx, d2 = cb.nearest(x[:200], 3)
    brute = ((x[:200, None, :] - cb.centres[None]) ** 2).sum(-1)
    np.testing.assert_array_equal(idx[:, 0], brute.argmin(1))
    np.testing.assert_allclose(d2[:, 0], brute.min(1), rtol=1e-3, atol=1e-3)
    assert (np.diff(d2, axis=1) >= -1e-5).all()
    i, w = cb.assign(x[:10], 2)
    np.testing.assert_allclose(w.sum(1), 1.0, rtol=1e-6)
    h = histogram(i, w, 50)
    assert h.sum() == pytest.approx(1.0)
    with pytest.raises(ValueError):
        Codebook(10).fit(np.zeros((0, 4)))


def test_codebook_in_few_dimensions_compares_by_differences():
    # far from the origin the expansion |x|² - 2x·c + |c|² cancels in float32 to more than the
    # distances between neighbouring words: a 2-D codebook compares by differences instead
    rng = np.random.default_rng(1)
    x = (rng.normal(size=(4000, 2)) * 0.05 + [0.1, -1.4]).astype(np.float32)
    cb = Codebook(128, random_state=0).fit(x)
    idx, d2 = cb.nearest(x[:500], 2)
    brute = ((x[:500, None, :].astype(np.float64) - cb.centres[None]) ** 2).sum(-1)
    np.testing.assert_array_equal(idx[:, 0], brute.argmin(1))
    np.testing.assert_allclose(d2[:, 0], brute.min(1), rtol=1e-5, atol=1e-9)


def test_posture_is_neck_over_shoulder_width_in_any_weighting():
    from gesturelets.recognition.descriptor import POSTURE_CLIP, posture
    from gesturelets.skeletons.joints import CANONICAL

    J = {n: i for i, n in enumerate(CANONICAL.joints)}
    rng = np.random.default_rng(2)
    kp = generate_clips(1, seed=5, labels=["bowing"])[0].tracks[0].keypoints
    cfg = DescriptorConfig()
    raw, valid = raw_descriptors(kp, cfg)
    rms = block_rms([raw[valid]], 2)
    d = weigh(raw[valid], 2, 3.0, 1.5, 1.0, "rms", rms, use_angles=False, arm_weight=1.5)
    got = posture(d, 2)
    # the same ratio from the raw P block, from the unit-normed paper form and from a norm cap
    p = raw[valid][:, :28].reshape(-1, 14, 2)  # every joint but the hip centre (the last one)
    width = np.linalg.norm(p[:, J["l_shoulder"]] - p[:, J["r_shoulder"]], axis=1, keepdims=True)
    np.testing.assert_allclose(got, np.clip(p[:, J["neck"]] / width, -POSTURE_CLIP, POSTURE_CLIP), rtol=1e-5, atol=1e-6)
    for other in (weigh(raw[valid], 2, 0.8, 0.4, 1.0, "paper", None, use_angles=True),
                  weigh(raw[valid], 2, 3.0, 1.5, 1.0, "rms", rms, use_angles=False, clip=0.5, arm_weight=1.5)):
        np.testing.assert_allclose(posture(other, 2), got, rtol=1e-4, atol=1e-5)
    # upright, the neck sits about 1.4 shoulder widths above the hips (y points down); a bow seen
    # from the front brings it down towards them while the torso-scaled P block hardly moves
    assert -2.2 < float(np.median(got[:5, 1])) < -1.0
    assert got[:, 1].max() - got[:, 1].min() > 0.2
    # shoulders on one point (a side view or both unseen): no ratio, zero; huge ratios are clipped
    flat = d[:3].copy()
    flat[:, 4:6] = flat[:, 6:8]
    assert (posture(flat, 2) == 0).all()
    flat[:, 4:6] += rng.normal(size=(3, 2)).astype(np.float32) * 1e-6
    assert (np.abs(posture(flat, 2)) <= POSTURE_CLIP).all()

