"""Model folders and archives: round trip, validation of corrupt/foreign input, default model."""
import io
import json
from pathlib import Path
import zipfile

import numpy as np
import pytest

from gesturelets.recognition.model_io import (GestureModel, ModelFormatError, default_model_dir,
                                              export_model_archive, import_model_archive, load_default_model,
                                              load_model, save_model)
from gesturelets.recognition.synthetic import generate_clips
from gesturelets.recognition.training import train_model


@pytest.fixture(scope="module")
def model():
    clips = generate_clips(5, seed=31, labels=["waving", "clapping", "neutral", "other:walking"])
    return train_model(clips, {"codebook_size": 40}, name="tiny")


@pytest.fixture()
def saved(model, tmp_path):
    return save_model(model, tmp_path / "m")


def test_train_model_summary(model):
    assert model.labels == ["clapping", "waving", "neutral"]  # other:walking is folded into neutral
    assert model.joint_set == "coco17"
    t = model.training
    assert t["examples"] == 20 and t["per_label"]["other:walking"] == 5 and t["sources"] == ["synthetic"]
    assert model.params["codebook_size"] == 40


def test_round_trip(model, saved):
    doc = json.loads((saved / "model.json").read_text())
    assert doc["format"] == "gesturelets-model/1" and doc["labels"] == model.labels
    assert doc["params"]["alpha"] == model.estimator.alpha and doc["training"]["examples"] == 20
    m2 = load_model(saved)
    x = generate_clips(1, seed=32, labels=["waving"])[0].tracks[0].keypoints
    a, b = model.estimator, m2.estimator
    np.testing.assert_allclose(a.decision_function([x]), b.decision_function([x]), rtol=1e-5)
    np.testing.assert_allclose(a.thresholds_, b.thresholds_)
    np.testing.assert_allclose(a.extend_, b.extend_)
    assert [d.to_dict() for d in a.detect(x)] == [d.to_dict() for d in b.detect(x)]
    with np.load(saved / "arrays.npz", allow_pickle=False) as z:
        assert set(z.files) == {"centres", "rms", "W", "b", "V", "c", "thresholds", "Wr", "br", "extend",
                                "posture_centres"}
        assert z["W"].shape[1] == len(z["centres"]) + len(z["posture_centres"])
    np.testing.assert_array_equal(a.posture_codebook_.centres, b.posture_codebook_.centres)
    assert b.posture_codebook_.sigma2 == a.posture_codebook_.sigma2


def test_posture_words_must_match_their_arrays(saved, tmp_path):
    import shutil
    with np.load(saved / "arrays.npz", allow_pickle=False) as z:
        arrays = {k: z[k] for k in z.files}
    d = tmp_path / "no-posture"
    shutil.copytree(saved, d)
    np.savez_compressed(d / "arrays.npz", **{k: v for k, v in arrays.items() if k != "posture_centres"})
    with pytest.raises(ModelFormatError, match="posture_centres.*missing"):
        load_model(d)
    np.savez_compressed(d / "arrays.npz", **{**arrays, "posture_centres": arrays["posture_centres"][:, :1]})
    with pytest.raises(ModelFormatError, match="posture_centres: expected shape"):
        load_model(d)
    doc0 = json.loads((saved / "model.json").read_text())
    doc0["params"]["posture_words"] = 0
    (d / "model.json").write_text(json.dumps(doc0))
    np.savez_compressed(d / "arrays.npz", **arrays)
    with pytest.raises(ModelFormatError, match="posture_centres' present but params.posture_words is 0"):
        load_model(d)
    # a folder written before posture words (no such parameter, no such array): they are off
    doc = json.loads((saved / "model.json").read_text())
    del doc["params"]["posture_words"], doc["params"]["posture_weight"], doc["state"]["posture_sigma2"]
    K = len(arrays["centres"])
    old = {k: v for k, v in arrays.items() if k != "posture_centres"}
    for k in ("W", "V", "Wr"):
        old[k] = arrays[k][:, :K]
    (d / "model.json").write_text(json.dumps(doc))
    np.savez_compressed(d / "arrays.npz", **old)
    est = load_model(d).estimator
    assert est.posture_words == 0 and est.posture_codebook_ is None and est.n_words_ == K
    x = generate_clips(1, seed=32, labels=["waving"])[0].tracks[0].keypoints
    assert est.frame_scores(x)[0].shape == (len(x), len(doc["labels"]))


