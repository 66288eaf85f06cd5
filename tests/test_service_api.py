"""REST API over real HTTP against the real server (uvicorn subprocess on 127.0.0.1): auth, CORS,
uploads and their bad inputs, labels, skeleton/video downloads, datasets, jobs, events, metrics."""
from __future__ import annotations

import io
import json
import socket
import time
import zipfile
from pathlib import Path

import httpx
import numpy as np
import pytest

from conftest import FIXTURES
from service_fixtures import TOKEN, wait_job

VIDEO = FIXTURES / "pose2sim_multiperson.mp4"


def skeleton_doc(frames: int = 40, tracks: int = 2, segments: list | None = None, seed: int = 0) -> dict:
    rng = np.random.default_rng(seed)
    doc_tracks = []
    for t in range(tracks):
        kp = rng.uniform(20, 300, size=(frames, 17, 2)).round(1)
        rows = [[[float(x), float(y), 0.9] for x, y in f] for f in kp]
        rows[0][3] = None  # a missing joint
        doc_tracks.append({"id": t, "start": 5 * t, "keypoints": rows})
    return {"format": "skeleton-sequence/1", "joint_set": "coco17", "space": "image", "width": 320, "height": 240,
            "fps": 15.0, "tracks": doc_tracks, "segments": segments or []}


def upload(http: httpx.Client, name: str, data: bytes, ctype: str = "application/octet-stream") -> httpx.Response:
    return http.post("/api/clips", files={"file": (name, data, ctype)})


def upload_ready(http: httpx.Client, name: str, data: bytes) -> dict:
    r = upload(http, name, data)
    assert r.status_code == 202, r.text
    job = wait_job(http, r.json()["job"]["id"])
    assert job["state"] == "succeeded", job
    return http.get(f"/api/clips/{r.json()['clip']['id']}").json()


def tmp_files(srv) -> list[Path]:
    return [p for p in (srv.data_dir / "tmp").rglob("*") if p.is_file()]


def test_health_info_and_metrics(live_server):
    with live_server.client(auth=False) as anon:
        h = anon.get("/healthz")
        assert h.status_code == 200 and h.json()["status"] == "ok"
        assert anon.get("/api/info").status_code == 401 and anon.get("/metrics").status_code == 401
    with live_server.client() as http:
        info = http.get("/api/info").json()
        assert info["auth_required"] is True and info["max_upload_bytes"] == 8 * 2 ** 20
        assert ".mp4" in info["video_extensions"] and "ntu" in info["skeleton_formats"]
        m = http.get("/metrics")
        assert m.status_code == 200 and m.headers["content-type"].startswith("text/plain")
        for name in ("gesturelets_frames_processed_total", "gesturelets_frames_dropped_total",
                     "gesturelets_frame_latency_seconds_bucket", "gesturelets_active_streams", "gesturelets_jobs"):
            assert name in m.text or name.replace("_total", "") in m.text, name
        assert 'gesturelets_jobs{kind="extract",state="succeeded"}' in m.text
        if (Path(__file__).resolve().parents[1] / "static" / "index.html").is_file():
            home = http.get("/")
            assert home.status_code == 200 and "text/html" in home.headers["content-type"]
        missing = http.get("/api/nowhere")
        assert missing.status_code == 404 and "detail" in missing.json()


def test_auth_on_mutating_endpoints(live_server):
    with live_server.client(auth=False) as anon, live_server.client() as http:
        for method, path, kw in (("post", "/api/clips", {"files": {"file": ("a.json", b"{}")}}),
                                 ("post", "/api/datasets", {"json": {"name": "x"}}),
                                 ("put", "/api/clips/nope/labels", {"json": {"segments": []}}),
                                 ("delete", "/api/models/nope", {}), ("post", "/api/training", {"json": {}}),
                                 ("post", "/api/jobs/nope/cancel", {})):
            r = getattr(anon, method)(path, **kw)
            assert r.status_code == 401, (path, r.text)
            assert "Authorization: Bearer" in r.json()["detail"]
            r = getattr(anon, method)(path, headers={"Authorization": "Bearer wrong"}, **kw)
            assert r.status_code == 401 and "wrong bearer token" in r.json()["detail"]
            assert http.get("/api/info").status_code == 200  # the right token clears the wrong-token count
        # reads need the token too (the service holds videos of people)
        assert anon.get("/api/clips").status_code == 401
        assert anon.get("/api/models").status_code == 401


