"""PKU-MMD loader: the shared archive (skipped without ../shared) and hand-made takes in the dataset's layout."""
import io
import tarfile

import numpy as np
import pytest

from gesturelets.recognition import datasets as D

PKU_ARCHIVE = "pku_mmd/pku_mmd_train.tar.xz"


def _body(frames: int, x0: float, wave: bool = False) -> np.ndarray:
    """(frames, 25, 3) metres: a standing body at x0, 2.5 m away; ``wave`` swings its right wrist."""
    base = np.zeros((25, 3))
    base[:, 0] = x0 + np.linspace(-0.2, 0.2, 25)
    base[:, 1] = np.linspace(-0.8, 0.6, 25)
    base[:, 2] = 2.5
    out = np.repeat(base[None], frames, axis=0)
    if wave:
        out[:, 10, 0] += 0.3 * np.sin(np.arange(frames) / 2.0)   # r_wrist
        out[:, 11, 0] += 0.3 * np.sin(np.arange(frames) / 2.0)   # r_hand
    return out


def _skeleton_text(bodies) -> str:
    """A skeleton file: one line a frame, both bodies' 75 numbers (zeros for an absent body)."""
    frames = max(len(b) for b in bodies if b is not None)
    lines = []
    for t in range(frames):
        vals = []
        for b in bodies:
            vals += (b[t].ravel() if b is not None and t < len(b) else np.zeros(75)).tolist()
        lines.append(" ".join(f"{v:.3f}" for v in vals))
    return "\n".join(lines) + "\n"


def _write_take(root, name: str, skeleton: str, labels: str | None):
    (root / "skeleton").mkdir(parents=True, exist_ok=True)
    (root / "skeleton" / f"{name}.txt").write_text(skeleton)
    if labels is not None:
        (root / "labels").mkdir(parents=True, exist_ok=True)
        (root / "labels" / f"{name}.txt").write_text(labels)


@pytest.fixture
def layout(tmp_path):
    """Two takes: 0001-M (two people: an interaction, then a wave by body 1 while body 0 stands) and
    0001-L (one person, body slot 0 empty, a joint lost in one frame)."""
    root = tmp_path / "PKU"
    quiet, waver = _body(40, -0.6), _body(40, 0.6, wave=True)
    _write_take(root, "0001-M", _skeleton_text([quiet, waver]), "14,1,10,2\n13,21,40,1\n")
    alone = _body(30, 0.0)
    alone[5, 7] = 0.0  # l_hand lost in frame 5
    _write_take(root, "0001-L", _skeleton_text([None, alone]), "17,11,20,2\n")
    return root


def test_layout_bodies_segments_and_projection(layout):
    report = {}
    seqs = D.load_data(f"pku-mmd:{layout}", report=report)
    assert [s.meta["name"] for s in seqs] == ["0001-L", "0001-M"]
    assert report["loaded"] == 2 and report["frames"] == 70 and report["unlabelled"] == []
    one, two = seqs
    assert one.joint_set == "ntu25" and one.space == "image" and (one.width, one.height) == (1920, 1080)
    assert one.fps == 30.0 and one.meta["mirrored"] is True and one.meta["subject"] == 1
    # the absent body 0 is no track; body 1 keeps its slot as its id
    assert [t.id for t in one.tracks] == [1]
    kp = one.tracks[0].keypoints
    assert kp.shape == (30, 25, 3)
    assert kp[5, 7, 2] == 0 and np.isnan(kp[5, 7, :2]).all() and (kp[4, 7, 2] == 1.0)
    # label lines are 1-based inclusive: 11..20 -> [10, 20)
    assert [(s.track, s.label, s.start, s.end) for s in one.segments] == [(1, "jumping", 10, 20)]
    # the interaction labels both bodies, the single-person action the body that moves
    assert [(s.track, s.label, s.start, s.end) for s in two.segments] == [
        (0, "handshaking", 0, 10), (1, "handshaking", 0, 10), (1, "waving", 20, 40)]
    assert two.meta["actions"] == [14, 14, 13]
    # the projection: the Kinect v2 colour pinhole
    f, cx, cy, _, _ = D.KINECT2_COLOUR
    cam, = D.load_pku_mmd(layout, space="camera", recordings=[1], views=["L"])
    c = cam.tracks[0].keypoints[0, 0]
    assert cam.space == "camera" and np.allclose(kp[0, 0, :2], [cx + f * c[0] / c[2], cy - f * c[1] / c[2]], atol=1e-3)


