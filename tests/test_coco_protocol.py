"""COCO's keypoint protocol in ``coco-eval``: every person the model finds and every joint with its
position and score; the live thresholds' output is the same people filtered (checked exactly here
for both shipped networks), and its AP is reported beside."""
import json

import cv2
import numpy as np
import pytest

from conftest import FIXTURES
from gesturelets.inference.evaluation import coco_evaluate, coco_predictions
from gesturelets.inference.models import load_pose_model
from gesturelets.inference.models.base import apply_thresholds
from gesturelets.inference.types import Person


@pytest.fixture(scope="module")
def frame():
    """Frame 30 of the shipped Sports2D clip (two people)."""
    cap = cv2.VideoCapture(str(FIXTURES / "sports2d_4x3.mp4"))
    for _ in range(31):
        ok, image = cap.read()
        assert ok
    cap.release()
    return image


def test_every_joint_is_written_with_its_score():
    kp = np.array([[10.0, 20.0, 0.9], [np.nan, np.nan, 0.0]] + [[1.0, 2.0, 0.05]] * 15, np.float32)
    (r,) = coco_predictions(7, [Person(kp, (0, 0, 10, 20), 0.3)], "coco17")
    assert r["image_id"] == 7 and r["score"] == pytest.approx(0.3)
    assert r["keypoints"][:6] == [10.0, 20.0, 0.9, 0.0, 0.0, 0.0]
    assert r["keypoints"][6:9] == [1.0, 2.0, 0.05]      # a low score keeps its position


def test_apply_thresholds():
    kp = np.array([[1.0, 1.0, 0.5], [2.0, 2.0, 0.05]] + [[3.0, 3.0, 0.3]] * 15, np.float32)
    people = [Person(kp, (0, 0, 4, 4), 0.5), Person(kp.copy(), (0, 0, 4, 4), 0.1)]
    kept = apply_thresholds(people, person_threshold=0.2, keypoint_threshold=0.1)
    assert len(kept) == 1 and kept[0].score == 0.5
    assert np.isnan(kept[0].keypoints[1, :2]).all() and kept[0].keypoints[1, 2] == 0.0
    assert not np.isnan(people[0].keypoints[1, 0])     # the input is left alone
    assert apply_thresholds(people) == people


@pytest.mark.parametrize("name", ["movenet", "openpose"])
def test_the_live_output_is_the_protocol_output_filtered(name, frame):
    model = load_pose_model(name)
    protocol = model.protocol_model()
    assert protocol.session is model.session                     # one network, two configs
    assert protocol.config.person_threshold == 0.0 and model.config.person_threshold > 0
    live = model(frame)
    derived = apply_thresholds(protocol(frame), **model.live_thresholds())
    assert len(live) == len(derived) == 2
    for a, b in zip(live, derived):
        assert a.score == b.score and a.box == b.box
        np.testing.assert_array_equal(a.keypoints, b.keypoints)
    if name == "movenet":
        assert len(protocol(frame)) == 6                          # every slot, however low


def test_protocol_and_live_ap_on_a_set_the_model_annotated(frame, tmp_path):
    """Ground truth = MoveNet's own joints for the two people on a shipped frame (every joint
    labelled): the protocol gives AP 1; the live output, with its joints under 0.1 written as
    (0, 0), can only lose OKS."""
    model = load_pose_model("movenet")
    cv2.imwrite(str(tmp_path / "frame.png"), frame)
    anns = []
    for p in model.protocol_model()(frame)[:2]:
        x0, y0, x1, y1 = p.box
        flat = [v for x, y, _ in p.keypoints.tolist() for v in (round(x, 2), round(y, 2), 2)]
        anns.append({"id": len(anns) + 1, "image_id": 1, "category_id": 1, "iscrowd": 0, "keypoints": flat,
                     "num_keypoints": 17, "bbox": [x0, y0, x1 - x0, y1 - y0], "area": (x1 - x0) * (y1 - y0)})
    (tmp_path / "ann.json").write_text(json.dumps({
        "images": [{"id": 1, "file_name": "frame.png", "width": frame.shape[1], "height": frame.shape[0]}],
        "annotations": anns, "categories": [{"id": 1, "name": "person", "keypoints": [], "skeleton": []}]}))
    result = coco_evaluate(model, tmp_path / "ann.json", tmp_path, verbose=False)
    assert result["AP"] == 1.0 and result["detections"] == 6
    assert result["live"]["detections"] == 2 and result["live"]["AP"] <= 1.0
