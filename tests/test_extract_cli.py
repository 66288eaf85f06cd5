"""``gesturelets extract`` end to end through the real networks on the shipped BSD-3 clip, its
outputs checked with the format's own reader, and every bad input as one error line."""
from __future__ import annotations

import json
import os
import subprocess
import sys

import cv2
import numpy as np
import pytest

from conftest import FIXTURES
from gesturelets.app import cli
from gesturelets.inference.pipeline import PosePipeline, extract_sequence
from gesturelets.inference.sources import FrameSource, open_source
from gesturelets.skeletons.sequence_file import read_skeleton_file

CLIP = FIXTURES / "pose2sim_multiperson.mp4"


def hips(track) -> np.ndarray:
    return np.nanmean(track.keypoints[:, [11, 12], :2], axis=1)


def test_extract_video_end_to_end_subprocess(tmp_path):
    out, png = tmp_path / "clip.json", tmp_path / "clip.png"
    proc = subprocess.run([sys.executable, "-m", "gesturelets.app.cli", "extract", str(CLIP), "--out", str(out),
                           "--render", str(png)], capture_output=True, text=True, timeout=120,
                          env={**os.environ, "PYTHONWARNINGS": "ignore"})
    assert proc.returncode == 0, proc.stderr
    assert "Traceback" not in proc.stderr
    summary = json.loads(proc.stdout.strip().splitlines()[-1])
    assert summary["frames"] == 50 and summary["tracks"] == 3 and summary["model"] == "movenet"
    seq = read_skeleton_file(out)
    assert (seq.joint_set, seq.width, seq.height, seq.fps) == ("coco17", 360, 640, 30.0)
    # Two people in the whole clip, with stable ids 0 and 1, each seen in (almost) every frame; the
    # portrait clip is processed portrait (180x320), so the third person, small in the background
    # on the left, is found too, in a few frames, under one id of her own.
    assert sorted(t.id for t in seq.tracks) == [0, 1, 2]
    background = seq.tracks[2]
    seen = (background.keypoints[..., 2] > 0).any(-1)
    assert 3 <= seen.sum() < 40 and np.nanmax(background.keypoints[..., 0]) < 80, seen.sum()
    for t in seq.tracks[:2]:
        seen = (t.keypoints[..., 2] > 0).any(-1)
        assert t.start == 0 and t.end == 50 and seen.sum() >= 48
        xy = t.keypoints[..., :2][t.keypoints[..., 2] > 0]
        assert (xy[:, 0] >= -5).all() and (xy[:, 0] <= 365).all() and (xy[:, 1] >= -5).all() and (xy[:, 1] <= 645).all()
        # No identity swap: the hip centre never jumps (the two people are ~200 px apart).
        jumps = np.linalg.norm(np.diff(hips(t), axis=0), axis=1)
        assert np.nanmax(jumps) < 60, np.nanmax(jumps)
    # Where the people are (checked by eye on the rendered frame): the walking man's hips near
    # (160-210, 265-320) px, the woman in the foreground near (190-230, 465) px.
    centres = sorted(np.nanmean(hips(t), axis=0).tolist() for t in seq.tracks[:2])
    man, woman = sorted(centres, key=lambda c: c[1])
    assert 130 < man[0] < 240 and 240 < man[1] < 340, man
    assert 160 < woman[0] < 260 and 420 < woman[1] < 500, woman
    drawn = cv2.imread(str(png))
    assert drawn.shape == (640, 360, 3)
    with open_source(CLIP) as src:
        raw = next(f.image for f in src if f.index == 0)
    assert np.abs(drawn.astype(int) - raw).mean() > 0.5  # something was drawn


def test_extract_openpose_render_mp4_and_default_out(tmp_path, monkeypatch, capsys):
    monkeypatch.chdir(tmp_path)
    rc = cli.main(["extract", str(CLIP), "--model", "openpose", "--max-frames", "12", "--render", "r.mp4"])
    assert rc == 0
    out = tmp_path / "pose2sim_multiperson.skeletons.json"  # the documented default
    seq = read_skeleton_file(out)
    assert seq.joint_set == "openpose18" and len(seq.tracks) >= 2
    assert json.loads(capsys.readouterr().out.strip().splitlines()[-1])["frames"] == 12
    cap = cv2.VideoCapture(str(tmp_path / "r.mp4"))
    n = 0
    while cap.read()[0]:
        n += 1
    assert n == 50  # rendering draws the whole clip; frames after 12 carry no skeletons