def test_layout_options(layout, tmp_path):
    small, = D.load_pku_mmd(layout, views=["L"], width=320, height=240)
    full, = D.load_pku_mmd(layout, views=["L"])
    assert (small.width, small.height) == (320, 240)
    a, b = small.tracks[0].keypoints[..., :2], full.tracks[0].keypoints[..., :2]
    # the same picture at a sixth of the size, centred in the 320x240 frame
    k = 320 / 1920
    assert np.allclose(a[..., 0], 160 + (b[..., 0] - 960) * k, atol=1e-3, equal_nan=True)
    assert np.allclose(a[..., 1], 120 + (b[..., 1] - 540) * k, atol=1e-3, equal_nan=True)
    flipped, = D.load_pku_mmd(layout, views=["L"], mirror=True)
    assert np.allclose(flipped.tracks[0].keypoints[..., 0], 1920 - b[..., 0], equal_nan=True)
    assert flipped.meta["mirrored"] is False
    # targets override: the dataset's own names (from actions.csv where there is one)
    (layout / "actions.csv").write_text("id,action\n13,hand waving (own name)\n14,handshaking\n17,jump up\n")
    named, = D.load_pku_mmd(layout, views=["M"], targets={})
    assert [s.label for s in named.segments] == ["handshaking", "handshaking", "hand waving (own name)"]
    renamed, = D.load_pku_mmd(layout, views=["M"], targets={14: "greeting"})
    assert [s.label for s in renamed.segments] == ["greeting", "greeting", "hand waving (own name)"]
    with pytest.raises(D.DatasetError, match="of the recordings/views asked for"):
        D.load_pku_mmd(layout, recordings=[2])
    with pytest.raises(ValueError, match="views are L, M and R"):
        D.load_pku_mmd(layout, views=["X"])
    with pytest.raises(ValueError, match="image space only"):
        D.load_pku_mmd(layout, space="camera", width=320)


def test_plain_folder_and_archive_are_recognised(layout, tmp_path):
    assert [s.meta["name"] for s in D.load_data(str(layout))] == ["0001-L", "0001-M"]
    archive = tmp_path / "pku_small.tar.xz"
    with tarfile.open(archive, "w:xz") as tf:
        for f in sorted(layout.rglob("*.txt")):
            tf.add(f, arcname=f"pku_mmd/{f.relative_to(layout)}")
    from_tar = D.load_data(str(archive))
    assert [s.meta["name"] for s in from_tar] == ["0001-L", "0001-M"]
    assert from_tar[1].meta["file"] == "0001-M.txt"
    assert [(s.track, s.label) for s in from_tar[1].segments] == [(0, "handshaking"), (1, "handshaking"), (1, "waving")]
    broken = tmp_path / "pku_broken.tar.xz"
    broken.write_bytes(archive.read_bytes()[:200])
    with pytest.raises(D.DatasetError, match="pku_broken.tar.xz"):
        D.load_data(f"pku-mmd:{broken}")


