"""End to end over real HTTP against the real server: upload real videos (BSD-3 fixtures) ->
skeletons -> labels -> dataset -> train (small codebook) -> evaluate (both protocols) -> activate ->
export / import / delete; plus the model endpoints' bad inputs."""
from __future__ import annotations

import io
import json
import zipfile

from conftest import FIXTURES
from service_fixtures import wait_job
from test_service_api import upload_ready


def _synthetic_uploads(http, per_class: int, seed: int) -> list[dict]:
    from gesturelets.skeletons.sequence_file import sequence_to_dict
    from gesturelets.recognition.synthetic import generate_clips

    clips = []
    for i, seq in enumerate(generate_clips(per_class, seed=seed, labels=["waving", "clapping", "neutral"])):
        clips.append(upload_ready(http, f"synthetic-{seed}-{i}.json", json.dumps(sequence_to_dict(seq)).encode()))
    return clips


def test_upload_label_train_evaluate_activate(live_server):
    with live_server.client(timeout=60) as http:
        previously_active = [m["id"] for m in http.get("/api/models").json() if m["active"]]
        videos = [upload_ready(http, p.name, p.read_bytes())
                  for p in (FIXTURES / "pose2sim_multiperson.mp4", FIXTURES / "sports2d_4x3.mp4")]
        for v in videos:
            assert v["state"] == "ready" and v["joint_set"] == "coco17" and v["tracks"], v
            sk = http.get(f"/api/clips/{v['id']}/skeletons").json()
            assert sk["format"] == "skeleton-sequence/1" and len(sk["tracks"]) == len(v["tracks"])
            # label every track: first half waving, second half neutral (track spans from the clip)
            segs = []
            for t in v["tracks"]:
                mid = (t["start"] + t["end"]) // 2
                if mid - t["start"] >= 5 and t["end"] - mid >= 5:
                    segs += [{"track": t["id"], "label": "waving", "start": t["start"], "end": mid},
                             {"track": t["id"], "label": "neutral", "start": mid, "end": t["end"]}]
            assert segs, v["tracks"]
            r = http.put(f"/api/clips/{v['id']}/labels", json={"segments": segs})
            assert r.status_code == 200, r.text
        train = _synthetic_uploads(http, 3, seed=1)
        test = _synthetic_uploads(http, 2, seed=2)
        ds = http.post("/api/datasets", json={"name": "flow", "clips":
                       [{"clip_id": c["id"], "split": "train"} for c in [videos[0], *train]]
                       + [{"clip_id": c["id"], "split": "test"} for c in [videos[1], *test]]}).json()

        r = http.post("/api/training", json={"dataset_id": ds["id"], "name": "flow-model", "variant": "neutral",
                                             "codebook_size": 16, "neighbours": 2, "max_false_rate": 0.03,
                                             "part_histograms": 2})
        assert r.status_code == 202, r.text
        job = wait_job(http, r.json()["id"], timeout=180)
        assert job["state"] == "succeeded", job
        model_id = job["result"]["model_id"]
        model = http.get(f"/api/models/{model_id}").json()
        assert model["name"] == "flow-model" and model["origin"] == "trained" and not model["active"]
        assert set(model["labels"]) >= {"waving", "clapping", "neutral"} and model["joint_set"] == "coco17"
        assert model["params"]["codebook_size"] == 16 and model["summary"]["examples"] >= 9
        assert model["params"]["max_false_rate"] == 0.03 and model["params"]["arm_weight"] == 1.5
        assert model["params"]["part_histograms"] == 2

        evaluations = {}
        for protocol in ("recognition", "streams", "continuous"):
            r = http.post("/api/evaluations", json={"model_id": model_id, "dataset_id": ds["id"],
                                                    "protocol": protocol, "repeats": 2, "seed": 0})
            assert r.status_code == 202, r.text
            job = wait_job(http, r.json()["id"], timeout=180)
            assert job["state"] == "succeeded", job
            ev = http.get(f"/api/evaluations/{job['result']['evaluation_id']}").json()
            assert ev["state"] == "succeeded" and ev["model_id"] == model_id and ev["protocol"] == protocol
            evaluations[protocol] = ev["result"]
        rec = evaluations["recognition"]
        assert 0 <= rec["accuracy"] <= 1 and rec["confusion"]["labels"]
        n = len(rec["confusion"]["labels"])
        assert len(rec["confusion"]["matrix"]) == n and all(len(row) == n for row in rec["confusion"]["matrix"])
        ward = evaluations["streams"]["per_class"]
        for label, rates in ward.items():
            for k in ("tpr", "uer", "usr", "fr", "dr", "tnr", "oer", "osr", "mr", "ir"):
                assert k in rates, (label, k)
        assert evaluations["streams"].get("table")
        cont = evaluations["continuous"]
        assert cont["protocol"] == "continuous" and cont["tracks"] >= 1 and cont["frames"] > 0 and cont.get("table")
        assert http.get("/api/evaluations", params={"model_id": model_id}).json()
        assert "recognition" in http.get(f"/api/models/{model_id}").json()["metrics"]

        r = http.post(f"/api/models/{model_id}/activate")
        assert r.status_code == 200 and r.json()["active"]
        assert http.get("/healthz").json()["active_model_id"] == model_id
        assert http.get("/api/info").json()["active_model_id"] == model_id
        assert [m["id"] for m in http.get("/api/models").json() if m["active"]] == [model_id]
        r = http.delete(f"/api/models/{model_id}")
        assert r.status_code == 409 and "active" in r.json()["detail"]

        # export / import round trip, then delete the copy
        exp = http.get(f"/api/models/{model_id}/export")
        assert exp.status_code == 200 and exp.headers["content-type"] == "application/zip"
        r = http.post("/api/models/import", files={"file": ("flow-model.gesturelets-model.zip", exp.content)})
        assert r.status_code == 201, r.text
        copy = r.json()
        assert copy["origin"] == "imported" and copy["labels"] == model["labels"] and not copy["active"]
        assert http.delete(f"/api/models/{copy['id']}").status_code == 204
        assert http.get(f"/api/models/{copy['id']}").status_code == 404

        # leave the shared server as we found it (other tests stream with the active model)
        for mid in previously_active:
            assert http.post(f"/api/models/{mid}/activate").status_code == 200
            assert http.delete(f"/api/models/{model_id}").status_code == 204