def test_model_without_widening_still_loads(saved, tmp_path):
    # folders written before events were widened carry no "extend" array: no widening
    import shutil
    d = tmp_path / "old"
    shutil.copytree(saved, d)
    with np.load(d / "arrays.npz", allow_pickle=False) as z:
        arrays = {k: z[k] for k in z.files if k != "extend"}
    np.savez_compressed(d / "arrays.npz", **arrays)
    assert (load_model(d).estimator.extend_ == 0).all()
    arrays["extend"] = -np.ones((len(load_model(saved).labels), 2))
    np.savez_compressed(d / "arrays.npz", **arrays)
    with pytest.raises(ModelFormatError, match="extend"):
        load_model(d)


def test_archive_round_trip(saved, tmp_path):
    data = export_model_archive(saved)
    m = import_model_archive(data, tmp_path / "imported")
    assert m.labels == load_model(saved).labels
    with pytest.raises(ModelFormatError, match="already holds"):
        import_model_archive(data, tmp_path / "imported")


def _zip(files: dict) -> bytes:
    buf = io.BytesIO()
    with zipfile.ZipFile(buf, "w") as z:
        for n, b in files.items():
            z.writestr(n, b)
    return buf.getvalue()


def test_bad_archives(saved, tmp_path):
    good = {n: (saved / n).read_bytes() for n in ("model.json", "arrays.npz")}
    with pytest.raises(ModelFormatError, match="not a zip"):
        import_model_archive(b"hello", tmp_path / "a")
    with pytest.raises(ModelFormatError, match="exactly"):
        import_model_archive(_zip({**good, "../evil.py": b"x"}), tmp_path / "b")
    with pytest.raises(ModelFormatError, match="exactly"):
        import_model_archive(_zip({"model.json": good["model.json"]}), tmp_path / "c")
    # a pickled object array inside the npz is refused (allow_pickle=False)
    buf = io.BytesIO()
    np.savez(buf, centres=np.array([object()], dtype=object))
    with pytest.raises(ModelFormatError, match="numeric arrays"):
        import_model_archive(_zip({**good, "arrays.npz": buf.getvalue()}), tmp_path / "d")
    assert not (tmp_path / "d").exists()


def test_corrupt_and_foreign_folders(saved, tmp_path):
    with pytest.raises(ModelFormatError, match="no such model folder"):
        load_model(tmp_path / "nope")
    (tmp_path / "foreign").mkdir()
    (tmp_path / "foreign" / "weights.bin").write_bytes(b"\0")
    with pytest.raises(ModelFormatError, match="not a gesturelets model folder"):
        load_model(tmp_path / "foreign")
    doc = json.loads((saved / "model.json").read_text())
    for mutate, msg in [
        (lambda d: d.update(format="someone-else/2"), "format"),
        (lambda d: d["params"].update(variant="fancy"), "variant"),
        (lambda d: d["params"].update(bogus=1), "unknown parameter"),
        (lambda d: d.update(labels=["a"]), "labels"),
        (lambda d: d["state"].pop("classes"), "state"),
    ]:
        d = json.loads(json.dumps(doc))
        mutate(d)
        (saved / "model.json").write_text(json.dumps(d))
        with pytest.raises(ModelFormatError, match=msg):
            load_model(saved)
    (saved / "model.json").write_text("{not json")
    with pytest.raises(ModelFormatError, match="JSON"):
        load_model(saved)
    (saved / "model.json").write_text(json.dumps(doc))
    with np.load(saved / "arrays.npz") as z:
        arrays = {k: z[k] for k in z.files}
    arrays["W"] = arrays["W"][:, :-1]
    np.savez(saved / "arrays.npz", **arrays)
    with pytest.raises(ModelFormatError, match="W: expected shape"):
        load_model(saved)
    arrays["W"] = np.full((len(doc["labels"]), arrays["centres"].shape[0]), np.nan, np.float32)
    np.savez(saved / "arrays.npz", **arrays)
    with pytest.raises(ModelFormatError, match="finite"):
        load_model(saved)
    (saved / "arrays.npz").write_bytes(b"garbage")
    with pytest.raises(ModelFormatError, match="arrays.npz"):
        load_model(saved)


