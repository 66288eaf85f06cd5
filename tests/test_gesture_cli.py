"""The gesture commands end to end, in process (cli.main), on small synthetic data."""
import json
import subprocess
import sys

import pytest

from gesturelets.app.cli import main


def _run(capsys, *argv):
    code = main(list(argv))
    out, err = capsys.readouterr()
    return code, out, err


def _last_json(out: str) -> dict:
    return json.loads(out.strip().splitlines()[-1])


@pytest.fixture(scope="module")
def workdir(tmp_path_factory):
    return tmp_path_factory.mktemp("gest")


@pytest.fixture(scope="module")
def synth(workdir):
    assert main(["synth", "--out", str(workdir / "syn"), "--per-class", "4", "--streams", "1", "--seed", "5",
                 "--labels", "waving,clapping,neutral,walking"]) == 0
    return workdir / "syn"


@pytest.fixture(scope="module")
def model_dir(synth, workdir):
    out = workdir / "model"
    assert main(["train", str(synth / "clips"), "--out", str(out), "--codebook", "40", "--variant", "neutral",
                 "--alpha", "2.0"]) == 0
    return out


def test_synth_files(synth):
    clips = sorted((synth / "clips").glob("*.json"))
    assert len(clips) == 16 and len(list((synth / "streams").glob("*.json"))) == 1
    assert any(p.name.startswith("other-walking") for p in clips)


def test_train_writes_self_describing_model(model_dir):
    doc = json.loads((model_dir / "model.json").read_text())
    assert doc["labels"] == ["clapping", "waving", "neutral"]
    assert doc["params"]["alpha"] == 2.0 and doc["params"]["codebook_size"] == 40
    assert doc["training"]["examples"] == 16


def test_detect(capsys, model_dir, synth, workdir):
    out_file = workdir / "events.json"
    code, out, err = _run(capsys, "detect", "--model", str(model_dir), str(synth / "streams" / "stream_0000.json"),
                          "--out", str(out_file))
    assert code == 0
    doc = _last_json(out)
    assert doc == json.loads(out_file.read_text())
    for e in doc["events"]:
        assert set(e) == {"track", "label", "start", "end", "emitted", "score", "probability"}
        assert e["label"] in ("clapping", "waving") and e["start"] < e["end"] <= e["emitted"] + 1


def test_evaluate_both_protocols(capsys, model_dir, synth, workdir):
    code, out, _ = _run(capsys, "evaluate", "--model", str(model_dir), str(synth / "clips"),
                        "--protocol", "recognition")
    assert code == 0
    res = _last_json(out)
    assert 0 <= res["accuracy"] <= 1 and res["confusion"]["labels"] == ["clapping", "waving", "neutral"]
    code, out, _ = _run(capsys, "evaluate", "--model", str(model_dir), str(synth / "clips"),
                        "--protocol", "streams", "--repeats", "2", "--seed", "1", "--plots", str(workdir / "pies"))
    assert code == 0
    res = _last_json(out)
    assert set(res["per_class"]) == {"clapping", "waving"}
    r = res["per_class"]["waving"]
    assert sum(r[k] for k in ("tpr", "uer", "usr", "fr", "dr")) == pytest.approx(1.0, abs=1e-3)
    assert sum(r[k] for k in ("tnr", "oer", "osr", "mr", "ir")) == pytest.approx(1.0, abs=1e-3)
    assert "tpr" in out and "|" in out  # the Annex-1 table
    e = res["events"]["waving"]
    assert e["recall"] == pytest.approx(e["correct"] / (e["correct"] + e["missed"]), abs=1e-4)
    assert f"{e['correct']}/{e['correct'] + e['missed']}" in out  # gestures with an event, of all
    assert sorted(p.name for p in (workdir / "pies").glob("*.png")) == ["pie_clapping.png", "pie_waving.png"]
    # the continuous stream as recorded: one track, every frame of it, no repeats
    code, out, _ = _run(capsys, "evaluate", "--model", str(model_dir), str(synth / "streams"),
                        "--protocol", "continuous")
    assert code == 0
    res = _last_json(out)
    assert res["protocol"] == "continuous" and res["tracks"] == 1 and "repeats" not in res
    assert set(res["per_class"]) <= {"clapping", "waving"} and res["per_class"]
    assert "1 tracks as recorded" in out


