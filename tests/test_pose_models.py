"""The real pose networks on real images: keypoints land where the annotations say."""
import json

import cv2
import numpy as np
import pydantic
import pytest

from conftest import FIXTURES
from gesturelets.inference.evaluation import match_oks, oks, to_coco17
from gesturelets.inference.models import (
    POSE_MODEL_NAMES, MoveNetConfig, OpenPoseConfig, UnknownPoseModelError, load_pose_model, pose_model_config,
)
from gesturelets.inference.sessions import ExecutionConfig

COCO = "coco_keypoints/mmpose_coco_val2017"
CPU2 = ExecutionConfig(intra_op_threads=2)


@pytest.fixture(scope="module")
def models():
    return {"movenet": load_pose_model("movenet", CPU2), "openpose": load_pose_model("openpose", CPU2)}


@pytest.fixture(scope="module")
def fixture_frame():
    """Frame 30 of the shipped Sports2D clip: a man standing on a box (left), a woman walking (right)."""
    cap = cv2.VideoCapture(str(FIXTURES / "sports2d_4x3.mp4"))
    for _ in range(31):
        ok, frame = cap.read()
        assert ok
    cap.release()
    return frame


@pytest.fixture(scope="module")
def portrait_frame():
    """Frame 40 of the shipped portrait Pose2Sim clip (360x640): a man walking, a woman in front,
    and a third person standing far behind on the left edge (box checked by eye)."""
    cap = cv2.VideoCapture(str(FIXTURES / "pose2sim_multiperson.mp4"))
    for _ in range(41):
        ok, frame = cap.read()
        assert ok
    cap.release()
    return frame


@pytest.fixture(scope="module")
def coco(shared_data):
    root = shared_data / COCO
    gt = json.loads((root / "test_coco.json").read_text())
    images = [(im, cv2.imread(str(root / im["file_name"]))) for im in gt["images"]]
    return gt, images, root


def coco_oks(model, coco):
    gt, images = coco[:2]
    values = []
    for im, frame in images:
        people = model(frame)
        anns = [a for a in gt["annotations"] if a["image_id"] == im["id"]]
        values += match_oks([to_coco17(p.keypoints, model.joint_set) for p in people], anns)
    return np.array(values)


# Mean OKS of the best-matching prediction over the 12 annotated people; measured 0.78 (MoveNet)
# and 0.48 (OpenPose) at 320x240, 0.80 and 0.75 at 432x368. Bounds leave a margin for onnxruntime
# builds, not for a broken mapping: a half-frame offset or swapped axes gives < 0.1.
@pytest.mark.shared_data
@pytest.mark.parametrize("name,size,bound", [
    ("movenet", (320, 240), 0.70), ("openpose", (320, 240), 0.40),
    ("movenet", (432, 368), 0.72), ("openpose", (432, 368), 0.65),
])
def test_keypoints_match_coco_annotations(coco, name, size, bound):
    model = load_pose_model(name, CPU2, size=size, keypoint_threshold=0.0 if name == "movenet" else None)
    values = coco_oks(model, coco)
    assert len(values) == 12
    assert values.mean() >= bound, values.round(2)


@pytest.mark.shared_data
def test_single_person_image_is_precise(coco, models):
    """000000000785.jpg: one skier, all 17 joints labelled; both models get OKS >= 0.8."""
    gt, images = coco[:2]
    (im, frame), = [x for x in images if x[0]["id"] == 785]
    (ann,) = [a for a in gt["annotations"] if a["image_id"] == 785]
    for name, model in models.items():
        people = model(frame)
        assert people, name
        best = max(oks(to_coco17(p.keypoints, model.joint_set), np.array(ann["keypoints"]), ann["area"]) for p in people)
        assert best >= 0.8, (name, best)


def test_two_people_on_the_shipped_clip(models, fixture_frame):
    """Works without ../shared: both people found where they are (boxes checked by eye on the frame)."""
    man, woman = (170, 30, 235, 215), (405, 245, 465, 450)
    for name, model in models.items():
        people = model(fixture_frame)
        assert len(people) == 2, (name, [p.score for p in people])
        for truth in (man, woman):
            centre = np.array([(truth[0] + truth[2]) / 2, (truth[1] + truth[3]) / 2])
            p = min(people, key=lambda q: np.linalg.norm(np.nanmean(q.keypoints[:, :2], 0) - centre))
            x0, y0, x1, y1 = p.box
            assert abs(x0 - truth[0]) < 20 and abs(x1 - truth[2]) < 20, (name, p.box, truth)
            assert abs(y0 - truth[1]) < 25 and abs(y1 - truth[3]) < 25, (name, p.box, truth)


