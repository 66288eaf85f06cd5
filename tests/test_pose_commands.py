"""The pose CLI: coco-eval, bench, convert-models (the output check on real files)."""
import json

import numpy as np
import pytest

from conftest import FIXTURES
from gesturelets.app.cli import main
from gesturelets.inference import convert

COCO = "coco_keypoints/mmpose_coco_val2017"


def run(capsys, *argv):
    rc = main(list(argv))
    out, err = capsys.readouterr()
    return rc, out, err


@pytest.mark.shared_data
def test_coco_eval_movenet(shared_data, capsys):
    root = shared_data / COCO
    rc, out, err = run(capsys, "coco-eval", "--annotations", str(root / "test_coco.json"), "--images", str(root),
                       "--model", "movenet", "--size", "320x240")
    assert rc == 0, err
    assert "Average Precision" in out            # COCOeval's own table first
    result = json.loads(out.strip().splitlines()[-1])
    assert list(result)[:5] == ["AP", "AP50", "AR", "model", "size"]
    assert result["model"] == "movenet" and result["size"] == "320x240" and result["images"] == 4
    assert result["AP"] >= 0.5 and result["AR"] >= 0.5, result   # measured 0.617 / 0.633
    # COCO's protocol: all six of MoveNet's people per image; live: those scoring 0.2 or more
    # (one per annotated person here, so the same AP)
    assert result["detections"] == 24
    live = result["live"]
    assert (live["person_threshold"], live["keypoint_threshold"]) == (0.2, 0.1)
    assert live["detections"] == 12 and live["AP"] >= 0.5, live


@pytest.mark.shared_data
def test_coco_eval_openpose_converts_to_coco17(shared_data, capsys):
    root = shared_data / COCO
    rc, out, err = run(capsys, "coco-eval", "--annotations", str(root / "test_coco.json"), "--images", str(root),
                       "--model", "openpose", "--size", "432x368")
    assert rc == 0, err
    result = json.loads(out.strip().splitlines()[-1])
    assert result["model"] == "openpose" and result["AP"] >= 0.4, result   # measured 0.56
    # the protocol keeps the people under OpenPose's score threshold (0.4), the live output not
    assert result["live"]["person_threshold"] == 0.4 and "keypoint_threshold" not in result["live"]
    assert result["detections"] >= result["live"]["detections"]


def test_coco_eval_bad_input(tmp_path, capsys):
    ann = tmp_path / "ann.json"
    rc, out, err = run(capsys, "coco-eval", "--annotations", str(ann), "--images", str(tmp_path))
    assert rc == 2 and "annotation file not found" in err and len(err.strip().splitlines()) == 1
    ann.write_text("{not json")
    rc, out, err = run(capsys, "coco-eval", "--annotations", str(ann), "--images", str(tmp_path))
    assert rc == 2 and "not a COCO keypoint annotation file" in err and len(err.strip().splitlines()) == 1
    ann.write_text(json.dumps({"images": [{"id": 1, "file_name": "gone.jpg", "width": 10, "height": 10}],
                               "annotations": [], "categories": [{"id": 1, "name": "person"}]}))
    rc, out, err = run(capsys, "coco-eval", "--annotations", str(ann), "--images", str(tmp_path))
    assert rc == 2 and "gone.jpg" in err
    rc, out, err = run(capsys, "coco-eval", "--annotations", str(ann), "--images", str(tmp_path), "--model", "posenet")
    assert rc == 2 and "unknown pose model 'posenet'" in err
    rc, out, err = run(capsys, "coco-eval", "--annotations", str(ann), "--images", str(tmp_path), "--size", "4x4")
    assert rc == 2 and "size" in err and "Traceback" not in err


def test_bench_interleaves_models_and_reports_json(capsys):
    rc, out, err = run(capsys, "bench", "--models", "movenet,openpose", "--size", "320x240",
                       "--video", str(FIXTURES / "sports2d_4x3.mp4"), "--frames", "4", "--warmup", "1")
    assert rc == 0, err
    lines = out.strip().splitlines()
    assert "speed ratio movenet/openpose" in out
    result = json.loads(lines[-1])
    assert result["frames"] == 4 and result["frame"] == "640x480"
    for name, tensor in (("movenet", "320x256"), ("openpose", "320x240")):
        r = result["models"][name]
        assert r["tensor"] == tensor and r["fps"] > 0 and r["people"] > 0
        for stage in ("decode", "preprocess", "network", "postprocess", "tracking", "total"):
            assert set(r["ms"][stage]) == {"mean", "p50", "p95"}
        assert r["ms"]["total"]["mean"] >= r["ms"]["network"]["mean"]
        # decoding is done once per frame and charged to every model
    assert result["models"]["movenet"]["ms"]["decode"] == result["models"]["openpose"]["ms"]["decode"]
    ratio = result["ratio"]["movenet/openpose"]
    assert ratio == pytest.approx(result["models"]["movenet"]["fps"] / result["models"]["openpose"]["fps"], rel=0.02)


def test_bench_one_model_at_two_sizes(capsys):
    rc, out, err = run(capsys, "bench", "--models", "movenet,movenet@256x192", "--frames", "2", "--warmup", "0",
                       "--video", str(FIXTURES / "sports2d_4x3.mp4"))
    assert rc == 0, err
    result = json.loads(out.strip().splitlines()[-1])
    assert result["models"]["movenet@256x192"]["tensor"] == "256x192"
    assert "movenet/movenet@256x192" in result["ratio"]


