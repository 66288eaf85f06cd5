import json
import tarfile

import numpy as np
import pytest

from gesturelets.recognition import datasets as D
from gesturelets.skeletons.joints import get_joint_set
from gesturelets.skeletons.sequence_file import (SkeletonFormatError, SkeletonSequence, Segment, Track,
                                                   write_skeleton_file)

MSR_SCREEN = "msr_action3d/MSRAction3DSkeleton_20joints_screen.tar.gz"
MSR_REAL3D = "msr_action3d/MSRAction3DSkeletonReal3D.tar.gz"
NTU = "ntu_rgbd/S001C001P001R001A001.skeleton"


# ---------------------------------------------------------------- real data (../shared/data)

@pytest.fixture(scope="module")
def msr_screen(shared_data):
    report = {}
    seqs = D.load_data(f"msr-action3d:{shared_data / MSR_SCREEN}", report=report)
    return seqs, report


def test_msr_screen_archive(msr_screen):
    seqs, report = msr_screen
    assert report["loaded"] == len(seqs) == 567 - 18
    assert set(report["skipped"]) == D.MSR_KNOWN_BAD
    assert sorted(report["per_subject"]) == list(range(1, 11)) and sum(report["per_subject"].values()) == 549
    assert {s.segments[0].label for s in seqs} == set(D.MSR_ACTIONS.values())
    for s in seqs:
        k = s.tracks[0].keypoints
        assert s.joint_set == "msr20" and s.space == "image" and (s.width, s.height) == (320, 240)
        assert s.fps == 15 and len(s.segments) == 1 and s.segments[0].end == len(k) >= 10
        assert s.subject == s.meta["subject"] and 1 <= s.subject <= 10
        seen = k[..., 2] > 0
        # Kinect extrapolates joints below the 320x240 depth frame (feet): kept as recorded
        assert (k[..., 0][seen] >= 0).all() and (k[..., 0][seen] < 320).all() and (k[..., 1][seen] < 400).all()
        assert seen[0].any() and seen[-1].any()     # all-missing end frames are trimmed
        assert (k[..., 2][seen] >= 0.5).all()       # Kinect's "inferred" joints stay (score 0.5)
    first = seqs[0]
    assert first.meta["file"] == "a01_s01_e01_skeleton.txt" and len(first.tracks[0].keypoints) == 54
    np.testing.assert_allclose(first.tracks[0].keypoints[0, 0], [120, 80, 1.0])
    # high arm wave: the right hand (Kinect labels) goes above the head; the image is mirrored
    js = get_joint_set("msr20")
    k = first.tracks[0].keypoints
    assert k[:, js.index("r_hand"), 1].min() < k[:, js.index("head"), 1].min()
    assert k[0, js.index("r_shoulder"), 0] > k[0, js.index("l_shoulder"), 0] and first.meta["mirrored"]
    # subject 2's legs are labelled the wrong way round in most frames; the loader swaps them back
    s2 = [s for s in seqs if s.subject == 2]
    assert sum(s.meta["leg_swaps_fixed"] for s in s2) > 0.5 * sum(len(s.tracks[0].keypoints) for s in s2)
    for s in seqs:
        k = s.tracks[0].keypoints
        hip = np.sign(k[:, js.index("r_hip"), 0] - k[:, js.index("l_hip"), 0])
        crossed = (np.sign(k[:, js.index("r_knee"), 0] - k[:, js.index("l_knee"), 0]) == -hip) & (
            np.sign(k[:, js.index("r_ankle"), 0] - k[:, js.index("l_ankle"), 0]) == -hip)
        assert not crossed.any()