def test_bad_files_name_file_and_line(layout):
    good = (layout / "skeleton" / "0001-L.txt").read_text().splitlines()
    bad = good[:3] + [" ".join(good[3].split()[:149])] + good[4:]
    (layout / "skeleton" / "0001-L.txt").write_text("\n".join(bad) + "\n")
    with pytest.raises(D.DatasetError, match=r"0001-L\.txt: line 4: expected 150 numbers.*got 149"):
        D.load_pku_mmd(layout)
    bad = good[:6] + [good[6].replace("2.500", "2.5x0", 1)] + good[7:]
    (layout / "skeleton" / "0001-L.txt").write_text("\n".join(bad) + "\n")
    with pytest.raises(D.DatasetError, match=r"0001-L\.txt: line 7: not a number: '2\.5x0'"):
        D.load_pku_mmd(layout)
    (layout / "skeleton" / "0001-L.txt").write_text("\n".join(good) + "\n")
    for text, message in [("17,11\n", r"line 1: expected action,start,end"),
                          ("17,11,20,2\n17,a,20,2\n", r"line 2: action, start and end must be integers"),
                          ("17,20,11,2\n", r"line 1: expected action >= 1 and frames 1 <= start <= end"),
                          ("17,31,40,2\n", r"line 1: starts at frame 31, after the recording's last frame \(30\)"),
                          ("17,1,10,2\n5,8,20,2\n", r"line 2: frames 8-20 overlap the action of line 1")]:
        (layout / "labels" / "0001-L.txt").write_text(text)
        with pytest.raises(D.DatasetError, match=r"0001-L\.txt: " + message):
            D.load_pku_mmd(layout)
    # a label past the end is clipped, and says so
    (layout / "labels" / "0001-L.txt").write_text("17,21,45,2\n")
    report = {}
    one = D.load_pku_mmd(layout, report=report)[0]
    assert [(s.start, s.end) for s in one.segments] == [(20, 30)] and report["clipped"] == 1
    (layout / "actions.csv").write_text("id,action\nseventeen,jump\n")
    with pytest.raises(D.DatasetError, match=r"actions\.csv: line 2: expected id,action name"):
        D.load_pku_mmd(layout)


def test_no_takes(tmp_path):
    (tmp_path / "labels").mkdir()
    (tmp_path / "labels" / "0001-L.txt").write_text("1,1,2,2\n")
    with pytest.raises(D.DatasetError, match="no NNNN-V.txt skeleton files"):
        D.load_data(f"pku-mmd:{tmp_path}")
    with pytest.raises(FileNotFoundError, match="pku-mmd"):
        D.load_data(f"pku-mmd:{tmp_path / 'nothing'}")


def test_import_format_detection(layout, tmp_path):
    from gesturelets.app.routers.datasets import _detect_format

    assert _detect_format(layout) == "pku-mmd"
    archive = tmp_path / "pku_mmd_part.tar.xz"
    archive.write_bytes(b"")
    assert _detect_format(archive) == "pku-mmd"


def test_shared_archive(shared_data):
    report = {}
    seqs = D.load_data(f"pku-mmd:{shared_data / PKU_ARCHIVE}", report=report)
    assert len(seqs) == 193 and report["frames"] == 356_947 and report["unlabelled"] == []
    by_name = {s.meta["name"]: s for s in seqs}
    assert len({s.meta["recording"] for s in seqs}) == 65
    solo = by_name["0160-M"]
    assert [t.id for t in solo.tracks] == [0]
    labels = [s.label for s in solo.segments]
    assert len(labels) == 16 and "waving" in labels and "jumping" in labels
    wave = next(s for s in solo.segments if s.label == "waving")
    assert (wave.start, wave.end) == (1575, 1663)   # the label file says 13,1576,1663
    pair = by_name["0005-L"]
    assert [t.id for t in pair.tracks] == [0, 1]
    assert {s.label for s in pair.segments} == {
        "punching/slapping other person", "kicking other person", "pushing other person",
        "pat on back of other person", "point finger at the other person", "hugging other person",
        "giving something to other person", "handshaking"}
    assert sum(s.track == 0 for s in pair.segments) == sum(s.track == 1 for s in pair.segments) == 8
    # projected into the colour frame: nearly every joint lands inside it
    kp = np.concatenate([t.keypoints for t in pair.tracks])
    seen = kp[..., 2] > 0
    inside = (kp[..., 0] >= 0) & (kp[..., 0] < 1920) & (kp[..., 1] >= 0) & (kp[..., 1] < 1080)
    assert inside[seen].mean() > 0.99
    subset = D.load_pku_mmd(shared_data / PKU_ARCHIVE, recordings=[160], views=["L", "R"])
    assert [s.meta["name"] for s in subset] == ["0160-L", "0160-R"]