def test_bench_bad_input(tmp_path, capsys):
    rc, out, err = run(capsys, "bench", "--video", str(tmp_path / "none.mp4"), "--frames", "1")
    assert rc == 2 and "video not found" in err
    rc, out, err = run(capsys, "bench", "--models", "movenet,yolo", "--frames", "1")
    assert rc == 2 and "unknown pose model 'yolo'" in err
    bad = tmp_path / "bad.mp4"
    bad.write_bytes(b"\x00" * 1000)
    rc, out, err = run(capsys, "bench", "--video", str(bad), "--frames", "1", "--models", "movenet")
    assert rc == 2 and "bad.mp4" in err


# --- convert-models: the output check --------------------------------------------------------

def _largest_float_initializer(buf: bytes) -> tuple[int, int]:
    """(offset, length) of the largest float32 raw_data in an ONNX file (minimal protobuf walk)."""
    def varint(i):
        v = s = 0
        while True:
            b = buf[i]
            v |= (b & 0x7F) << s
            i += 1
            s += 7
            if b < 0x80:
                return v, i

    def fields(start, end):
        i = start
        while i < end:
            key, i = varint(i)
            field, wire = key >> 3, key & 7
            if wire == 0:
                v, i = varint(i)
                yield field, wire, v, None
            elif wire == 2:
                n, i = varint(i)
                yield field, wire, i, i + n
                i += n
            elif wire == 1:
                i += 8
            elif wire == 5:
                i += 4
            else:
                raise ValueError("unexpected wire type")

    best = (0, 0)
    for f, w, a, b in fields(0, len(buf)):
        if f == 7 and w == 2:                                    # ModelProto.graph
            for g, gw, ga, gb in fields(a, b):
                if g == 5 and gw == 2:                           # GraphProto.initializer
                    dtype, raw = None, None
                    for t, tw, ta, tb in fields(ga, gb):
                        if t == 2 and tw == 0:
                            dtype = ta                           # TensorProto.data_type
                        elif t == 9 and tw == 2:
                            raw = (ta, tb - ta)                  # TensorProto.raw_data
                    if dtype == 1 and raw and raw[1] > best[1]:
                        best = raw
    return best


@pytest.mark.parametrize("name", ["movenet", "openpose"])
def test_output_check_accepts_the_same_model_and_rejects_a_perturbed_one(name, tmp_path):
    shipped = convert.SHIPPED[name]
    same = convert.check_against_shipped(name, shipped)
    assert same["ok"] and same["max_abs_diff"] == 0.0
    buf = bytearray(shipped.read_bytes())
    off, n = _largest_float_initializer(bytes(buf))
    assert n > 100_000
    w = np.frombuffer(buf, dtype="<f4", count=n // 4, offset=off).copy()
    buf[off:off + n] = (w * 1.05).astype("<f4").tobytes()   # 5 % on one weight tensor
    bad = tmp_path / shipped.name
    bad.write_bytes(bytes(buf))
    result = convert.check_against_shipped(name, bad)
    assert not result["ok"] and result["max_abs_diff"] > convert.TOLERANCE, result


def test_output_check_rejects_a_different_network():
    r = convert.compare_onnx_outputs(convert.SHIPPED["openpose"], convert.SHIPPED["openpose"],
                                     convert.fixed_input("openpose"))
    assert r["ok"]
    with pytest.raises(Exception):
        convert.compare_onnx_outputs(convert.SHIPPED["movenet"], convert.SHIPPED["openpose"],
                                     convert.fixed_input("movenet"))


def test_convert_models_unknown_name(capsys, tmp_path):
    rc, out, err = run(capsys, "convert-models", "--models", "posenet", "--out", str(tmp_path))
    assert rc == 2 and "convertible: movenet, openpose" in err


def test_tfjs_attribute_fill_in(tmp_path):
    """The TArgs / op-default fill-in on a tiny tfjs graph (needs the optional `convert` extra)."""
    pytest.importorskip("tensorflow")
    from gesturelets.inference import _tfconvert

    src = tmp_path / "model.json"
    src.write_text(json.dumps({"modelTopology": {"node": [
        {"name": "c", "op": "_FusedConv2D", "input": ["x", "w", "b"], "attr": {"T": {"type": "DT_FLOAT"}}},
        {"name": "k", "op": "TopKV2", "input": ["c", "n"], "attr": {"T": {"type": "DT_FLOAT"}}},
    ]}}))
    dst = tmp_path / "fixed.json"
    assert _tfconvert.fix_tfjs_json(src, dst) > 0
    nodes = {n["name"]: n for n in json.loads(dst.read_text())["modelTopology"]["node"]}
    assert nodes["c"]["attr"]["TArgs"] == {"list": {"type": ["DT_FLOAT"]}}
    assert nodes["k"]["attr"]["index_type"] == {"type": "DT_INT32"}


def test_convert_models_without_the_converters_says_what_to_install(capsys, tmp_path):
    import importlib.util

    if importlib.util.find_spec("tensorflow") and importlib.util.find_spec("tf2onnx"):
        pytest.skip("the convert extra is installed here")
    rc, out, err = run(capsys, "convert-models", "--models", "openpose", "--out", str(tmp_path))
    assert rc == 2 and "gesturelets[convert]" in err and len(err.strip().splitlines()) == 1