def test_the_two_networks_agree_on_joints(models, fixture_frame):
    """Independent networks put the shared COCO joints within a few pixels of each other."""
    mn = models["movenet"](fixture_frame)
    op = models["openpose"](fixture_frame)
    for p in mn:
        a = p.keypoints
        b = min((to_coco17(q.keypoints, "openpose18") for q in op),
                key=lambda k: np.nanmean(np.linalg.norm(k[:, :2] - a[:, :2], axis=1)))
        d = np.linalg.norm(a[:, :2] - b[:, :2], axis=1)
        height = p.box[3] - p.box[1]
        assert np.nanmedian(d) < 0.05 * height, (np.round(d, 1), height)


def test_output_contract(models, fixture_frame):
    for name, model in models.items():
        j = {"movenet": 17, "openpose": 18}[name]
        assert model.joint_set == {"movenet": "coco17", "openpose": "openpose18"}[name]
        assert model.size == (320, 240)
        for p in model(fixture_frame):
            assert p.keypoints.shape == (j, 3) and p.keypoints.dtype == np.float32
            missing = np.isnan(p.keypoints[:, 0])
            assert (p.keypoints[missing, 2] == 0).all() and np.isnan(p.keypoints[missing, 1]).all()
            assert (p.keypoints[~missing, 2] > 0).all()
            assert len(p.box) == 4 and p.box[0] <= p.box[2] and p.box[1] <= p.box[3]
            assert 0 < p.score


def test_letterbox_is_undone(models, fixture_frame):
    """The same frame at twice the size, or cropped (other padding), gives the same joints in its pixels."""
    big = cv2.resize(fixture_frame, None, fx=2, fy=2, interpolation=cv2.INTER_CUBIC)
    crop = np.ascontiguousarray(fixture_frame[:, 80:])     # 560x480: same scale, letterboxed sideways
    for model in models.values():
        ref = sorted(model(fixture_frame), key=lambda p: p.box[0])
        for img, scale, shift in ((big, 2.0, 0), (crop, 1.0, 80)):
            got = sorted(model(img), key=lambda p: p.box[0])
            assert len(got) == len(ref)
            for p, q in zip(ref, got):
                ok = (p.keypoints[:, 2] > 0.3) & (q.keypoints[:, 2] > 0.3)
                assert ok.sum() >= 8
                d = np.linalg.norm(p.keypoints[ok, :2] * scale - (q.keypoints[ok, :2] + (shift, 0)), axis=1)
                assert np.median(d) < 4 * scale, (model.name, d.round(1))


@pytest.mark.parametrize("kind", ["black", "grey", "noise"])
def test_no_people_gives_empty_list(models, kind):
    rng = np.random.default_rng(0)
    frame = {"black": np.zeros((480, 640, 3), np.uint8), "grey": np.full((240, 320, 3), 128, np.uint8),
             "noise": rng.integers(0, 256, (480, 640, 3), dtype=np.uint8)}[kind]
    for model in models.values():
        assert model(frame) == []


def test_zero_size_frame_is_a_clear_error(models):
    for model in models.values():
        with pytest.raises(ValueError, match="empty frame"):
            model(np.zeros((0, 640, 3), np.uint8))


def test_unknown_model_name_lists_known_ones():
    with pytest.raises(UnknownPoseModelError, match="unknown pose model 'posenet'.*movenet, openpose"):
        load_pose_model("posenet")
    with pytest.raises(ValueError):
        pose_model_config({"name": "yolo"})
    assert POSE_MODEL_NAMES == ("movenet", "openpose", "yolo-pose")


def test_configs_are_a_discriminated_union():
    c = pose_model_config({"name": "openpose", "size": "432x368"})
    assert isinstance(c, OpenPoseConfig) and c.size == (432, 368) and c.person_threshold == 0.4
    c = pose_model_config("movenet", size=(256, 192))
    assert isinstance(c, MoveNetConfig) and c.size == (256, 192)
    assert isinstance(pose_model_config(None), MoveNetConfig)
    with pytest.raises(pydantic.ValidationError):
        pose_model_config({"name": "movenet", "size": "0x240"})
    with pytest.raises(pydantic.ValidationError):
        pose_model_config({"name": "movenet", "upsample": 4})     # an OpenPose-only field