def test_image_without_people_is_an_empty_result(tmp_path, capsys):
    img = tmp_path / "wall.png"
    cv2.imwrite(str(img), np.full((240, 320, 3), 128, np.uint8))
    rc = cli.main(["extract", str(img), "--out", str(tmp_path / "wall.json")])
    assert rc == 0
    seq = read_skeleton_file(tmp_path / "wall.json")
    assert seq.tracks == [] and (seq.width, seq.height) == (320, 240)
    assert "no person found" in capsys.readouterr().out


def test_single_image_with_people_gives_tracks_at_once(tmp_path, capsys):
    with open_source(CLIP) as src:
        image = next(iter(src)).image
    cv2.imwrite(str(tmp_path / "frame.jpg"), image)
    rc = cli.main(["extract", str(tmp_path / "frame.jpg"), "--out", str(tmp_path / "f.json"),
                   "--render", str(tmp_path / "f.png")])
    assert rc == 0
    seq = read_skeleton_file(tmp_path / "f.json")
    # One frame: a still image does not wait for the tracker's 3 hits.
    assert len(seq.tracks) == 2 and all(len(t.keypoints) == 1 for t in seq.tracks)
    assert cv2.imread(str(tmp_path / "f.png")).shape == image.shape


def test_folder_with_mixed_files(tmp_path, capsys):
    with open_source(CLIP) as src:
        for f in src:
            if f.index < 6:
                cv2.imwrite(str(tmp_path / f"img_{f.index}.png"), f.image)
    (tmp_path / "README.txt").write_text("frames of a clip")
    rc = cli.main(["extract", str(tmp_path), "--out", str(tmp_path / "out" / "seq.json")])
    assert rc == 0
    seq = read_skeleton_file(tmp_path / "out" / "seq.json")
    assert seq.num_frames == 6 and len(seq.tracks) == 2


