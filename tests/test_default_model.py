"""The default model's recipe (recognition.default_model): reproducible, the best of several seeds
on validation streams, metrics from other clips, the neutral ratio."""
from gesturelets.recognition.default_model import build_default_model


def test_build_default_model_reproducible(tmp_path):
    a, _ = build_default_model(tmp_path / "a", seed=3, per_class=2, eval_repeats=1, candidates=3)
    b, _ = build_default_model(tmp_path / "b", seed=3, per_class=2, eval_repeats=1, candidates=3)
    assert (tmp_path / "a" / "arrays.npz").read_bytes() == (tmp_path / "b" / "arrays.npz").read_bytes()
    assert set(a.labels) == {"bowing", "clapping", "drinking", "jumping", "waving", "neutral"}
    assert a.metrics["heldout_synthetic_recognition_accuracy"] >= 0
    # three seeds trained, the best on validation streams kept; its metrics from other clips
    sel = a.training["selection"]
    assert [c["random_state"] for c in sel["candidates"]] == [3, 4, 5]
    assert sel["chosen_random_state"] == a.params["random_state"] in (3, 4, 5)
    assert sel["validation"]["seed"] == 1003 != a.metrics["heldout_synthetic_streams"]["seed"]
    cont = a.metrics["heldout_synthetic_continuous"]
    assert cont["seed"] == 2003 and cont["streams"] == 5 and set(cont["per_class"]) <= set(a.labels)
    # how sure each stored figure is: intervals over the held-out clips and streams
    held = a.metrics["heldout_synthetic_streams"]
    assert held["intervals"]["items"] == 5 * 10  # 5 test clips of each of the 10 labels
    assert set(held["intervals"]["per_class"]) == set(held["per_class"])
    assert cont["intervals"]["items"] == 5 and set(cont["intervals"]["per_class"]) == set(cont["per_class"])
    assert a.training["generator"]["neutral_per_class"] == 2


def test_build_default_model_neutral_ratio(tmp_path):
    m, _ = build_default_model(tmp_path / "n", seed=3, per_class=2, eval_repeats=1, candidates=1, neutral_ratio=3)
    assert m.training["generator"]["neutral_per_class"] == 6
    assert m.training["per_label"]["neutral"] == 6 and m.training["per_label"]["bowing"] == 2
    assert m.training["examples"] == 9 * 2 + 6
