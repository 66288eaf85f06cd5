"""Process isolation and restarts, against the real server: a garbage or truncated video and a
worker killed mid-job fail their job with a readable error while the server stays healthy; a server
killed mid-job comes back with the job failed and every finished clip, label and model kept."""
from __future__ import annotations

import json
import os
import signal
import sqlite3
import time

import httpx

from conftest import FIXTURES
from service_fixtures import wait_job
from test_service_api import skeleton_doc, upload, upload_ready

VIDEO = FIXTURES / "pose2sim_multiperson.mp4"


def wait_running_worker(srv, http: httpx.Client, job_id: str, timeout: float = 30.0) -> int:
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        pids = srv.worker_pids()
        if pids and http.get(f"/api/jobs/{job_id}").json()["state"] == "running":
            return pids[0]
        time.sleep(0.01)
    raise AssertionError(f"no running worker for job {job_id}:\n{srv.log_tail()}")


def test_garbage_and_truncated_videos_fail_readably(live_server):
    with live_server.client() as http:
        r = upload(http, "garbage.mp4", os.urandom(64 * 1024))
        assert r.status_code == 202
        job = wait_job(http, r.json()["job"]["id"])
        assert job["state"] == "failed" and job["error"] and "Traceback" not in job["error"]
        assert "garbage.mp4" in job["error"] or "video" in job["error"].lower(), job["error"]
        clip = http.get(f"/api/clips/{r.json()['clip']['id']}").json()
        assert clip["state"] == "failed" and clip["error"] == job["error"]
        half = VIDEO.read_bytes()[: VIDEO.stat().st_size // 2]
        r = upload(http, "truncated.mp4", half)
        job = wait_job(http, r.json()["job"]["id"])
        assert job["state"] in ("failed", "succeeded"), job
        if job["state"] == "failed":
            assert job["error"] and "Traceback" not in job["error"]
        assert http.get("/healthz").status_code == 200


def test_killed_worker_fails_the_job_not_the_server(live_server):
    with live_server.client() as http:
        r = upload(http, VIDEO.name, VIDEO.read_bytes())
        job_id = r.json()["job"]["id"]
        pid = wait_running_worker(live_server, http, job_id)
        os.kill(pid, signal.SIGKILL)  # what a segfaulting decoder looks like from outside
        job = wait_job(http, job_id)
        assert job["state"] == "failed", job
        assert "crashed" in job["error"] and "SIGKILL" in job["error"] and "server is unaffected" in job["error"]
        assert http.get(f"/api/clips/{r.json()['clip']['id']}").json()["state"] == "failed"
        assert http.get("/healthz").status_code == 200
        # and the next job runs normally
        clip = upload_ready(http, "after.json", json.dumps(skeleton_doc()).encode())
        assert clip["state"] == "ready"


def test_cancel_running_and_queued_jobs(live_server):
    with live_server.client() as http:
        r = upload(http, VIDEO.name, VIDEO.read_bytes())
        job_id = r.json()["job"]["id"]
        queued = upload(http, "queued.json", json.dumps(skeleton_doc()).encode()).json()  # one job at a time
        assert http.get(f"/api/jobs/{queued['job']['id']}").json()["state"] == "queued"
        c = http.post(f"/api/jobs/{queued['job']['id']}/cancel")
        assert c.status_code == 202 and c.json()["state"] == "cancelled"
        assert http.get(f"/api/clips/{queued['clip']['id']}").json()["state"] == "failed"
        wait_running_worker(live_server, http, job_id)
        c = http.post(f"/api/jobs/{job_id}/cancel")
        assert c.status_code == 202
        job = wait_job(http, job_id)
        assert job["state"] in ("cancelled", "succeeded"), job  # it may finish first on a fast machine
        if job["state"] == "cancelled":
            assert http.get(f"/api/clips/{r.json()['clip']['id']}").json()["state"] == "failed"


def test_restart_marks_interrupted_jobs_failed_and_keeps_data(server_factory, tmp_path):
    data = tmp_path / "restart-data"
    srv = server_factory(data_dir=data)
    with srv.client() as http:
        clip = upload_ready(http, "kept.json", json.dumps(skeleton_doc()).encode())
        segs = [{"track": 0, "label": "waving", "start": 0, "end": 20}, {"track": 1, "label": "neutral", "start": 5, "end": 25}]
        assert http.put(f"/api/clips/{clip['id']}/labels", json={"segments": segs}).status_code == 200
        ds = http.post("/api/datasets", json={"name": "kept", "clips": [{"clip_id": clip["id"]}]}).json()
        models_before = http.get("/api/models").json()
        r = upload(http, VIDEO.name, VIDEO.read_bytes())
        job_id, video_clip = r.json()["job"]["id"], r.json()["clip"]["id"]
        wait_running_worker(srv, http, job_id)
    srv.kill()  # SIGKILL: no shutdown code runs
    with sqlite3.connect(data / "gesturelets.sqlite3") as db:  # the database survived the kill whole
        assert db.execute("PRAGMA integrity_check").fetchone()[0] == "ok"
    leftovers = list((data / "tmp").iterdir())
    (data / "clips" / "c-half-written").mkdir()  # as if killed between moving an upload in and its row
    srv2 = server_factory(data_dir=data)
    with srv2.client() as http:
        job = http.get(f"/api/jobs/{job_id}").json()
        assert job["state"] == "failed" and "interrupted by a server restart" in job["error"]
        assert http.get(f"/api/clips/{video_clip}").json()["state"] == "failed"
        kept = http.get(f"/api/clips/{clip['id']}").json()
        assert kept["state"] == "ready" and kept["tracks"] == clip["tracks"]
        assert http.get(f"/api/clips/{clip['id']}/labels").json()["segments"] == segs
        assert http.get(f"/api/datasets/{ds['id']}").json()["clips"] == [{"clip_id": clip["id"], "split": "train"}]
        assert [m["id"] for m in http.get("/api/models").json()] == [m["id"] for m in models_before]
        assert [m["active"] for m in http.get("/api/models").json()] == [m["active"] for m in models_before]
    assert leftovers  # the killed extraction had a work folder...
    assert not list((data / "tmp").iterdir())  # ...which the restart removed
    assert not (data / "clips" / "c-half-written").exists()


def test_non_loopback_binding_needs_a_token(tmp_path):
    import subprocess
    import sys
    env = {**os.environ, "GESTURE_DATA_DIR": str(tmp_path / "d")}
    env.pop("GESTURE_API_TOKEN", None)
    p = subprocess.run([sys.executable, "-m", "gesturelets.app.cli", "serve", "--host", "0.0.0.0", "--port", "1"],
                       env=env, capture_output=True, text=True, timeout=60)
    assert p.returncode == 2 and "GESTURE_API_TOKEN" in p.stderr and "Traceback" not in p.stderr


def test_first_run_installs_and_activates_the_default_model_once(server_factory, tmp_path):
    from gesturelets.recognition.model_io import save_model
    from gesturelets.recognition.synthetic import generate_clips
    from gesturelets.recognition.training import train_model

    model = train_model(generate_clips(3, seed=3, labels=["waving", "clapping", "neutral"]), {"codebook_size": 8}, name="shipped")
    folder = save_model(model, tmp_path / "shipped-model")
    data = tmp_path / "first-run"
    from gesturelets.recognition.model_io import shipped_models

    srv = server_factory(data_dir=data, GESTURE_GESTURE_MODEL=str(folder))
    with srv.client() as http:
        every = http.get("/api/models").json()
        # the shipped models (by name), and the folder, which is active
        assert sorted(m["name"] for m in every) == sorted(shipped_models() + ["shipped-model"])
        models = [m for m in every if m["name"] == "shipped-model"]
        assert all(m["origin"] == "default" for m in every) and [m["active"] for m in every].count(True) == 1
        assert models[0]["active"]
        assert sorted(models[0]["labels"]) == ["clapping", "neutral", "waving"] and models[0]["joint_set"] == "coco17"
        assert http.get("/healthz").json()["active_model_id"] == models[0]["id"]
    srv.stop()
    srv = server_factory(data_dir=data, token=None, GESTURE_GESTURE_MODEL=str(folder))  # loopback: no token needed
    with srv.client(auth=False) as http:
        assert http.get("/api/info").json()["auth_required"] is False
        assert http.post(f"/api/models/{models[0]['id']}/activate").status_code == 200
        again = http.get("/api/models").json()
        assert sorted(m["id"] for m in again) == sorted(m["id"] for m in every)   # nothing installed twice
        assert [m["id"] for m in again if m["active"]] == [models[0]["id"]]
        assert http.get("/api/info").json()["active_model_name"] == "shipped-model"
    srv.stop()
    # a shipped model named: activated at start, whatever was active
    srv = server_factory(data_dir=data, GESTURE_GESTURE_MODEL="synthetic")
    with srv.client() as http:
        active = [m for m in http.get("/api/models").json() if m["active"]]
        assert [m["name"] for m in active] == ["synthetic"]
        assert http.get("/api/models/" + active[0]["id"]).json()["summary"]["terms"].startswith("synthetic only")


def test_no_gesture_model_named_keeps_the_default_shipped_model_active(server_factory, tmp_path):
    from gesturelets.recognition.model_io import default_model_name

    srv = server_factory(data_dir=tmp_path / "plain")
    with srv.client() as http:
        models = http.get("/api/models").json()
        assert [m["name"] for m in models if m["active"]] == [default_model_name()]
        # either shipped model activates from the list
        for m in models:
            assert http.post(f"/api/models/{m['id']}/activate").status_code == 200
            assert http.get("/api/info").json()["active_model_name"] == m["name"]


def test_extraction_runs_beside_a_training_job_and_training_cancels(live_server):
    from gesturelets.skeletons.sequence_file import sequence_to_dict
    from gesturelets.recognition.synthetic import generate_clips

    with live_server.client() as http:
        ids = [upload_ready(http, f"lane-{i}.json", json.dumps(sequence_to_dict(seq)).encode())["id"]
               for i, seq in enumerate(generate_clips(5, seed=4, labels=["waving", "clapping", "neutral"]))]
        ds = http.post("/api/datasets", json={"name": "lanes", "clips": [{"clip_id": c} for c in ids]}).json()
        train = http.post("/api/training", json={"dataset_id": ds["id"], "codebook_size": 2000}).json()
        deadline = time.monotonic() + 60
        while http.get(f"/api/jobs/{train['id']}").json()["state"] != "running":
            assert time.monotonic() < deadline
            time.sleep(0.05)
        clip = upload_ready(http, "while-training.json", json.dumps(skeleton_doc()).encode())
        assert clip["state"] == "ready"
        still = http.get(f"/api/jobs/{train['id']}").json()
        if still["state"] == "running":  # on any ordinary machine K=2000 takes longer than one extraction
            assert http.post(f"/api/jobs/{train['id']}/cancel").status_code == 202
            job = wait_job(http, train["id"])
            assert job["state"] == "cancelled" and job["error"] == "cancelled by the user"
            assert job["target_id"] not in [m["id"] for m in http.get("/api/models").json()]
            assert not [p for p in (live_server.data_dir / "tmp").glob(f"train-{job['target_id']}-*")]


def test_a_data_folder_from_before_fully_labelled_gets_the_column(tmp_path):
    """A clips table written before the fully_labelled column: opening the folder adds it (every old
    clip not fully labelled), and the clips keep everything else."""
    from gesturelets.app.storage import Storage

    db = tmp_path / "gesturelets.sqlite3"
    with sqlite3.connect(db) as c:
        c.execute("""CREATE TABLE clips (
            id TEXT PRIMARY KEY, name TEXT NOT NULL, kind TEXT NOT NULL, state TEXT NOT NULL,
            progress REAL NOT NULL DEFAULT 0, error TEXT, frames INTEGER, fps REAL, width INTEGER, height INTEGER,
            joint_set TEXT, space TEXT, tracks TEXT NOT NULL DEFAULT '[]', has_video INTEGER NOT NULL DEFAULT 0,
            upload_file TEXT, upload_format TEXT, segments TEXT NOT NULL DEFAULT '[]', job_id TEXT,
            meta TEXT NOT NULL DEFAULT '{}', created_at REAL NOT NULL)""")
        c.execute("INSERT INTO clips (id, name, kind, state, segments, created_at) VALUES "
                  "('c1', 'old', 'skeletons', 'ready', '[{\"track\": 0, \"label\": \"waving\", \"start\": 0, \"end\": 4}]', 1.0)")
    st = Storage(tmp_path)
    try:
        clip = st.get_clip("c1")
        assert clip.fully_labelled is False and clip.name == "old" and clip.segments[0]["label"] == "waving"
        st.set_fully_labelled("c1", True)
        assert st.get_clip("c1").fully_labelled is True
    finally:
        st.close()
    st = Storage(tmp_path)   # opened again: the column is there once
    try:
        assert st.get_clip("c1").fully_labelled is True
    finally:
        st.close()