@pytest.mark.parametrize("make, args, message", [
    (None, ["missing.mp4"], "no such file"),
    ("truncated", ["half.mp4"], "truncated"),
    ("zero", ["zero.png"], "empty file (0 bytes)"),
    ("emptydir", ["empty_dir"], "no images in folder"),
    ("textdir", ["text_dir"], "none of them an image"),
    (None, [str(CLIP), "--model", "posenet"], "unknown pose model 'posenet'; known models: movenet, openpose"),
    (None, [str(CLIP), "--render", "x.gif"], "--render x.gif"),
    (None, [str(CLIP), "--fisheye", "nocal.json"], "no such calibration file"),
])
def test_bad_input_is_one_error_line(tmp_path, monkeypatch, capsys, make, args, message):
    monkeypatch.chdir(tmp_path)
    if make == "truncated":
        data = CLIP.read_bytes()
        (tmp_path / "half.mp4").write_bytes(data[: len(data) // 2])
    elif make == "zero":
        (tmp_path / "zero.png").write_bytes(b"")
    elif make == "emptydir":
        (tmp_path / "empty_dir").mkdir()
    elif make == "textdir":
        (tmp_path / "text_dir").mkdir()
        (tmp_path / "text_dir" / "a.txt").write_text("x")
    rc = cli.main(["extract", *args, "--out", str(tmp_path / "o.json")])
    err = capsys.readouterr().err.strip().splitlines()
    assert rc == 2
    assert len(err) == 1 and err[0].startswith("gesturelets extract: error: ") and message in err[0], err
    assert not (tmp_path / "o.json").exists()


def test_pipeline_process_maps_back_to_the_given_image_and_rejects_empty_frames():
    from gesturelets.inference.fisheye import FisheyeCalibration, Undistorter
    from gesturelets.inference.models import load_pose_model

    model = load_pose_model("movenet")
    with open_source(CLIP) as src:
        image = next(iter(src)).image
    # With an (almost identity) undistorter the frame is shrunk first; keypoints still come back in
    # pixels of the full frame and agree with the plain pipeline.
    cal = FisheyeCalibration(K=[[2000.0, 0, 180], [0, 2000.0, 320], [0, 0, 1]], D=[0, 0, 0, 0], size=(360, 640),
                             balance=1.0)
    # the two people in the foreground (the one far behind, on the frame's edge, comes and goes)
    def foreground(people):
        return [p for p in people if p.box[3] - p.box[1] > 200]

    plain = foreground(PosePipeline(model).detect(image))
    und = foreground(PosePipeline(model, undistorter=Undistorter(cal)).detect(image))
    assert len(plain) == len(und) == 2
    a = sorted(np.nanmean(p.keypoints[:, :2], axis=0).tolist() for p in plain)
    b = sorted(np.nanmean(p.keypoints[:, :2], axis=0).tolist() for p in und)
    np.testing.assert_allclose(a, b, atol=12)
    with pytest.raises(ValueError, match="empty frame"):
        PosePipeline(model).process(np.zeros((0, 10, 3), np.uint8), 0)


def test_extract_sequence_reports_progress_and_accepts_a_resized_source():
    calls = []
    with open_source(CLIP, resize=(320, 240)) as src:
        seq = extract_sequence(src, "movenet", progress=lambda d, t: calls.append((d, t)), max_frames=8)
    assert calls == [(i, 50) for i in range(1, 9)]
    assert (seq.width, seq.height) == (360, 640)  # original size, keypoints mapped back
    xs = np.concatenate([t.keypoints[..., 0][t.keypoints[..., 2] > 0] for t in seq.tracks])
    assert xs.max() > 200  # not left in the 135 px wide shrunk frame


@pytest.mark.shared_data
@pytest.mark.parametrize("video", ["pose2sim_cam01.mp4", "pose2sim_cam02.mp4"])
def test_tracks_on_the_real_multiperson_videos(shared_data, video):
    """Both Pose2Sim views (100 frames, 1088x1920): at 320x240 (181x320, the clip is portrait) the
    man and the woman in the foreground are found in every frame, each keeps one id (no fragment,
    no swap: the hip centre never jumps more than half a torso between frames); the third person,
    far in the background, is too small for MoveNet at this size (at 640x480 she is tracked too,
    see test_tracker)."""
    from gesturelets.skeletons.joints import to_canonical

    with open_source(shared_data / "videos" / video, resize=(320, 240)) as src:
        seq = extract_sequence(src, "movenet")
    assert (seq.width, seq.height, seq.fps) == (1088, 1920, 60.0)
    assert [t.id for t in seq.tracks] == [0, 1]
    for t in seq.tracks:
        assert (t.start, t.end) == (0, 100)
        c = to_canonical(t.keypoints, seq.joint_set)
        hip, neck = c[:, 14, :2], c[:, 1, :2]
        torso = np.nanmedian(np.linalg.norm(neck - hip, axis=1))
        step = np.linalg.norm(np.diff(hip, axis=0), axis=1)
        assert np.nanmax(step) < 0.5 * torso, (t.id, np.nanmax(step), torso)
        assert np.isfinite(hip).all(1).sum() >= 98


@pytest.mark.shared_data
@pytest.mark.slow
def test_one_track_per_person_at_640x480(shared_data):
    """Pose2Sim view 1 at 640x480 (361x640): MoveNet finds the third person far behind too, and
    gives the woman in front two slots from the first frame (OKS 0.96 on their common joints); the
    tracker keeps one track per person: three tracks, never two of them on one body."""
    from gesturelets.inference.tracker import keypoint_sigmas, oks_matrix

    with open_source(shared_data / "videos" / "pose2sim_cam01.mp4", resize=(640, 480)) as src:
        seq = extract_sequence(src, {"name": "movenet", "size": "640x480"})
    assert [t.id for t in seq.tracks] == [0, 1, 2]
    sigmas = keypoint_sigmas(seq.joint_set)
    for f in range(100):
        here = [t.keypoints[f - t.start] for t in seq.tracks if t.start <= f < t.end]
        here = [k for k in here if (k[:, 2] > 0).sum() >= 3]
        for i, a in enumerate(here):
            for b in here[i + 1:]:
                va, vb = a[:, 2] > 0, b[:, 2] > 0
                area = np.ptp(a[va, 0]) * np.ptp(a[va, 1])
                o = oks_matrix(a[None, :, :2].astype(float), va[None], np.array([area]), b[None, :, :2].astype(float),
                               vb[None], sigmas)[0, 0]
                assert o < 0.5, (f, o)


def test_extract_with_a_fisheye_calibration(tmp_path, capsys):
    cal = {"K": [[300.0, 0, 180], [0, 300.0, 320], [0, 0, 1]], "D": [0.05, -0.01, 0.0, 0.0], "size": [360, 640],
           "balance": 0.5}
    (tmp_path / "cal.json").write_text(json.dumps(cal))
    rc = cli.main(["extract", str(CLIP), "--fisheye", str(tmp_path / "cal.json"), "--max-frames", "6",
                   "--out", str(tmp_path / "f.json"), "--render", str(tmp_path / "f.png"), "--frame", "5"])
    assert rc == 0
    seq = read_skeleton_file(tmp_path / "f.json")
    assert (seq.width, seq.height) == (360, 640) and len(seq.tracks) in (2, 3)
    assert cv2.imread(str(tmp_path / "f.png")).shape == (640, 360, 3)
    (tmp_path / "bad.json").write_text(json.dumps({**cal, "D": [0.1]}))
    assert cli.main(["extract", str(CLIP), "--fisheye", str(tmp_path / "bad.json")]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "bad fisheye calibration" in err[0], err


class _Occluded(FrameSource):
    """The fixture clip with a grey board over the woman (lower right) in some frames."""

    def __init__(self, frames: set[int]):
        super().__init__(None)
        self.inner = open_source(CLIP)
        self.name = self.inner.name
        self.width, self.height, self.fps = self.inner.width, self.inner.height, self.inner.fps
        self.frame_count = self.inner.frame_count
        self.hide = frames

    def _frames(self):
        for f in self.inner:
            image = f.image
            if f.index in self.hide:
                image = image.copy()
                image[250:, 150:] = 127
            yield f.timestamp, image

    def _release(self):
        self.inner.close()


def test_a_person_hidden_for_a_moment_keeps_the_id_with_a_gap_in_the_track():
    with _Occluded(set(range(20, 28))) as src:
        seq = extract_sequence(src, "movenet")
    # ids 0 and 1 are the two people in front, a third track the one far behind (see above)
    assert [t.id for t in seq.tracks][:2] == [0, 1] and len(seq.tracks) <= 3
    front = seq.tracks[:2]
    woman = max(front, key=lambda t: np.nanmean(t.keypoints[..., 1]))
    man = min(front, key=lambda t: np.nanmean(t.keypoints[..., 1]))
    assert (woman.start, woman.end) == (0, 50) and (man.start, man.end) == (0, 50)
    seen = (woman.keypoints[..., 2] > 0).any(-1)
    assert np.flatnonzero(~seen).tolist() == list(range(20, 28))
    assert np.isnan(woman.keypoints[20:28, :, :2]).all() and (woman.keypoints[20:28, :, 2] == 0).all()
    assert (man.keypoints[..., 2] > 0).any(-1).all()


def test_render_puts_each_track_id_at_its_persons_head():
    """Two people side by side, the left one's arm reaching under the right one's head: each tag sits
    above its own head (it used to sit at the leftmost joint, over the neighbour)."""
    import numpy as np

    from gesturelets.inference.render import draw_skeletons, track_colour
    from gesturelets.skeletons.joints import get_joint_set

    js = get_joint_set("coco17")
    image = np.zeros((240, 320, 3), np.uint8)

    def person(head_x, reach_x):
        kp = np.zeros((js.size, 3), np.float32)
        kp[:, 0], kp[:, 1], kp[:, 2] = head_x, np.linspace(80, 220, js.size), 1.0
        kp[js.joints.index("nose")] = (head_x, 70, 1.0)
        kp[js.joints.index("l_wrist")] = (reach_x, 150, 1.0)
        return kp

    drawn = draw_skeletons(image, [(0, person(90, 30)), (1, person(230, 40))], "coco17")
    for track, head_x in ((0, 90), (1, 230)):
        tag = np.all(drawn == np.array(track_colour(track), np.uint8), axis=-1)
        tag[70:] = False  # the tag lies above the head; below it are the bones
        ys, xs = np.nonzero(tag)
        assert len(xs) > 20, track
        assert abs((xs.min() + xs.max()) / 2 - head_x) <= 3 and ys.max() < 70, (track, xs.min(), xs.max())