def test_msr_real3d_and_projection_match_screen(shared_data, msr_screen):
    screen = {s.meta["file"][:11]: s for s in msr_screen[0]}
    assert D.load_data(str(shared_data / "msr_action3d"))[0].meta["variant"] == "screen"   # folder, no prefix
    real = D.load_data(f"msr-action3d:{shared_data / 'msr_action3d'}", variant="real3d")
    assert len(real) == 549 and real[0].space == "camera" and real[0].tracks[0].keypoints.shape[2] == 4
    z = np.concatenate([s.tracks[0].keypoints[..., 2].ravel() for s in real])
    assert 1.5 < np.nanmedian(z) < 4.0             # metres from the sensor
    proj = D.load_msr_action3d(shared_data / MSR_REAL3D, project=True)
    errs = []
    for p in proj[::10]:
        s = screen[p.meta["file"][:11]]
        a, b = s.tracks[0].keypoints, p.tracks[0].keypoints
        if len(a) == len(b):
            errs.append(np.nanmedian(np.abs(a[..., :2] - b[..., :2])))
    assert len(errs) > 40 and np.median(errs) < 1.0


def test_msr_folder_with_error_list(shared_data, tmp_path):
    with tarfile.open(shared_data / MSR_SCREEN) as tf:
        members = [m for m in tf.getmembers() if m.name.endswith(("a01_s01_e01_skeleton.txt", "a10_s02_e01_skeleton.txt",
                                                                  "a07_s04_e01_skeleton.txt"))]
        tf.extractall(tmp_path, members=members, filter="data")
    (tmp_path / "error_data.txt").write_text("a10_s02_e01_skeleton.txt\n")
    report = {}
    seqs = D.load_msr_action3d(tmp_path, report=report)
    assert [s.meta["file"] for s in seqs] == ["a01_s01_e01_skeleton.txt"]
    assert set(report["skipped"]) == {"a10_s02_e01", "a07_s04_e01"}   # the file's list and the built-in one
    assert D.load_data(str(tmp_path))[0].meta["file"] == "a01_s01_e01_skeleton.txt"   # recognised without prefix


def test_ntu_sample(shared_data):
    seq, = D.load_data(f"ntu:{shared_data / NTU}")
    k = seq.tracks[0].keypoints
    assert seq.joint_set == "ntu25" and (seq.width, seq.height) == (1920, 1080) and seq.fps == 30
    # A001 "drink water" is the models' "drinking" (one mapping, datasets.GESTURE_OF_ACTION)
    assert k.shape == (103, 25, 3) and seq.segments[0].to_dict() == {"track": 0, "label": "drinking",
                                                                       "start": 0, "end": 103}
    assert seq.meta["action_name"] == "drink water"
    assert D.load_ntu_skeleton(shared_data / NTU, gesture_names=False)[0].segments[0].label == "drink water"
    assert seq.subject == 1 and seq.meta["action"] == 1 and seq.meta["camera"] == 1
    np.testing.assert_allclose(k[0, 0, :2], [1036.233, 519.1677], rtol=1e-6)
    cam, = D.load_ntu_skeleton(shared_data / NTU, space="camera")
    assert cam.space == "camera" and cam.tracks[0].keypoints.shape == (103, 25, 4)
    np.testing.assert_allclose(cam.tracks[0].keypoints[0, 0, :3], [0.2181153, 0.1725972, 3.785547], rtol=1e-6)
    proj, = D.load_ntu_skeleton(shared_data / NTU, space="camera", project=True)
    assert np.nanmedian(np.abs(proj.tracks[0].keypoints[..., :2] - k[..., :2])) < 3
    # drinking: a hand comes up to the head
    js = get_joint_set("ntu25")
    d = np.linalg.norm(k[:, [js.index("l_hand"), js.index("r_hand")], :2] - k[:, [js.index("head")], :2], axis=2)
    assert d.min() < 0.5 * d.max()


# ---------------------------------------------------------------- hand-made files

def _msr_text(frames=2, bad_line=None):
    lines = []
    for f in range(frames):
        for j in range(20):
            lines.append(f"{100 + j} {50 + j + f} {600 + j} {1.0 if j % 3 else 0.0}")
    if bad_line is not None:
        lines[bad_line] = "1 2 3"
    return "\n".join(lines) + "\n"