def test_cors_allow_list(live_server):
    with live_server.client(auth=False) as http:
        pre = {"Access-Control-Request-Method": "POST", "Access-Control-Request-Headers": "authorization"}
        ok = http.options("/api/clips", headers={"Origin": "http://dashboard.test", **pre})
        assert ok.status_code == 200 and ok.headers["access-control-allow-origin"] == "http://dashboard.test"
        bad = http.options("/api/clips", headers={"Origin": "http://evil.test", **pre})
        assert "access-control-allow-origin" not in bad.headers
        simple = http.get("/api/clips", headers={"Origin": "http://tablet.test"})
        assert simple.headers["access-control-allow-origin"] == "http://tablet.test"


def test_upload_rejects_bad_requests_and_leaves_nothing(live_server):
    with live_server.client() as http:
        r = http.post("/api/clips", json={"file": "clip.mp4"})
        assert r.status_code == 415 and "multipart/form-data" in r.json()["detail"]
        r = upload(http, "notes.pdf", b"%PDF-1.4")
        assert r.status_code == 415 and ".mp4" in r.json()["detail"]
        r = upload(http, "empty.json", b"")
        assert r.status_code == 400 and "empty" in r.json()["detail"]
        r = http.post("/api/clips", files={"other": ("a.json", b"{}")})
        assert r.status_code == 400 and "'file'" in r.json()["detail"]
        big = b"\0" * (8 * 2 ** 20 + 200_000)
        r = upload(http, "big.mp4", big)
        assert r.status_code == 413 and "GESTURE_MAX_UPLOAD_BYTES" in r.json()["detail"]
        boundary = "b0undary"

        def chunked():  # no Content-Length: the limit is enforced while the body streams in
            yield (f"--{boundary}\r\nContent-Disposition: form-data; name=\"file\"; filename=\"big.mp4\"\r\n\r\n").encode()
            for _ in range(9 * 16):
                yield b"\0" * 65536
            yield f"\r\n--{boundary}--\r\n".encode()
        r = http.post("/api/clips", content=chunked(), headers={"Content-Type": f"multipart/form-data; boundary={boundary}"})
        assert r.status_code == 413 and "file too large" in r.json()["detail"]
        # a body without the closing boundary is a truncated upload
        body = (f"--{boundary}\r\nContent-Disposition: form-data; name=\"file\"; filename=\"t.json\"\r\n"
                f"Content-Type: application/json\r\n\r\n").encode() + json.dumps(skeleton_doc()).encode()[:500]
        r = http.post("/api/clips", content=body, headers={"Content-Type": f"multipart/form-data; boundary={boundary}"})
        assert r.status_code == 400 and "truncated" in r.json()["detail"]
        before = len(http.get("/api/clips").json())
    # a client that vanishes mid-upload: the server frees what it wrote
    with socket.create_connection(("127.0.0.1", live_server.port)) as s:
        s.sendall((f"POST /api/clips HTTP/1.1\r\nHost: x\r\nAuthorization: Bearer {TOKEN}\r\n"
                   f"Content-Type: multipart/form-data; boundary={boundary}\r\nContent-Length: 1000000\r\n\r\n").encode()
                  + body + b"x" * 50_000)
        time.sleep(0.3)
    deadline = time.monotonic() + 5
    while tmp_files(live_server) and time.monotonic() < deadline:
        time.sleep(0.05)
    assert not [p for p in tmp_files(live_server) if p.name.startswith("upload-")]
    with live_server.client() as http:
        assert len(http.get("/api/clips").json()) == before
        assert http.get("/healthz").status_code == 200


