"""check-providers: a provider run compared with the CPU's (the GPU check's logic, run here on CPU)."""
import json

import numpy as np
import pytest

from conftest import FIXTURES
from gesturelets.app.cli import main
from gesturelets.inference.provider_check import keypoint_deviation
from gesturelets.inference.types import Person


def _person(x0, shift=0.0, score=0.9):
    kp = np.zeros((17, 3), np.float32)
    kp[:, 0] = x0 + np.arange(17) + shift
    kp[:, 1] = 100.0
    kp[:, 2] = score
    return Person(keypoints=kp, box=(x0, 50.0, x0 + 40.0, 150.0), score=score)


def test_deviation_pairs_people_by_position_and_skips_unsure_joints():
    ref = [_person(0.0), _person(300.0)]
    other = [_person(300.0, shift=2.0), _person(0.0, shift=0.5)]      # other order, small shifts
    d, same = keypoint_deviation(ref, other)
    assert same and len(d) == 34
    assert np.allclose(sorted(set(np.round(d, 3))), [0.5, 2.0])
    d, same = keypoint_deviation(ref, [_person(0.0)])
    assert not same and len(d) == 17
    unsure = _person(0.0, shift=50.0, score=0.1)                      # below the score floor: not compared
    assert keypoint_deviation([_person(0.0)], [unsure])[0] == []


def test_cpu_against_cpu_agrees_exactly(capsys):
    rc = main(["check-providers", "--providers", "cpu", "--models", "movenet", "--frames", "3", "--warmup", "1",
               "--video", str(FIXTURES / "sports2d_4x3.mp4")])
    out, err = capsys.readouterr()
    assert rc == 0, err
    result = json.loads(out.strip().splitlines()[-1])
    row = result["models"]["movenet"]
    assert row["providers_in_use"] == ["cpu"] and row["passed"]
    assert row["joints_compared"] > 0 and row["deviation_px"]["max"] == 0.0 and row["same_people_count"] == 1.0
    assert row["fps"]["cpu"] > 0 and row["fps"]["device"] > 0


def test_a_provider_that_falls_back_fails_the_check(capsys):
    import onnxruntime as ort

    if "CUDAExecutionProvider" in ort.get_available_providers():
        pytest.skip("this onnxruntime has CUDA: no fallback to provoke")
    # without CUDA the session falls back to the CPU, which the check must call a failure
    rc = main(["check-providers", "--providers", "cuda", "--models", "movenet", "--frames", "2", "--warmup", "1",
               "--video", str(FIXTURES / "sports2d_4x3.mp4")])
    out, err = capsys.readouterr()
    result = json.loads(out.strip().splitlines()[-1])
    assert rc == 1 and not result["passed"]
    assert result["models"]["movenet"]["providers_in_use"][0] == "cpu"
    assert "NO" in out


def test_bad_provider_name_is_a_clear_error(capsys):
    rc = main(["check-providers", "--providers", "opencl", "--frames", "1"])
    assert rc == 2 and "--providers takes tensorrt, cuda, cpu" in capsys.readouterr().err