def test_shipped_models_by_name():
    """Both shipped models under recognition/, by name; the default is the research model once it is
    built, the synthetic one until then; each says what it learnt from and under which terms."""
    from gesturelets.recognition.model_io import (SHIPPED_MODELS, default_model_name, load_shipped_model,
                                                  open_model, shipped_model_dir, shipped_models)

    assert SHIPPED_MODELS == ("research", "synthetic")
    assert [shipped_model_dir(n).name for n in SHIPPED_MODELS] == ["research_model", "synthetic_model"]
    assert all(shipped_model_dir(n).parent == Path(default_model_dir()).parent for n in SHIPPED_MODELS)
    with pytest.raises(ValueError, match="no shipped gesture model named 'nope'"):
        shipped_model_dir("nope")
    present = shipped_models()
    assert "synthetic" in present
    assert default_model_name() == ("research" if "research" in present else "synthetic")
    assert default_model_dir() == shipped_model_dir(default_model_name())
    m = load_shipped_model("synthetic")
    assert set(m.labels) == {"bowing", "clapping", "drinking", "jumping", "waving", "neutral"}
    assert m.training["terms"].startswith("synthetic only") and m.training["data"][0]["name"].startswith("gesturelets")
    assert m.live_defaults == {"refractory_s": 0.0, "min_probability": 0.0, "min_probabilities": {}}
    assert sum(p.stat().st_size for p in shipped_model_dir("synthetic").iterdir()) < 5_000_000
    assert open_model("synthetic").training == m.training and open_model().name == load_default_model().name
    if "research" in present:
        r = load_shipped_model("research")
        assert "research use" in r.training["terms"] and r.training["data"]
    else:
        with pytest.raises(ModelFormatError, match="not built in this installation.*--recipe research"):
            load_shipped_model("research")
    with pytest.raises(ModelFormatError, match="no shipped gesture model named"):
        load_shipped_model("nope")


def test_live_defaults_saved_checked_and_used(tmp_path):
    from gesturelets.recognition.live import LiveDetector
    from gesturelets.recognition.model_io import live_defaults_of

    clips = generate_clips(3, seed=5, labels=["waving", "clapping", "neutral"])
    m = train_model(clips, {"codebook_size": 12})
    assert live_defaults_of(m) == {"refractory_s": 0.0, "min_probability": 0.0, "min_probabilities": {}}
    m.live_defaults = {"refractory_s": 2.5, "min_probability": 0.4, "min_probabilities": {"waving": 0.7}}
    save_model(m, tmp_path / "m")
    doc = json.loads((tmp_path / "m" / "model.json").read_text())
    assert doc["live_defaults"] == {"refractory_s": 2.5, "min_probability": 0.4, "min_probabilities": {"waving": 0.7}}
    back = load_model(tmp_path / "m")
    assert back.live_defaults == doc["live_defaults"]
    live = LiveDetector()
    live.set_model(back)
    assert live.detector.min_probability == 0.4          # the model's own
    live.set_model(back, min_probability=0.1)
    assert live.detector.min_probability == 0.1          # the stream's wins
    for bad, msg in [({"refractory_s": -1}, "refractory_s"), ({"min_probability": 2}, "min_probability"),
                     ({"min_probabilities": {"kicking": 0.5}}, "kicking"), ({"wait": 1}, "unknown key"),
                     ([], "expected an object")]:
        doc["live_defaults"] = bad
        (tmp_path / "m" / "model.json").write_text(json.dumps(doc))
        with pytest.raises(ModelFormatError, match=msg):
            load_model(tmp_path / "m")


def test_train_model_errors_progress_and_cancel():
    from gesturelets.recognition.cancellation import Cancelled
    from gesturelets.skeletons.sequence_file import SkeletonSequence

    clips = generate_clips(2, seed=33, labels=["waving", "clapping"])
    with pytest.raises(ValueError, match="unknown training parameter"):
        train_model(clips, {"colour": "red"})
    with pytest.raises(ValueError, match="empty training set"):
        train_model([SkeletonSequence(joint_set="coco17", width=320, height=240)], {})
    seen = []
    m = train_model(clips, {"codebook_size": 10}, progress=lambda d, t: seen.append((d, t)))
    assert seen and seen[-1] == (1.0, 1.0) and all(0 <= d <= 1 for d, _ in seen)
    assert m.labels == ["clapping", "waving"]
    with pytest.raises(Cancelled):
        train_model(clips, {"codebook_size": 10}, cancelled=lambda: True)