def test_skeleton_upload_labels_and_download(live_server):
    with live_server.client() as http:
        doc = skeleton_doc(segments=[{"track": 0, "label": "waving", "start": 2, "end": 20}])
        clip = upload_ready(http, "two people.json", json.dumps(doc).encode())
        assert clip["kind"] == "skeletons" and clip["state"] == "ready" and not clip["has_video"]
        assert clip["frames"] == 45 and clip["joint_set"] == "coco17" and clip["fps"] == 15.0
        assert clip["tracks"] == [{"id": 0, "start": 0, "end": 40}, {"id": 1, "start": 5, "end": 45}]
        cid = clip["id"]
        assert http.get(f"/api/clips/{cid}/labels").json() == {"segments": doc["segments"]}  # kept from the file
        put = lambda segs: http.put(f"/api/clips/{cid}/labels", json={"segments": segs})  # noqa: E731
        r = put([{"track": 7, "label": "waving", "start": 0, "end": 5}])
        assert r.status_code == 422 and "no track with id 7" in r.json()["detail"]
        r = put([{"track": 1, "label": "waving", "start": 0, "end": 10}])
        assert r.status_code == 422 and "inside track 1" in r.json()["detail"]
        r = put([{"track": 0, "label": "a", "start": 0, "end": 10}, {"track": 0, "label": "b", "start": 5, "end": 15}])
        assert r.status_code == 422 and "overlaps" in r.json()["detail"]
        r = put([{"track": 0, "label": " ", "start": 0, "end": 10}])
        assert r.status_code == 422 and "label" in r.json()["detail"]
        r = http.put(f"/api/clips/{cid}/labels", json={"segs": []})
        assert r.status_code == 422 and "segments" in r.json()["detail"]
        good = [{"track": 1, "label": "clapping", "start": 5, "end": 30}, {"track": 0, "label": "neutral", "start": 0, "end": 10},
                {"track": 0, "label": "waving", "start": 10, "end": 40}]
        r = put(good)
        assert r.status_code == 200 and r.json()["segments"][0] == good[1]
        assert http.get(f"/api/clips/{cid}").json()["segments"] == 3
        sk = http.get(f"/api/clips/{cid}/skeletons")
        assert sk.status_code == 200 and sk.headers["content-type"] == "application/json"
        from gesturelets.skeletons.sequence_file import sequence_from_dict
        seq = sequence_from_dict(sk.json())
        assert [s.label for s in seq.segments] == ["neutral", "waving", "clapping"]
        assert seq.tracks[0].keypoints.shape == (40, 17, 3) and np.isnan(seq.tracks[0].keypoints[0, 3, 0])
        assert http.get(f"/api/clips/{cid}/video").status_code == 404
        # malformed skeleton file: the job fails with a message naming the field
        bad = skeleton_doc()
        bad["tracks"][0]["keypoints"][3] = [[1, 2, 3]]
        r = upload(http, "bad.json", json.dumps(bad).encode())
        job = wait_job(http, r.json()["job"]["id"])
        assert job["state"] == "failed" and "tracks[0].keypoints[3]" in job["error"]
        clip = http.get(f"/api/clips/{r.json()['clip']['id']}").json()
        assert clip["state"] == "failed" and "keypoints[3]" in clip["error"]
        r = http.put(f"/api/clips/{clip['id']}/labels", json={"segments": []})
        assert r.status_code == 409 and "failed" in r.json()["detail"]
        # delete: gone with its files
        assert http.delete(f"/api/clips/{cid}").status_code == 204
        assert http.get(f"/api/clips/{cid}").status_code == 404
        assert not (live_server.data_dir / "clips" / cid).exists()
        assert http.delete(f"/api/clips/{cid}").status_code == 404