def test_errors(capsys, synth, model_dir, workdir):
    code, _, err = _run(capsys, "train", str(synth / "clips"), "--out", str(workdir / "x"), "--labels", "dancing")
    assert code == 2 and "dancing" in err
    code, _, err = _run(capsys, "detect", "--model", str(synth), str(synth / "streams" / "stream_0000.json"))
    assert code == 2 and "not a gesturelets model" in err
    code, _, err = _run(capsys, "train", str(workdir / "missing"), "--out", str(workdir / "y"))
    assert code == 2
    code, _, err = _run(capsys, "search", str(synth / "clips"), "--grid", "zeta=1")
    assert code == 2 and "zeta" in err


def test_search(capsys, synth):
    code, out, _ = _run(capsys, "search", str(synth / "clips"), "--grid", "alpha=1,3", "--codebook", "30",
                        "--folds", "2", "--jobs", "1")
    assert code == 0
    res = _last_json(out)
    assert res["best_params"]["alpha"] in (1.0, 3.0) and 0 <= res["best_score"] <= 1


def test_bench_detector_small(capsys):
    code, out, _ = _run(capsys, "bench-detector", "--codebook", "100", "--people", "1,3", "--frames", "40",
                        "--per-class", "2", "--train-sizes", "3000")
    assert code == 0
    res = _last_json(out)
    assert res["us_per_person_frame"] > 0 and set(res["us_per_person_frame_by_people"]) == {"1", "3"}
    assert set(res["online_to_batch_ratio_by_people"]) == {"1", "3"} and res["online_to_batch_ratio_by_people"]["1"] > 0
    # and one person seen from up close (no hips or legs: the fall-backs' path)
    assert res["us_per_person_frame_close_up"] > 0 and res["online_to_batch_ratio_close_up"] > 0
    assert res["train_s"]["3000"] > 0


def test_console_script_detect_default_model(synth):
    from gesturelets.recognition.model_io import default_model_dir

    if not (default_model_dir() / "model.json").exists():
        pytest.skip("default model not built yet")
    p = subprocess.run([sys.executable, "-m", "gesturelets.app.cli", "detect",
                        str(synth / "streams" / "stream_0000.json")], capture_output=True, text=True, timeout=300)
    assert p.returncode == 0, p.stderr
    assert "events" in json.loads(p.stdout.strip().splitlines()[-1])


def test_train_with_negatives(capsys, synth, workdir):
    """--negatives: a recording's time outside the target segments (here a synthetic stream; its
    gestures are targets) becomes neutral examples; with a budget and a mining round the model says
    what each did; the progress goes to stderr with the elapsed time."""
    out = workdir / "negmodel"
    code, stdout, err = _run(capsys, "train", str(synth / "clips"), "--out", str(out), "--codebook", "40",
                             "--negatives", str(synth / "streams"), "--max-false-per-minute", "2",
                             "--hard-negative-rounds", "1", "--fps", "15")
    assert code == 0, err
    assert "train: 100%" in err and " s)" in err
    doc = json.loads((out / "model.json").read_text())
    tr = doc["training"]
    assert tr["negatives"]["from_negative_data"] == 1 and tr["negatives"]["chunks"] > 0
    assert tr["hard_negative_mining"]["rounds"] == 1 and doc["params"]["fps"] == 15.0
    assert set(tr["false_alarm_budget"]["multipliers"]) == set(doc["labels"])
    code, _, err = _run(capsys, "train", str(synth / "clips"), "--out", str(workdir / "bad"), "--codebook", "40",
                        "--max-false-per-minute", "1")
    assert code != 0 and "negative time" in err
