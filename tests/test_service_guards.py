"""What the service refuses or warns about before a user is misled, over real HTTP against the real
server: one set of training defaults (the estimator's) with the paper's beside them, warnings for a
training set too small to trust, an evaluation on labels the model does not know refused before any
job, and a model that cannot read the camera's joints refused at activation (unless forced)."""
from __future__ import annotations

import json

from service_fixtures import wait_job
from test_service_api import upload_ready


def _upload_synthetic(http, labels, per_class: int, seed: int, joint_set: str = "coco17",
                      names: dict | None = None) -> list[dict]:
    from gesturelets.recognition.synthetic import generate_clips
    from gesturelets.skeletons.sequence_file import Segment, sequence_to_dict

    out = []
    for i, seq in enumerate(generate_clips(per_class, seed=seed, labels=labels, joint_set=joint_set)):
        if names:
            seq.segments = [Segment(g.track, names.get(g.label, g.label), g.start, g.end) for g in seq.segments]
        out.append(upload_ready(http, f"guard-{joint_set}-{seed}-{i}.json", json.dumps(sequence_to_dict(seq)).encode()))
    return out


def _dataset(http, name, train, test=()):
    r = http.post("/api/datasets", json={"name": name, "clips": [{"clip_id": c["id"], "split": "train"} for c in train]
                                         + [{"clip_id": c["id"], "split": "test"} for c in test]})
    assert r.status_code == 201, r.text
    return r.json()["id"]


def _train(http, dataset_id, **params):
    r = http.post("/api/training", json={"dataset_id": dataset_id, "name": "guard", **params})
    assert r.status_code == 202, r.text
    job = wait_job(http, r.json()["id"], timeout=180)
    assert job["state"] == "succeeded", job
    return job


def test_one_set_of_training_defaults_the_estimators_with_the_papers_beside(live_server):
    from gesturelets.recognition.estimator import PAPER_PARAMS, BagOfGesturelets

    est = BagOfGesturelets().get_params()
    with live_server.client() as http:
        d = http.get("/api/training/defaults").json()
    for k, v in d["measured"].items():
        assert v == (0 if k == "seed" else est[k]), k
    assert {"alpha", "beta", "codebook_size", "arm_weight", "posture_words", "normalisation", "use_angles"} <= set(d["paper"])
    for k in ("alpha", "beta", "codebook_size", "arm_weight", "part_histograms", "posture_words", "normalisation",
              "use_angles"):
        assert d["paper"][k] == PAPER_PARAMS[k], k
    assert d["measured"]["alpha"] != d["paper"]["alpha"]


def test_a_tiny_training_set_trains_with_warnings_that_say_what_is_missing(live_server):
    with live_server.client(timeout=60) as http:
        clips = _upload_synthetic(http, ["waving", "clapping"], 1, seed=61)
        job = _train(http, _dataset(http, "tiny", clips), codebook_size=400, part_histograms=0)
        warnings = job["result"]["warnings"]
        assert any(w.startswith("few training examples: clapping (1), waving (1)") for w in warnings), warnings
        assert any("the codebook has" in w and "not the 400 asked" in w for w in warnings), warnings
        assert any("variant 'neutral' without 'neutral' examples" in w for w in warnings), warnings
        model = http.get(f"/api/models/{job['result']['model_id']}").json()
        assert model["summary"]["warnings"] == warnings and model["live_problem"] is None
        assert http.delete(f"/api/models/{model['id']}").status_code == 204


def test_evaluating_on_labels_the_model_does_not_know_is_refused_before_any_job(live_server):
    with live_server.client(timeout=60) as http:
        default = next(m for m in http.get("/api/models").json() if m["origin"] == "default")
        msr_like = _upload_synthetic(http, ["waving", "clapping"], 1, seed=62,
                                     names={"waving": "high arm wave", "clapping": "hand clap"})
        ds = _dataset(http, "msr-like", [], msr_like)
        jobs_before = len(http.get("/api/jobs").json())
        r = http.post("/api/evaluations", json={"model_id": default["id"], "dataset_id": ds, "protocol": "recognition"})
        assert r.status_code == 422, r.text
        assert "shares no gesture with the model" in r.json()["detail"] and "hand clap, high arm wave" in r.json()["detail"]
        assert len(http.get("/api/jobs").json()) == jobs_before


def test_a_model_that_cannot_read_the_cameras_joints_is_refused_at_activation(live_server):
    with live_server.client(timeout=60) as http:
        active = [m["id"] for m in http.get("/api/models").json() if m["active"]]
        clips = _upload_synthetic(http, ["waving", "clapping"], 3, seed=63, joint_set="openpose18")
        job = _train(http, _dataset(http, "openpose-joints", clips), codebook_size=40, part_histograms=0)
        assert any("cannot run on the camera" in w for w in job["result"]["warnings"])
        model_id = job["result"]["model_id"]
        listed = next(m for m in http.get("/api/models").json() if m["id"] == model_id)
        assert listed["joint_set"] == "openpose18" and "lack neck" in listed["live_problem"]
        r = http.post(f"/api/models/{model_id}/activate")
        assert r.status_code == 409 and "cannot run on the camera" in r.json()["detail"]
        assert [m["id"] for m in http.get("/api/models").json() if m["active"]] == active
        r = http.post(f"/api/models/{model_id}/activate", params={"force": "true"})
        assert r.status_code == 200 and r.json()["active"]
        for mid in active:
            assert http.post(f"/api/models/{mid}/activate").status_code == 200
        assert http.delete(f"/api/models/{model_id}").status_code == 204


def test_a_job_reports_each_stage_as_it_begins():
    """Training progress moves: each stage the estimator names reaches the job's message when it begins
    (the progress throttle held back a stage that came right after another, and the long k-means then
    showed the one before it), repeats of one stage stay throttled."""
    from gesturelets.app.worker import Reporter

    class Pipe:
        def __init__(self):
            self.sent = []

        def send(self, msg):
            self.sent.append(msg)

    pipe = Pipe()
    rep = Reporter(pipe, None).sub(0.05, 0.95)
    progress = rep.progress_fn("training")
    progress(0.02, 1.0, "descriptors")
    progress(0.15, 1.0, "codebook")
    progress(0.16, 1.0, "codebook")
    assert [m[2] for m in pipe.sent] == ["training: descriptors", "training: codebook"]
    assert pipe.sent[1][1] == 0.05 + 0.9 * 0.15
    progress(0.3)
    assert pipe.sent[-1][2] == "training"