def test_video_upload_and_range_requests(live_server):
    data = VIDEO.read_bytes()
    with live_server.client() as http:
        clip = upload_ready(http, VIDEO.name, data)
        assert clip["kind"] == "video" and clip["has_video"] and clip["frames"] == 50 and clip["tracks"]
        cid = clip["id"]
        full = http.get(f"/api/clips/{cid}/video")
        assert full.status_code == 200 and full.content == data and full.headers["accept-ranges"] == "bytes"
        part = http.get(f"/api/clips/{cid}/video", headers={"Range": "bytes=100-199"})
        assert part.status_code == 206 and part.content == data[100:200]
        assert part.headers["content-range"] == f"bytes 100-199/{len(data)}"
        tail = http.get(f"/api/clips/{cid}/video", headers={"Range": "bytes=-10"})
        assert tail.status_code == 206 and tail.content == data[-10:]
        r = http.get(f"/api/clips/{cid}/video", headers={"Range": f"bytes={len(data) + 5}-"})
        assert r.status_code == 416 and "detail" in r.json()
        r = http.get(f"/api/clips/{cid}/video", headers={"Range": "pages=1-2"})
        assert r.status_code == 400 and "Range" in r.json()["detail"]
        sk = http.get(f"/api/clips/{cid}/skeletons").json()
        assert sk["joint_set"] == "coco17" and sk["width"] == 360 and sk["height"] == 640


def test_datasets_crud_and_import(live_server):
    with live_server.client() as http:
        a = upload_ready(http, "a.json", json.dumps(skeleton_doc(seed=1)).encode())
        b = upload_ready(http, "b.json", json.dumps(skeleton_doc(seed=2)).encode())
        r = http.post("/api/datasets", json={"name": "mine", "clips": [{"clip_id": a["id"], "split": "train"},
                                                                       {"clip_id": "nope", "split": "test"}]})
        assert r.status_code == 422 and "nope" in r.json()["detail"]
        r = http.post("/api/datasets", json={"name": "mine", "clips": [{"clip_id": a["id"], "split": "dev"}]})
        assert r.status_code == 422 and "split" in r.json()["detail"]
        r = http.post("/api/datasets", json={"name": "mine", "clips": [{"clip_id": a["id"], "split": "train"},
                                                                       {"clip_id": b["id"], "split": "test"}]})
        assert r.status_code == 201, r.text
        ds = r.json()
        assert ds["clips"] == [{"clip_id": a["id"], "split": "train"}, {"clip_id": b["id"], "split": "test"}]
        assert http.get(f"/api/datasets/{ds['id']}").json() == ds
        r = http.put(f"/api/datasets/{ds['id']}", json={"name": "renamed", "clips": [{"clip_id": b["id"], "split": "train"}]})
        assert r.status_code == 200 and r.json()["name"] == "renamed" and len(r.json()["clips"]) == 1
        # training needs labelled clips
        r = http.post("/api/training", json={"dataset_id": ds["id"], "name": "x"})
        assert r.status_code == 422 and "label" in r.json()["detail"]
        assert http.delete(f"/api/datasets/{ds['id']}").status_code == 204
        assert http.get(f"/api/datasets/{ds['id']}").status_code == 404
        assert http.get(f"/api/clips/{b['id']}").status_code == 200  # clips stay

        # import a server folder of skeleton files (only under the import roots)
        folder = live_server.import_dir / "set1"
        folder.mkdir(parents=True)
        for i in range(4):
            segs = [{"track": 0, "label": ["waving", "clapping"][i % 2], "start": 0, "end": 30}]
            (folder / f"take{i}.json").write_text(json.dumps(skeleton_doc(tracks=1, segments=segs, seed=i)))
        r = http.post("/api/datasets/import", json={"path": "/etc"})
        assert r.status_code == 403 and "GESTURE_IMPORT_ROOTS" in r.json()["detail"]
        r = http.post("/api/datasets/import", json={"path": str(folder / "nothing")})
        assert r.status_code == 404
        r = http.post("/api/datasets/import", json={"path": "set1", "split": "random", "test_fraction": 0.5})
        assert r.status_code == 202, r.text
        job = wait_job(http, r.json()["job"]["id"])
        assert job["state"] == "succeeded", job
        ds = http.get(f"/api/datasets/{job['result']['dataset_id']}").json()
        assert ds["name"] == "set1" and len(ds["clips"]) == 4
        assert sorted(c["split"] for c in ds["clips"]) == ["test", "test", "train", "train"]
        clip = http.get(f"/api/clips/{ds['clips'][0]['clip_id']}").json()
        assert clip["state"] == "ready" and clip["segments"] == 1

        # MSR Action3D takes of four subjects: the cross-subject split puts subjects 2 and 4 in test
        from test_datasets import _msr_text
        msr = live_server.import_dir / "msr"
        msr.mkdir()
        for subject in (1, 2, 3, 4):
            for action in (1, 10):
                (msr / f"a{action:02d}_s{subject:02d}_e01_skeleton.txt").write_text(_msr_text(3))
        r = http.post("/api/datasets/import", json={"path": str(msr), "name": "msr"})
        job = wait_job(http, r.json()["job"]["id"])
        assert job["state"] == "succeeded" and job["result"]["format"] == "msr-action3d", job
        ds = http.get(f"/api/datasets/{job['result']['dataset_id']}").json()
        by_name = {http.get(f"/api/clips/{c['clip_id']}").json()["name"]: c["split"] for c in ds["clips"]}
        assert len(by_name) == 8
        assert {n for n, split in by_name.items() if split == "test"} == {
            f"a{a:02d}_s{s:02d}_e01" for a in (1, 10) for s in (2, 4)}


