"""The optional YOLO11 pose plugin: its pre- and post-processing on synthetic network outputs (no
torch, no weights needed), the error that says how to build the file and under which licence, and,
where a user-built file exists (``gesturelets convert-models --yolo``), the real network on the
shipped clips."""
import cv2
import numpy as np
import pytest

from conftest import FIXTURES
from gesturelets.app.cli import main
from gesturelets.inference import convert
from gesturelets.inference.geometry import plan_letterbox
from gesturelets.inference.models import PoseWeightsError, load_pose_model, pose_model_config
from gesturelets.inference.models.base import apply_thresholds
from gesturelets.inference.models.yolo import YoloPoseConfig, default_weights, nms, postprocess, preprocess


def frame_of(clip: str, index: int) -> np.ndarray:
    cap = cv2.VideoCapture(str(FIXTURES / clip))
    for _ in range(index + 1):
        ok, frame = cap.read()
        assert ok
    cap.release()
    return frame


def anchor(box, score, joints, joint_score=0.9):
    """One anchor's 56 values: box (cx, cy, w, h) in tensor pixels, score, 17 x (x, y, score)."""
    x0, y0, x1, y1 = box
    kp = np.column_stack([joints, np.full(17, joint_score)])
    return np.concatenate([[(x0 + x1) / 2, (y0 + y1) / 2, x1 - x0, y1 - y0, score], kp.reshape(-1)])


def body(x0, y0, x1, y1):
    """17 joints spread over a box (any layout will do for the plumbing)."""
    t = np.linspace(0, 1, 17)
    return np.column_stack([x0 + (x1 - x0) * t, y0 + (y1 - y0) * t])


def test_preprocess_is_ultralytics_letterbox_in_rgb_nchw():
    frame = np.zeros((640, 360, 3), np.uint8)
    frame[..., 0] = 255                               # blue in BGR
    x, lb = preprocess(frame, (320, 240))             # portrait frame: the box turns
    assert x.dtype == np.float32 and x.shape == (1, 3, 320, 192)
    assert (lb.resized_width, lb.resized_height, lb.pad_x, lb.pad_y) == (180, 320, 6, 0)
    inside = x[0, :, :, 6:186]
    assert np.allclose(inside[2], 1.0) and np.allclose(inside[:2], 0.0)     # channel 2 = blue: RGB order
    assert np.allclose(x[0, :, :, :6], 114 / 255) and np.allclose(x[0, :, :, 186:], 114 / 255)


def test_postprocess_suppresses_overlaps_and_maps_back_to_the_frame():
    lb = plan_letterbox(640, 480, (320, 240), 32)      # 320x240 in a 320x256 tensor, 8 px bands
    a = (40, 40, 120, 230)
    rows = [anchor(a, 0.9, body(*a)),
            anchor((42, 38, 121, 232), 0.8, body(*a) + 1.0),      # the same person again (IoU 0.95)
            anchor((200, 60, 260, 200), 0.6, body(200, 60, 260, 200), 0.05),
            anchor((10, 10, 30, 30), 0.1, body(10, 10, 30, 30))]   # below the person threshold
    out = np.stack(rows, axis=1)[None]                 # [1, 56, 4]
    people = postprocess(out, lb)
    assert [round(p.score, 2) for p in people] == [0.9, 0.6]
    first, second = people
    assert np.allclose(first.box, (80, 64, 240, 444))   # (x * 2, (y - 8) * 2)
    np.testing.assert_allclose(first.keypoints[:, :2], (body(*a) - (0, 8)) * 2, atol=1e-4)
    assert (first.keypoints[:, 2] == np.float32(0.9)).all()
    assert np.isnan(second.keypoints[:, :2]).all() and (second.keypoints[:, 2] == 0).all()   # joints under 0.1
    # the protocol keeps all joints and people down to 0.001, and the live output is that, filtered
    everyone = postprocess(out, lb, person_threshold=0.001, keypoint_threshold=0.0)
    assert len(everyone) == 3 and not np.isnan(everyone[1].keypoints).any()
    live = apply_thresholds(everyone, person_threshold=0.25, keypoint_threshold=0.1)
    assert [p.score for p in live] == [p.score for p in people]
    assert postprocess(out[:, :, 3:], lb) == []
    with pytest.raises(ValueError, match="56"):
        postprocess(np.zeros((1, 57, 3)), lb)


