import json

import numpy as np
import pytest

from gesturelets.skeletons import joints
from gesturelets.skeletons.sequence_file import (
    SkeletonFormatError, Segment, read_skeleton_file, sequence_from_dict, write_skeleton_file)


def test_every_set_maps_to_canonical_with_valid_bones():
    for js in joints.JOINT_SETS.values():
        assert len(js.canonical_sources) == joints.CANONICAL.size
        for a, b in js.bones:
            assert 0 <= a < js.size and 0 <= b < js.size
        perm = js.mirror_permutation
        assert sorted(perm) == list(range(js.size))
        assert (perm[perm] == np.arange(js.size)).all()


def test_coco_neck_is_mid_shoulders_and_missing_propagates():
    js = joints.get_joint_set("coco17")
    p = np.zeros((2, 17, 3), np.float32)
    p[..., 2] = 0.9
    p[:, js.index("l_shoulder"), :2] = [10, 20]
    p[:, js.index("r_shoulder"), :2] = [30, 40]
    p[1, js.index("r_shoulder"), 2] = 0.0
    c = joints.to_canonical(p, "coco17")
    neck = joints.CANONICAL.index("neck")
    assert c.shape == (2, 15, 3)
    np.testing.assert_allclose(c[0, neck], [20, 30, 0.9])
    assert np.isnan(c[1, neck, :2]).all() and c[1, neck, 2] == 0


def test_mirror_swaps_sides():
    js = joints.get_joint_set("openpose18")
    p = np.random.default_rng(0).uniform(0, 100, (3, 18, 3)).astype(np.float32)
    p[..., 2] = 1
    m = joints.mirror(p, js, width=100)
    lw, rw = js.index("l_wrist"), js.index("r_wrist")
    np.testing.assert_allclose(m[:, lw, 0], 100 - p[:, rw, 0])
    np.testing.assert_allclose(joints.mirror(m, js, width=100), p, rtol=1e-5)


def test_unknown_joint_set():
    with pytest.raises(joints.UnknownJointSetError, match="known joint sets"):
        joints.get_joint_set("body99")


def _doc(**over):
    doc = {"format": "skeleton-sequence/1", "joint_set": "coco17", "space": "image", "width": 320, "height": 240,
           "fps": 15, "tracks": [{"id": 3, "start": 5, "keypoints": [[[1, 2, 0.5]] * 17, [None] * 17]}],
           "segments": [{"track": 3, "label": "waving", "start": 5, "end": 7}]}
    doc.update(over)
    return doc


def test_round_trip(tmp_path):
    seq = sequence_from_dict(_doc())
    assert seq.tracks[0].keypoints.shape == (2, 17, 3)
    assert np.isnan(seq.tracks[0].keypoints[1, :, 0]).all()
    path = write_skeleton_file(seq, tmp_path / "a.json")
    back = read_skeleton_file(path)
    np.testing.assert_array_equal(back.tracks[0].keypoints, seq.tracks[0].keypoints)
    assert back.segments == [Segment(3, "waving", 5, 7)]
    assert json.loads(path.read_text())["tracks"][0]["keypoints"][1] == [None] * 17


@pytest.mark.parametrize("over, field", [
    ({"format": "other/2"}, "format"),
    ({"joint_set": "nope"}, "joint_set"),
    ({"width": -1}, "width"),
    ({"tracks": [{"id": 0, "keypoints": [[[1, 2, 0.5]] * 3]}]}, "tracks[0].keypoints[0]"),
    ({"tracks": [{"id": 0, "keypoints": [[[1, 2, 7]] * 17]}], "segments": []}, "score"),
    ({"segments": [{"track": 3, "label": "x", "start": 5, "end": 9}]}, "segments[0]"),
    ({"segments": [{"track": 4, "label": "x", "start": 5, "end": 6}]}, "segments[0].track"),
    ({"segments": [{"track": 3, "label": "x", "start": 5, "end": 7},
                   {"track": 3, "label": "y", "start": 6, "end": 7}]}, "overlaps"),
])
def test_malformed_documents_name_the_field(over, field):
    with pytest.raises(SkeletonFormatError, match=field.replace("[", r"\[").replace("]", r"\]")):
        sequence_from_dict(_doc(**over))


def test_not_json(tmp_path):
    (tmp_path / "bad.json").write_text("{nope")
    with pytest.raises(SkeletonFormatError, match="not valid JSON"):
        read_skeleton_file(tmp_path / "bad.json")


def test_joint_order_by_name():
    order = joints.joint_order("openpose18", "coco17")
    op, coco = joints.get_joint_set("openpose18"), joints.get_joint_set("coco17")
    assert [op.joints[i] for i in order] == list(coco.joints)
    assert joints.joint_order("coco17", "openpose18") is None   # COCO-17 has no neck