def test_jobs_endpoints(live_server):
    with live_server.client() as http:
        assert http.get("/api/jobs/nope").status_code == 404
        assert http.post("/api/jobs/nope/cancel").status_code == 404
        r = upload(http, "c.json", json.dumps(skeleton_doc()).encode())
        job = wait_job(http, r.json()["job"]["id"])
        r = http.post(f"/api/jobs/{job['id']}/cancel")
        assert r.status_code == 409 and "succeeded" in r.json()["detail"]
        jobs = http.get("/api/jobs", params={"kind": "extract", "state": "succeeded"}).json()
        assert any(j["id"] == job["id"] for j in jobs)
        assert http.get("/api/jobs", params={"state": "bogus"}).status_code == 422


def test_ws_jobs_pushes_progress(live_server):
    from websockets.sync.client import connect
    from websockets.exceptions import ConnectionClosed

    bad = live_server.ws_url("/ws/jobs").replace(TOKEN, "wrong")
    with connect(bad) as ws:
        with pytest.raises(ConnectionClosed) as e:
            ws.recv(timeout=5)
        assert e.value.rcvd.code == 4401
    with connect(live_server.ws_url("/ws/jobs")) as ws:
        first = json.loads(ws.recv(timeout=5))
        assert first["type"] == "jobs"
        with live_server.client() as http:
            job_id = upload(http, "w.json", json.dumps(skeleton_doc()).encode()).json()["job"]["id"]
        states = []
        deadline = time.monotonic() + 60
        while time.monotonic() < deadline:
            msg = json.loads(ws.recv(timeout=30))
            if msg["type"] == "job" and msg["job"]["id"] == job_id:
                states.append(msg["job"]["state"])
                if msg["job"]["state"] in ("succeeded", "failed"):
                    break
        assert states[0] == "queued" and "running" in states and states[-1] == "succeeded", states