def test_msr_handmade_and_errors(tmp_path):
    (tmp_path / "a10_s03_e02_skeleton.txt").write_text(_msr_text(3))
    seq, = D.load_data(f"msr-action3d:{tmp_path}")
    assert seq.segments[0].label == "hand clap" and seq.subject == 3 and seq.meta["take"] == 2
    k = seq.tracks[0].keypoints
    assert k.shape == (3, 20, 3) and k[0, 0, 2] == 0.5 and k[0, 1, 2] == 1.0   # confidence 0 = inferred, kept
    mirrored, = D.load_msr_action3d(tmp_path, mirror=True)     # image flipped, labels kept
    np.testing.assert_allclose(mirrored.tracks[0].keypoints[..., 0], 320 - k[..., 0])
    np.testing.assert_array_equal(mirrored.tracks[0].keypoints[..., 1:], k[..., 1:])
    assert not mirrored.meta["mirrored"] and seq.meta["mirrored"]
    (tmp_path / "a10_s03_e02_skeleton.txt").write_text(_msr_text(2, bad_line=22))
    with pytest.raises(D.DatasetError, match=r"a10_s03_e02_skeleton.txt: line 23: expected 4 numbers"):
        D.load_msr_action3d(tmp_path)
    (tmp_path / "a10_s03_e02_skeleton.txt").write_text(_msr_text(2).replace("105 ", "1o5 ", 1))
    with pytest.raises(D.DatasetError, match=r"line 6: not a number"):
        D.load_msr_action3d(tmp_path)
    (tmp_path / "a10_s03_e02_skeleton.txt").write_text("\n".join(_msr_text(2).splitlines()[:30]))
    with pytest.raises(D.DatasetError, match="whole number of 20-joint frames"):
        D.load_msr_action3d(tmp_path)
    crossed = tmp_path / "crossed"
    crossed.mkdir()
    js = get_joint_set("msr20")
    rows = []
    for f in range(2):
        for j, name in enumerate(js.joints):
            x = 150 + (10 if name.startswith("r_") else -10 if name.startswith("l_") else 0)
            if f == 1 and name[2:] in ("knee", "ankle", "foot"):
                x = 300 - x                                     # legs labelled the wrong way round
            rows.append(f"{x} {50 + j} 600 1")
    (crossed / "a14_s02_e01_skeleton.txt").write_text("\n".join(rows))
    fixed, = D.load_msr_action3d(crossed)
    raw, = D.load_msr_action3d(crossed, fix_leg_swaps=False)
    assert fixed.meta["leg_swaps_fixed"] == 1 and raw.meta["leg_swaps_fixed"] == 0
    np.testing.assert_array_equal(fixed.tracks[0].keypoints[1, :, 0], fixed.tracks[0].keypoints[0, :, 0])
    assert raw.tracks[0].keypoints[1, js.index("l_knee"), 0] == 160
    zero = tmp_path / "zero"
    zero.mkdir()
    (zero / "a01_s01_e01_skeleton.txt").write_text("0 0 0 0\n" * 40)
    report = {}
    assert D.load_msr_action3d(zero, report=report) == [] and report["skipped"] == {
        "a01_s01_e01": "no valid joint in any frame"}


def _ntu_text(bodies_per_frame):
    out = [str(len(bodies_per_frame))]
    for f, bodies in enumerate(bodies_per_frame):
        out.append(str(len(bodies)))
        for body in bodies:
            out.append(f"{body} 0 1 1 1 1 0 0.0 0.0 2")
            out.append("25")
            for j in range(25):
                state = 0 if j == 24 else 2
                out.append(f"0.{j} 0.5 3.0 200 100 {1000 + j} {500 + f} 0 0 0 0 {state}")
    return "\n".join(out) + "\n"