def test_movenet_tensor_is_a_multiple_of_32(models, fixture_frame):
    x, lb = models["movenet"].preprocess(fixture_frame)
    assert x.dtype == np.int32 and x.shape == (1, 256, 320, 3)
    x, lb = models["openpose"].preprocess(fixture_frame)
    assert x.dtype == np.float32 and x.shape == (1, 240, 320, 3)
    # BGR for OpenPose, RGB for MoveNet
    assert np.allclose(models["movenet"].preprocess(fixture_frame)[0][0, 8:-8, :, ::-1], x[0], atol=0)


def test_a_portrait_frame_is_processed_portrait(models, portrait_frame):
    """320x240 names the long and the short side: the 360x640 frame is shrunk to 180x320 (not to
    135x240 as a landscape box would), and at that size both networks find the person far behind
    (about 45x160 px in the frame), whom the landscape box lost."""
    behind = (0, 93, 46, 252)
    for name, model in models.items():
        x, lb = model.preprocess(portrait_frame)
        assert (lb.resized_width, lb.resized_height) == (180, 320), name
        assert x.shape[1:3] == (320, 192), name
        people = model(portrait_frame)
        assert len(people) == 3, (name, [p.box for p in people])
        far = min(people, key=lambda p: p.box[0])
        assert np.allclose(far.box, behind, atol=20), (name, far.box)


def test_warm_up_runs_each_orientation_a_free_size_network_sees():
    """The shipped networks take any input size, so a portrait frame is a new input shape: the
    warm-up runs one landscape and one portrait frame through the model itself."""
    model = load_pose_model("movenet", CPU2)
    shapes = []
    infer = model.infer
    model.infer = lambda tensor: shapes.append(tensor.shape) or infer(tensor)
    model.warm_up()
    assert shapes == [(1, 256, 320, 3), (1, 320, 256, 3)]


def test_the_size_names_the_long_and_the_short_side():
    assert pose_model_config("movenet", size="240x320").size == (320, 240)
    assert pose_model_config({"name": "openpose", "size": (368, 432)}).size == (432, 368)


@pytest.mark.shared_data
def test_portrait_crops_of_coco_images(coco, tmp_path):
    """Portrait windows (3:4, full height) cut from the COCO images around each annotated person,
    the people beside them cut by the edges as in a crowded portrait frame (22 people in 10
    images). MoveNet at 320x240 processes them portrait: AP 0.563 by COCO's protocol (0.510 when
    they were fitted into a landscape box), and the people standing whole in a window get a better OKS
    than in the landscape image they came from (0.83 against 0.75: 3/4 of their pixels instead of
    1/2)."""
    from portrait_crops import build, crop_annotation, windows
    from gesturelets.inference.evaluation import coco_evaluate

    root = coco[2]
    ann = build(root / "test_coco.json", root, tmp_path)
    model = load_pose_model("movenet", CPU2)
    result = coco_evaluate(model, ann, tmp_path, verbose=False)
    assert result["images"] == 10 and result["AP"] >= 0.54, result
    gt, images = coco[:2]
    protocol = model.protocol_model()
    whole_landscape, whole_portrait = [], []
    for im, frame in images:
        landscape = [p.keypoints for p in protocol(frame)]
        for x0, x1 in windows(im, gt["annotations"]):
            portrait = [p.keypoints for p in protocol(np.ascontiguousarray(frame[:, x0:x1]))]
            for a in gt["annotations"]:
                bx, _, bw, _ = a["bbox"]
                if a["image_id"] != im["id"] or not a["num_keypoints"] or bx < x0 or bx + bw > x1:
                    continue
                c = crop_annotation(a, x0, x1, im["height"])
                whole_landscape.append(max(oks(p, np.array(a["keypoints"]), a["area"]) for p in landscape))
                whole_portrait.append(max(oks(p, np.array(c["keypoints"]), c["area"]) for p in portrait))
    assert len(whole_portrait) == 13
    assert np.mean(whole_portrait) >= np.mean(whole_landscape), (whole_portrait, whole_landscape)