def test_model_import_rejects_what_is_not_ours(live_server):
    with live_server.client() as http:
        r = http.post("/api/models/import", files={"file": ("model.zip", b"not a zip at all")})
        assert r.status_code == 400 and "not a zip" in r.json()["detail"]
        buf = io.BytesIO()
        with zipfile.ZipFile(buf, "w") as zf:
            zf.writestr("model.pkl", b"\x80\x04K\x01.")
        r = http.post("/api/models/import", files={"file": ("pickle.zip", buf.getvalue())})
        assert r.status_code == 422 and "not a gesturelets model archive" in r.json()["detail"]
        buf = io.BytesIO()
        with zipfile.ZipFile(buf, "w") as zf:
            zf.writestr("model.json", json.dumps({"format": "something-else/1"}))
            zf.writestr("arrays.npz", b"")
        r = http.post("/api/models/import", files={"file": ("other.zip", buf.getvalue())})
        assert r.status_code == 422 and "detail" in r.json()
        r = http.post("/api/models/import", files={"file": ("model.tar", b"x")})
        assert r.status_code == 415
        assert http.post("/api/models/nope/activate").status_code == 404
        assert http.get("/api/models/nope/export").status_code == 404
        assert not [p for p in (live_server.data_dir / "tmp").rglob("*") if p.name.startswith(("upload-", "import-m"))]
        r = http.post("/api/evaluations", json={"model_id": "nope", "dataset_id": "nope"})
        assert r.status_code == 404 and "no model" in r.json()["detail"]
        r = http.post("/api/training", json={"dataset_id": "nope", "codebook_size": 1})
        assert r.status_code == 422 and "codebook_size" in r.json()["detail"]


def test_fully_labelled_clip_is_negative_material(live_server):
    """A clip marked fully labelled: its unlabelled time (here every frame of two people who do no
    gesture) becomes neutral examples in training and negative time in evaluation; unmarked, the
    same clip is refused as unlabelled."""
    from test_service_api import skeleton_doc

    with live_server.client(timeout=60) as http:
        idle = upload_ready(http, "two people idling.json", json.dumps(skeleton_doc(frames=90, seed=3)).encode())
        cid = idle["id"]
        assert idle["fully_labelled"] is False
        assert http.get(f"/api/clips/{cid}/fully-labelled").json() == {"fully_labelled": False}
        train = _synthetic_uploads(http, 2, seed=4)
        ds = http.post("/api/datasets", json={"name": "negatives", "clips":
                       [{"clip_id": c["id"], "split": "train"} for c in train]
                       + [{"clip_id": cid, "split": "test"}]}).json()
        body = {"model_id": None, "dataset_id": ds["id"], "protocol": "continuous", "repeats": 1, "seed": 0}
        r = http.post("/api/training", json={"dataset_id": ds["id"], "name": "neg", "codebook_size": 16})
        assert r.status_code == 202, r.text
        job = wait_job(http, r.json()["id"], timeout=180)
        assert job["state"] == "succeeded", job
        plain = http.get(f"/api/models/{job['result']['model_id']}").json()
        assert "negatives" not in plain["summary"]
        body["model_id"] = plain["id"]
        r = http.post("/api/evaluations", json=body)
        assert r.status_code == 422 and "no labelled test clips" in r.json()["detail"]

        for bad in ({}, {"fully_labelled": "maybe"}, {"fully_labelled": True, "x": 1}):
            assert http.put(f"/api/clips/{cid}/fully-labelled", json=bad).status_code == 422
        assert http.put("/api/clips/nope/fully-labelled", json={"fully_labelled": True}).status_code == 404
        r = http.put(f"/api/clips/{cid}/fully-labelled", json={"fully_labelled": True})
        assert r.status_code == 200 and r.json() == {"fully_labelled": True}
        assert http.get(f"/api/clips/{cid}").json()["fully_labelled"] is True

        r = http.post("/api/evaluations", json=body)
        assert r.status_code == 202, r.text
        job = wait_job(http, r.json()["id"], timeout=180)
        assert job["state"] == "succeeded", job["error"]
        ev = http.get(f"/api/evaluations/{job['result']['evaluation_id']}").json()["result"]
        assert ev["tracks"] == 2 and ev["frames"] == 180   # both people, every frame negative

        # the idle clip moved to the train split: its time trains the neutral class
        http.put(f"/api/datasets/{ds['id']}", json={"clips": [{"clip_id": c["id"], "split": "train"}
                                                              for c in [*train, idle]]})
        r = http.post("/api/training", json={"dataset_id": ds["id"], "name": "neg2", "codebook_size": 16})
        job = wait_job(http, r.json()["id"], timeout=180)
        assert job["state"] == "succeeded", job
        model = http.get(f"/api/models/{job['result']['model_id']}").json()
        neg = model["summary"]["negatives"]
        assert neg["fully_labelled"] == 1 and neg["chunks"] >= 2
        assert model["summary"]["per_label"]["neutral"] == plain["summary"]["per_label"]["neutral"] + neg["chunks"]
        for m in (plain, model):
            assert http.delete(f"/api/models/{m['id']}").status_code == 204