def test_ntu_handmade_bodies_and_errors(tmp_path):
    p = tmp_path / "S002C003P008R001A023.skeleton"
    p.write_text(_ntu_text([[11], [11, 22], [22], [11, 22]]))
    seq, = D.load_data(f"ntu:{p}")
    assert seq.segments and {s.label for s in seq.segments} == {"waving"}  # A023 "hand waving", by its gesture name
    assert seq.subject == 8 and seq.meta["body_ids"] == [11, 22]
    a, b = seq.tracks
    assert (a.id, a.start, len(a.keypoints)) == (0, 0, 4) and (b.id, b.start, len(b.keypoints)) == (1, 1, 3)
    assert (a.keypoints[2, :, 2] == 0).all() and np.isnan(a.keypoints[2, :, :2]).all()   # body 11 absent in frame 2
    assert a.keypoints[0, 24, 2] == 0 and a.keypoints[0, 0, 2] == 1.0    # not tracked -> missing
    assert [s.to_dict() for s in seq.segments] == [{"track": 0, "label": "waving", "start": 0, "end": 4},
                                                   {"track": 1, "label": "waving", "start": 1, "end": 4}]
    depth, = D.load_ntu_skeleton(p, space="depth")
    assert (depth.width, depth.height) == (512, 424) and depth.tracks[0].keypoints[0, 0, 0] == 200
    assert len(D.load_data(f"ntu:{tmp_path}")) == 1
    p.write_text(_ntu_text([[11]]).replace("\n25\n", "\n24\n"))
    with pytest.raises(D.DatasetError, match="line 4: expected 25 joints, got 24"):
        D.load_ntu_skeleton(p)
    lines = _ntu_text([[11]]).splitlines()
    lines[7] = "1 2 3"
    p.write_text("\n".join(lines))
    with pytest.raises(D.DatasetError, match=r"line 8: joint 3 of frame 0: expected 12 values"):
        D.load_ntu_skeleton(p)
    p.write_text("\n".join(_ntu_text([[11], [11]]).splitlines()[:20]))
    with pytest.raises(D.DatasetError, match="unexpected end of file"):
        D.load_ntu_skeleton(p)
    with pytest.raises(ValueError, match="space"):
        D.load_ntu_skeleton(tmp_path, space="colour")


def _op_person(n, x0, pid=None):
    kp = []
    for j in range(n):
        kp += [x0 + j, 10.0 + j, 0.0 if j == 4 else 0.8]
    d = {"pose_keypoints_2d": kp}
    if pid is not None:
        d["person_id"] = [pid]
    return d


def test_openpose_json_body25_and_coco18(tmp_path):
    b25 = tmp_path / "b25"
    b25.mkdir()
    for f, people in enumerate([[_op_person(25, 100), _op_person(25, 280)], [_op_person(25, 101)],
                                [_op_person(25, 102), _op_person(25, 280)]]):
        (b25 / f"clip_{f + 5:012d}_keypoints.json").write_text(json.dumps({"version": 1.3, "people": people}))
    seq, = D.load_data(f"openpose-json:{b25}")
    op = get_joint_set("openpose18")
    assert seq.joint_set == "openpose18" and len(seq.tracks) == 2 and (seq.width, seq.height) == (320, 240)
    a, b = seq.tracks
    assert (a.start, len(a.keypoints)) == (0, 3) and (b.start, len(b.keypoints)) == (0, 3)
    assert (b.keypoints[1, :, 2] == 0).all()                       # second person absent in frame 1
    # BODY_25 index 9 (RHip) -> openpose18 r_hip; 8 (MidHip) dropped
    np.testing.assert_allclose(a.keypoints[0, op.index("r_hip")], [109, 19, 0.8])
    assert a.keypoints[0, op.index("r_wrist"), 2] == 0 and np.isnan(a.keypoints[0, op.index("r_wrist"), 0])
    assert seq.meta["size_inferred"]
    labelled, = D.load_data(f"openpose-json:{b25}", label="waving", width=640, height=480, fps=15)
    assert [s.label for s in labelled.segments] == ["waving", "waving"] and labelled.width == 640

    c18 = tmp_path / "c18"
    c18.mkdir()
    for f, people in enumerate([[_op_person(18, 1500, pid=7), _op_person(18, 50, pid=3)],
                                [_op_person(18, 60, pid=3), _op_person(18, 1510, pid=7)]]):
        (c18 / f"{f:06d}_keypoints.json").write_text(json.dumps({"people": people}))
    seq = D.load_openpose_json(c18)
    assert len(seq.tracks) == 2 and (seq.width, seq.height) == (1920, 1080)
    xs = [t.keypoints[:, 0, 0] for t in seq.tracks]
    assert any(np.allclose(x, [1500, 1510]) for x in xs) and any(np.allclose(x, [50, 60]) for x in xs)
    (c18 / "000002_keypoints.json").write_text(json.dumps({"people": [{"pose_keypoints_2d": [1, 2, 3]}]}))
    with pytest.raises(D.DatasetError, match=r"000002_keypoints.json: people\[0\].pose_keypoints_2d: expected 75"):
        D.load_openpose_json(c18)
    (c18 / "000002_keypoints.json").write_text("{oops")
    with pytest.raises(D.DatasetError, match="not valid JSON"):
        D.load_openpose_json(c18)