def test_events_log_filters(live_server):
    from gesturelets.app.storage import Storage

    # the streaming side writes through storage.add_events; here a second connection to the same database
    # (a source name of our own, since other tests' streams log events on the same server)
    src = f"ws:test-{time.time_ns()}"
    store = Storage(live_server.data_dir)
    t0 = time.time()
    store.add_events([{"track": 1, "label": "waving", "start": 10, "end": 40, "emitted": 44, "score": 2.5,
                       "probability": 0.9}], source=src, model_id="m1", time_s=t0 - 100)
    store.add_events([{"track": 2, "label": "clapping", "start": 50, "end": 70, "emitted": 72, "score": 1.0,
                       "probability": 0.6}, {"track": 1, "label": "clapping", "start": 80, "end": 99, "emitted": 101,
                                             "score": 1.5, "probability": 0.7}], source=src, time_s=t0)
    store.close()
    with live_server.client() as http:
        get = lambda **q: http.get("/api/events", params={"source": src, **q})  # noqa: E731
        evs = get().json()
        assert [e["label"] for e in evs] == ["clapping", "clapping", "waving"]
        assert evs[2]["emitted"] == 44 and evs[2]["model_id"] == "m1" and evs[2]["source"] == src
        assert evs[0]["id"] > evs[1]["id"] > evs[2]["id"]
        assert len(get(track=1).json()) == 2
        assert len(get(label="clapping", track=1).json()) == 1
        assert len(get(since=t0 - 10).json()) == 2
        since_iso = time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime(t0 - 10))
        assert len(get(since=since_iso).json()) == 2
        assert len(get(until=t0 - 10).json()) == 1
        assert len(get(limit=1).json()) == 1
        assert [e["id"] for e in get(after_id=evs[2]["id"]).json()] == [evs[0]["id"], evs[1]["id"]]
        r = get(since="yesterday")
        assert r.status_code == 422 and "since" in r.json()["detail"]


def test_upload_every_skeleton_format(live_server):
    from test_datasets import _msr_text, _ntu_text, _op_person  # the data helper's hand-made files

    buf = io.BytesIO()
    with zipfile.ZipFile(buf, "w") as zf:
        for f, people in enumerate([[_op_person(25, 100), _op_person(25, 280)], [_op_person(25, 101)],
                                    [_op_person(25, 102), _op_person(25, 280)]]):
            zf.writestr(f"run/clip_{f:012d}_keypoints.json", json.dumps({"version": 1.3, "people": people}))
    with live_server.client() as http:
        msr = upload_ready(http, "a10_s03_e02_skeleton.txt", _msr_text(3).encode())
        assert (msr["joint_set"], msr["frames"], msr["segments"]) == ("msr20", 3, 1)
        assert http.get(f"/api/clips/{msr['id']}/labels").json()["segments"][0]["label"] == "hand clap"
        ntu = upload_ready(http, "S002C003P008R001A023.skeleton", _ntu_text([[11], [11, 22], [22], [11, 22]]).encode())
        assert ntu["joint_set"] == "ntu25" and len(ntu["tracks"]) == 2 and ntu["segments"] == 2
        op = upload_ready(http, "openpose.zip", buf.getvalue())
        assert op["joint_set"] == "openpose18" and len(op["tracks"]) == 2 and op["frames"] == 3
        # broken ones fail their job with the loader's message
        r = upload(http, "a10_s03_e02_skeleton.txt", "\n".join(_msr_text(2).splitlines()[:30]).encode())
        job = wait_job(http, r.json()["job"]["id"])
        assert job["state"] == "failed" and "20-joint frames" in job["error"]
        r = upload(http, "notazip.zip", b"PK\x03\x04garbage")
        job = wait_job(http, r.json()["job"]["id"])
        assert job["state"] == "failed" and "zip" in job["error"]
        evil = io.BytesIO()
        with zipfile.ZipFile(evil, "w") as zf:
            zf.writestr("../../escape_keypoints.json", "{}")
        r = upload(http, "evil.zip", evil.getvalue())
        job = wait_job(http, r.json()["job"]["id"])
        assert job["state"] == "failed" and "outside the archive" in job["error"]
