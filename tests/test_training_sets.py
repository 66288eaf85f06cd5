"""recognition.training_sets: the research recipe's training set from the real recordings."""
import numpy as np
import pytest

from gesturelets.recognition import benchmark as B
from gesturelets.recognition.training_sets import (RESEARCH_TERMS, ResearchRecipe, ResearchSources,
                                                   load_research_sources, negative_chunks, research_training_set)
from gesturelets.skeletons.sequence_file import Segment, SkeletonSequence, Track


def test_missing_data_is_a_clear_error(tmp_path):
    with pytest.raises(FileNotFoundError, match="not a folder"):
        load_research_sources(tmp_path / "nowhere")
    with pytest.raises(FileNotFoundError, match="pku_mmd/pku_mmd_train.tar.xz"):
        research_training_set(tmp_path)


def test_negative_chunks_leave_out_the_gestures_and_their_margins():
    kp = np.zeros((300, 17, 3), np.float32)
    kp[..., 2] = 0.9
    seq = SkeletonSequence(joint_set="coco17", space="image", fps=30.0, width=320, height=240,
                           tracks=[Track(0, 0, kp)], segments=[Segment(0, "waving", 90, 150), Segment(0, "hug", 200, 260)])
    X, y = negative_chunks([seq], fps=15.0, chunk_s=1.0)
    # 150 frames at 15 fps = 10 chunks of 15; waving is model frames 45-75, +-8 frames margin: chunks 2..5 out
    assert len(X) == 6 and set(y) == {"neutral"} and all(len(x) == 15 for x in X)


@pytest.fixture(scope="module")
def small_sources(shared_data):
    from gesturelets.recognition.datasets import load_msr_action3d, load_pku_mmd
    pku = load_pku_mmd(shared_data / "pku_mmd/pku_mmd_train.tar.xz", space="camera", recordings=[5], views=["M"])
    msr = shared_data / "msr_action3d"
    screen = [q for q in load_msr_action3d(msr / "MSRAction3DSkeleton_20joints_screen.tar.gz", mirror=True)
              if q.subject == 1][:12]
    real3d = [q for q in load_msr_action3d(msr / "MSRAction3DSkeletonReal3D.tar.gz") if q.subject == 1][:12]
    return ResearchSources(pku=pku, msr_screen=screen, msr_real3d=real3d)


def test_the_research_set_is_deterministic_and_names_its_sources(small_sources):
    recipe = ResearchRecipe(synthetic_per_class=2, pku_views=1, msr_views=1)
    a = research_training_set(recipe=recipe, sources=small_sources)
    b = research_training_set(recipe=recipe, sources=small_sources)
    assert a.y == b.y and len(a.X) == len(b.X)
    for x, z in zip(a.X, b.X):
        np.testing.assert_array_equal(x, z)
    assert set(a.parts) == {"synthetic", "pku-mmd", "pku-mmd virtual cameras", "msr-action3d",
                            "msr-action3d virtual cameras"}
    assert set(a.parts["pku-mmd"]) == {"neutral"}
    assert all(set(a.parts[p]) <= {"waving", "clapping", "bowing", "neutral"}
               for p in ("msr-action3d", "msr-action3d virtual cameras"))
    assert all(x.shape[1:] == a.X[0].shape[1:] for x in a.X)       # one joint set (canonical)
    assert [s["terms"] for s in a.sources].count("research use only") == 2 and "research" in RESEARCH_TERMS
    other = research_training_set(recipe=ResearchRecipe(synthetic_per_class=2, pku_views=1, msr_views=1,
                                                        augment_seed=5), sources=small_sources)
    n = a.parts["synthetic"] and sum(a.parts["synthetic"].values()) + sum(a.parts["pku-mmd"].values())
    assert not np.allclose(np.nan_to_num(a.X[n]), np.nan_to_num(other.X[n]))


def test_only_the_train_split_is_loaded(shared_data):
    src = load_research_sources(shared_data)
    assert src.pku and {B.pku_split(q.meta["recording"]) for q in src.pku} == {"train"}
    assert {q.subject for q in src.msr_screen} == set(B.MSR_SUBJECTS["train"])
    assert {q.subject for q in src.msr_real3d} == set(B.MSR_SUBJECTS["train"])


def test_build_research_model_without_the_data_says_what_is_missing(tmp_path, capsys):
    from gesturelets.app import cli
    rc = cli.main(["build-default-model", "--recipe", "research", "--data", str(tmp_path), "--out",
                   str(tmp_path / "m")])
    assert rc != 0
    assert "pku_mmd/pku_mmd_train.tar.xz" in capsys.readouterr().err
    assert not (tmp_path / "m").exists()


def test_the_synthetic_comparison_model_names_its_terms(tmp_path):
    from gesturelets.recognition.default_model import RESEARCH_MODEL_PARAMS, build_research_model
    from gesturelets.recognition.model_io import load_model
    model, out = build_research_model(tmp_path / "m", recipe=ResearchRecipe(synthetic_per_class=4),
                                      synthetic_only=True)
    back = load_model(out)
    assert back.training["terms"].startswith("synthetic only") and list(back.training["parts"]) == ["synthetic"]
    assert back.estimator.fps == RESEARCH_MODEL_PARAMS["fps"] and back.estimator.scale == "height"