def test_spec_errors(tmp_path):
    with pytest.raises(D.DatasetError, match="known prefixes: msr-action3d:PATH, ntu:PATH, pku-mmd:PATH, openpose-json:PATH"):
        D.load_data("kinetics:/somewhere")
    with pytest.raises(FileNotFoundError, match="msr-action3d: /no/such/folder does not exist"):
        D.load_data("msr-action3d:/no/such/folder")
    with pytest.raises(FileNotFoundError, match="does not exist"):
        D.load_data(tmp_path / "missing.json")
    empty = tmp_path / "empty"
    empty.mkdir()
    with pytest.raises(D.DatasetError, match="no skeleton-sequence"):
        D.load_data(empty)
    with pytest.raises(D.DatasetError, match="no .skeleton files"):
        D.load_data(f"ntu:{empty}")
    assert issubclass(D.DatasetError, SkeletonFormatError)


def _seq(joint_set="coco17", subject=None, labels=(("waving", 0, 4), ("neutral", 5, 8)), frames=10):
    js = get_joint_set(joint_set)
    kp = np.random.default_rng(0).uniform(0, 100, (frames, js.size, 3)).astype(np.float32)
    kp[..., 2] = 0.9
    return SkeletonSequence(joint_set=joint_set, space="image", fps=15, width=320, height=240,
                            tracks=[Track(0, 0, kp)], segments=[Segment(0, l, s, e) for l, s, e in labels],
                            meta={} if subject is None else {"subject": subject})


def test_skeleton_files_and_labelled_examples(tmp_path):
    write_skeleton_file(_seq(subject="ann"), tmp_path / "a.json")
    write_skeleton_file(_seq(), tmp_path / "sub" / "b.json")
    seqs = D.load_data(tmp_path)
    assert [s.meta["file"] for s in seqs] == ["a.json", "sub/b.json"] and seqs[0].subject == "ann"
    X, y, groups = D.labelled_examples(seqs)
    assert [x.shape for x in X] == [(4, 17, 3), (3, 17, 3)] * 2
    assert list(y) == ["waving", "neutral"] * 2 and list(groups) == ["ann", "ann", "seq1", "seq1"]
    X, y, _ = D.labelled_examples(seqs, labels=["waving"], min_frames=4)
    assert list(y) == ["waving", "waving"]
    mixed = seqs + [_seq("openpose18", subject="bob")]
    with pytest.raises(ValueError, match="canonical"):
        D.labelled_examples(mixed)
    X, y, groups = D.labelled_examples(mixed, joint_set="canonical")
    assert all(x.shape[1:] == (15, 3) for x in X) and groups[-1] == "bob"
    (tmp_path / "bad.json").write_text('{"format": "skeleton-sequence/1", "joint_set": "coco17"}')
    with pytest.raises(SkeletonFormatError, match=r"bad.json: .*width"):
        D.load_data(tmp_path)