def test_nms():
    boxes = np.array([[0, 0, 10, 10], [1, 1, 11, 11], [20, 20, 30, 30], [0, 0, 10, 10]], float)
    scores = np.array([0.5, 0.9, 0.7, 0.4])
    assert nms(boxes, scores, 0.5, 10).tolist() == [1, 2]
    assert nms(boxes, scores, 0.99, 10).tolist() == [1, 2, 0]     # identical boxes still suppress each other
    assert nms(boxes, scores, 0.5, 1).tolist() == [1]
    assert nms(np.zeros((0, 4)), np.zeros(0), 0.5, 5).tolist() == []


def test_config():
    c = pose_model_config("yolo-pose", size="240x320")
    assert isinstance(c, YoloPoseConfig) and c.size == (320, 240)
    assert (c.person_threshold, c.iou_threshold) == (0.25, 0.7)
    assert YoloPoseConfig.protocol == {"person_threshold": 0.001, "keypoint_threshold": 0.0}


def test_a_missing_file_says_how_to_build_it_and_under_which_licence(tmp_path, capsys, monkeypatch):
    with pytest.raises(PoseWeightsError) as e:
        load_pose_model("yolo-pose", weights=str(tmp_path / "none.onnx"))
    message = str(e.value)
    assert "none.onnx" in message and "convert-models --yolo" in message and "AGPL-3.0" in message
    # by default the file is looked for in the data folder; the CLI says the same in one line
    monkeypatch.setenv("GESTURE_DATA_DIR", str(tmp_path))
    assert default_weights() == tmp_path / "pose-models" / "yolo11n-pose.onnx"
    (tmp_path / "a.json").write_text('{"images": [], "annotations": [], "categories": []}')
    rc = main(["coco-eval", "--annotations", str(tmp_path / "a.json"), "--images", str(tmp_path),
               "--model", "yolo-pose"])
    err = capsys.readouterr().err.strip().splitlines()
    assert rc == 2 and len(err) == 1 and "convert-models --yolo" in err[0] and "AGPL-3.0" in err[0]


def test_the_licence_is_stated_where_the_user_chooses_the_model(capsys):
    with pytest.raises(SystemExit):
        main(["convert-models", "--help"])
    help_text = " ".join(capsys.readouterr().out.split())
    assert "AGPL-3.0" in help_text and "--yolo" in help_text
    with pytest.raises(SystemExit):
        main(["extract", "--help"])
    assert "yolo-pose" in capsys.readouterr().out


def test_building_without_the_exporters_says_what_to_install(tmp_path, capsys):
    r = __import__("subprocess").run([__import__("sys").executable, "-c", "import torch, ultralytics"],
                                     capture_output=True)
    if r.returncode == 0:
        pytest.skip("torch and ultralytics are installed here")
    assert main(["convert-models", "--yolo", "--out", str(tmp_path)]) == 2
    captured = capsys.readouterr()
    assert "AGPL-3.0" in captured.err                      # said before anything is built
    assert "gesturelets[yolo]" in captured.err and "CPU" in captured.err
    assert not list(tmp_path.iterdir())
    with pytest.raises(convert.ConversionError, match="torch"):
        convert.build_yolo(tmp_path / "y.onnx")


@pytest.fixture(scope="module")
def yolo():
    path = default_weights()
    if not path.is_file():
        pytest.skip(f"no user-built YOLO file at {path} (build it with gesturelets convert-models --yolo)")
    return load_pose_model("yolo-pose")


def test_user_built_file_finds_the_people_on_the_shipped_clips(yolo):
    frame = frame_of("sports2d_4x3.mp4", 30)
    found = yolo(frame)
    people = [p for p in found if p.score >= 0.3]
    assert len(people) == 2, [(p.score, p.box) for p in found]
    # beside the two people, at most a weak guess: the tree trunk on the right edge scores 0.26
    assert all(p.score < 0.3 and p.box[0] > 600 for p in found if p.score < 0.3)
    movenet = load_pose_model("movenet")(frame)
    for p in movenet:
        q = min(people, key=lambda q: np.nanmean(np.linalg.norm(q.keypoints[:, :2] - p.keypoints[:, :2], axis=1)))
        d = np.linalg.norm(p.keypoints[:, :2] - q.keypoints[:, :2], axis=1)
        assert np.nanmedian(d) < 0.05 * (p.box[3] - p.box[1]), d.round(1)
    portrait = frame_of("pose2sim_multiperson.mp4", 40)
    x, _ = yolo.preprocess(portrait)
    assert x.shape == (1, 3, 320, 192)
    assert len(yolo(portrait)) == 3
    assert yolo(np.zeros((480, 640, 3), np.uint8)) == []
