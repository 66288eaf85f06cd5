"""Live streaming against the real server on 127.0.0.1 (uvicorn in a subprocess, real MoveNet on
onnxruntime): /ws/stream with JPEG and skeleton frames, latest-frame-wins, errors that keep the
stream, auth, a vanishing client, model switch, several streams on the pose workers, a clean stop
while streams run, server-side sources with two viewers, and the reference client
``gesturelets stream-client``."""
from __future__ import annotations

import asyncio
import contextlib
import json
import re
import socket
import time

import cv2
import httpx
import numpy as np
import pytest
from websockets.exceptions import ConnectionClosed
from websockets.sync.client import connect

from conftest import FIXTURES, REPO

CLIP = FIXTURES / "pose2sim_multiperson.mp4"
TIMEOUT = 60.0


# ---------------------------------------------------------------------------------------------
# helpers


def _frames(n: int, size: tuple[int, int] | None = None, ext: str = ".jpg") -> list[bytes]:
    cap = cv2.VideoCapture(str(CLIP))
    out = []
    while len(out) < n:
        ok, frame = cap.read()
        if not ok:
            cap.release()
            cap = cv2.VideoCapture(str(CLIP))
            continue
        if size is not None:
            frame = cv2.resize(frame, size, interpolation=cv2.INTER_AREA)
        out.append(cv2.imencode(ext, frame)[1].tobytes())
    cap.release()
    return out


@pytest.fixture(scope="module")
def jpeg_frames() -> list[bytes]:
    return _frames(50)


def ws(server, path: str = "/ws/stream", token: str | None = "default", **kw):
    url = server.ws_url(path) if token == "default" else (
        "ws" + server.base_url[4:] + path + (f"?token={token}" if token else ""))
    return connect(url, compression=None, max_size=None, open_timeout=TIMEOUT, close_timeout=5, **kw)


def recv(sock, timeout: float = TIMEOUT) -> dict:
    while True:
        raw = sock.recv(timeout=timeout)
        if isinstance(raw, str):
            return json.loads(raw)


def recv_until(sock, pred, timeout: float = TIMEOUT) -> tuple[dict, list[dict]]:
    """Messages until one satisfies ``pred``: (that message, the ones before it)."""
    seen = []
    deadline = time.monotonic() + timeout
    while True:
        msg = recv(sock, max(0.1, deadline - time.monotonic()))
        if pred(msg):
            return msg, seen
        seen.append(msg)


def send_frame(sock, frame_id, data: bytes) -> None:
    sock.send(json.dumps({"type": "frame", "frame_id": frame_id, "timestamp": time.time()}))
    sock.send(data)


def hello(sock, **fields) -> dict:
    sock.send(json.dumps({"type": "hello", **fields}))
    msg, _ = recv_until(sock, lambda m: m["type"] in ("ready", "error"))
    return msg


def active_streams(server, kind: str = "stream") -> float:
    text = httpx.get(server.base_url + "/metrics", headers=server.headers, timeout=10).text
    m = re.search(r'^gesturelets_active_streams\{kind="%s"\} ([0-9.e+-]+)$' % kind, text, re.M)
    return float(m.group(1)) if m else 0.0


def wait_for(fn, timeout: float = 30.0, every: float = 0.1):
    deadline = time.monotonic() + timeout
    while True:
        v = fn()
        if v:
            return v
        if time.monotonic() > deadline:
            return v
        time.sleep(every)


def doc_examples() -> list[dict]:
    text = (REPO / "openapi" / "websocket.md").read_text(encoding="utf-8")
    return [json.loads(block) for block in re.findall(r"```json\n(.*?)\n```", text, re.S)]


# ---------------------------------------------------------------------------------------------
# unit level: decoding and the slot


def test_jpeg_size_and_reduced_decode():
    from gesturelets.app.streaming.frames import FrameDecodeError, decode_frame, jpeg_size

    big = np.random.default_rng(0).integers(0, 255, (720, 1280, 3), dtype=np.uint8)
    data = cv2.imencode(".jpg", big)[1].tobytes()
    assert jpeg_size(data) == (1280, 720)
    image, size = decode_frame(data, target=(320, 240))
    assert size == (1280, 720)
    # 1280x720 fits 320x240 at 1/4 -> the decoder shrinks by 4, never below the fitted size (320x180)
    assert image.shape[:2] == (180, 320)
    image, size = decode_frame(data, target=(640, 480))
    assert image.shape[:2] == (360, 640) and size == (1280, 720)
    # portrait: the box is turned (240x320), so 1080x1920 fits at 1/6 -> decoded at 1/4 (270x480),
    # not at 1/8 (135x240, which the model would have to enlarge)
    tall = np.random.default_rng(1).integers(0, 255, (1920, 1080, 3), dtype=np.uint8)
    image, size = decode_frame(cv2.imencode(".jpg", tall)[1].tobytes(), target=(320, 240))
    assert size == (1080, 1920) and image.shape[:2] == (480, 270)
    png = cv2.imencode(".png", big[:100, :100])[1].tobytes()
    assert jpeg_size(png) is None
    image, size = decode_frame(png, target=(320, 240))
    assert image.shape[:2] == (100, 100) and size == (100, 100)
    for bad in (b"", b"\xff\xd8\xff\xe0garbage", b"hello"):
        with pytest.raises(FrameDecodeError):
            decode_frame(bad, target=(320, 240))


def test_stream_client_shrinks_frames_into_the_box_turned_like_them():
    from gesturelets.app.stream_client import _encode

    def encoded(h: int, w: int, size) -> tuple[int, int]:
        image = np.zeros((h, w, 3), dtype=np.uint8)
        out = cv2.imdecode(np.frombuffer(_encode(image, size, 80), dtype=np.uint8), cv2.IMREAD_COLOR)
        return out.shape[1], out.shape[0]

    assert encoded(1080, 1920, (320, 240)) == (320, 180)
    assert encoded(1920, 1080, (320, 240)) == (180, 320)  # portrait: 240x320, not 135x240
    assert encoded(1920, 1080, (240, 320)) == (180, 320)  # the box names its sides, either order
    assert encoded(200, 100, (320, 240)) == (100, 200)  # never enlarged
    assert encoded(1920, 1080, None) == (1080, 1920)


def test_latest_slot_replaces_and_counts():
    from gesturelets.app.streaming.slot import LatestSlot

    async def main():
        slot = LatestSlot(merge=lambda old, new: {"n": new["n"], "events": old["events"] + new["events"]})
        assert slot.put({"n": 1, "events": ["a"]}) is False
        assert slot.put({"n": 2, "events": []}) is True
        assert slot.put({"n": 3, "events": ["c"]}) is True
        assert slot.dropped == 2
        item = await slot.get()
        assert item == {"n": 3, "events": ["a", "c"]}  # newest wins, events of the replaced ones kept
        waiter = asyncio.ensure_future(slot.get())
        await asyncio.sleep(0.01)
        assert not waiter.done()
        slot.put({"n": 4, "events": []})
        assert (await waiter)["n"] == 4
        slot.close()
        assert await slot.get() is None
        assert slot.put({"n": 5, "events": []}) is False
    asyncio.run(main())


def test_pose_workers_and_their_sessions_threads(monkeypatch):
    """GESTURE_STREAM_WORKERS workers (default one per core); while frames wait for a worker, the pose
    sessions have the cores divided among the workers as threads, otherwise the default sessions';
    GESTURE_INTRA_OP_THREADS sets both (one session)."""
    from gesturelets.app.settings import Settings
    from gesturelets.app.streaming.service import StreamService
    from gesturelets.inference.sessions import cpu_cores

    def threads(model) -> int:
        return model.session.get_session_options().intra_op_num_threads

    monkeypatch.delenv("GESTURE_INTRA_OP_THREADS", raising=False)
    monkeypatch.delenv("GESTURE_STREAM_WORKERS", raising=False)
    services = []

    def service(**kw) -> StreamService:
        services.append(StreamService(Settings(), **kw))
        return services[-1]

    try:
        assert service().workers == cpu_cores()
        monkeypatch.setenv("GESTURE_STREAM_WORKERS", "3")
        assert service().workers == services[-1].scheduler.workers == 3
        svc = service(workers=2)
        shared, wide = svc.pose_model("movenet", crowded=True), svc.pose_model("movenet")
        assert threads(shared) == svc.pose_threads(crowded=True) == max(1, cpu_cores() // 2)
        assert threads(wide) == svc.pose_threads() == max(threads(shared), min(4, cpu_cores()))
        assert (shared is wide) == (threads(shared) == threads(wide))
        monkeypatch.setenv("GESTURE_INTRA_OP_THREADS", "3")
        pinned = service(workers=2)
        assert pinned.pose_threads() == pinned.pose_threads(crowded=True) == 3
        assert pinned.pose_model("movenet") is pinned.pose_model("movenet", crowded=True)
        assert threads(pinned.pose_model("movenet")) == 3
    finally:
        for svc in services:
            svc.scheduler.close()
            svc.pool.shutdown()


def test_websocket_md_examples_are_valid_messages():
    from gesturelets.app.streaming.protocol import FrameHeader, HelloMessage, SkeletonsMessage

    examples = doc_examples()
    types = {e["type"] for e in examples}
    assert {"hello", "config", "frame", "skeletons", "ping", "ready", "result", "error", "pong"} <= types
    for e in examples:
        if e["type"] in ("hello", "config"):
            HelloMessage.model_validate(e)
        elif e["type"] == "frame" and "image" not in e:  # (the viewer's preview frame is server -> client)
            FrameHeader.model_validate(e)
        elif e["type"] == "skeletons":
            msg = SkeletonsMessage.model_validate(e)
            assert all(len(p.keypoints) == 17 for p in msg.people)


# ---------------------------------------------------------------------------------------------
# /ws/stream


def test_stream_jpeg_frames_people_with_stable_track_ids(live_server, jpeg_frames):
    results = []
    with ws(live_server) as sock:
        ready = hello(sock)
        assert ready["type"] == "ready" and ready["pose_model"] == "movenet" and ready["joint_set"] == "coco17"
        for i, data in enumerate(jpeg_frames[:30]):
            send_frame(sock, i, data)  # one at a time: nothing is dropped
            msg, _ = recv_until(sock, lambda m: m["type"] in ("result", "error"))
            assert msg["type"] == "result", msg
            results.append(msg)
    assert [r["frame_id"] for r in results] == list(range(30))
    assert all(r["dropped"] == 0 for r in results)
    last = results[-1]
    assert (last["width"], last["height"]) == (360, 640)  # original size (decoded at half size inside)
    assert last["server_ms"] > 0 and last["queue_ms"] >= 0 and last["timestamp"] > 0
    # the documented result example has exactly the fields the server sends
    doc_result = next(e for e in doc_examples() if e["type"] == "result" and "source" not in e)
    assert set(last) == set(doc_result)
    assert set(last["people"][0]) == set(doc_result["people"][0])
    counts: dict[int, int] = {}
    ys = []
    for r in results:
        for p in r["people"]:
            assert isinstance(p["track"], int) and len(p["keypoints"]) == 17
            x0, y0, x1, y1 = p["box"]
            assert 0 <= x0 <= x1 <= 360 + 1 and 0 <= y0 <= y1 <= 640 + 1
            ys += [kp[1] for kp in p["keypoints"] if kp is not None]
            counts[p["track"]] = counts.get(p["track"], 0) + 1
    # the clip shows 2-3 people; the tracker keeps at least two ids for most of it
    assert sum(1 for c in counts.values() if c >= 20) >= 2, counts
    assert max(ys) > 320  # keypoints in original pixels, not in the half-size decode


def test_openpose_stream_and_joint_mapping(live_server, jpeg_frames):
    from gesturelets.recognition.live import stream_mapping

    m = stream_mapping("openpose18", "coco17").order
    assert m is not None and len(m) == 17 and m[0] == 0 and m[5] == 5 and m[6] == 2  # nose; l/r shoulder
    assert stream_mapping("coco17", "openpose18") is None  # coco17 has no neck
    with ws(live_server) as sock:
        ready = hello(sock, pose_model="openpose")
        assert ready["pose_model"] == "openpose" and ready["joint_set"] == "openpose18"
        people = 0
        for i, data in enumerate(jpeg_frames[:6]):
            send_frame(sock, i, data)
            msg, before = recv_until(sock, lambda m: m["type"] in ("result", "error"))
            assert msg["type"] == "result", msg
            assert not [m for m in before if m["type"] == "error"]  # the coco17 gesture model still applies
            assert msg["joint_set"] == "openpose18"
            assert all(len(p["keypoints"]) == 18 for p in msg["people"])
            people += len(msg["people"])
        assert people > 0


def test_undecodable_frame_and_bad_messages_keep_the_stream(live_server, jpeg_frames):
    with ws(live_server) as sock:
        hello(sock)
        send_frame(sock, "broken", b"\xff\xd8\xff\xe0 this is not a jpeg")
        err, _ = recv_until(sock, lambda m: m["type"] in ("error", "result"))
        assert err["type"] == "error" and err["frame_id"] == "broken" and "JPEG or PNG" in err["message"]
        sock.send("{not json")
        err = recv(sock)
        assert err["type"] == "error" and "JSON" in err["message"]
        sock.send(json.dumps({"type": "dance"}))
        err = recv(sock)
        assert err["type"] == "error" and "unknown message type" in err["message"]
        sock.send(json.dumps({"type": "skeletons", "joint_set": "coco99", "people": []}))
        err = recv(sock)
        assert err["type"] == "error" and "coco99" in err["message"]
        sock.send(json.dumps({"type": "hello", "pose_model": "nonet"}))
        err = recv(sock)
        assert err["type"] == "error" and "movenet" in err["message"]
        sock.send(json.dumps({"type": "ping", "timestamp": 1.5}))
        assert recv(sock) == {"type": "pong", "timestamp": 1.5, "server_time": pytest.approx(time.time(), abs=60)}
        send_frame(sock, "good", jpeg_frames[0])
        msg, _ = recv_until(sock, lambda m: m["type"] == "result")
        assert msg["frame_id"] == "good" and msg["dropped"] == 0
        # a binary frame without a header gets the server's frame counter as id
        sock.send(jpeg_frames[1])
        msg, _ = recv_until(sock, lambda m: m["type"] == "result")
        assert msg["frame_id"] == 2 and msg["timestamp"] is None


def test_latest_frame_wins_drops_are_counted_and_latency_stays_bounded(live_server):
    frames = _frames(120, size=(640, 480))  # larger frames: a bit more work each
    with ws(live_server) as sock:
        hello(sock)
        for i, data in enumerate(frames):  # flood: far faster than frames can be processed
            send_frame(sock, i, data)
        last, before = recv_until(sock, lambda m: m["type"] == "result" and m["frame_id"] == len(frames) - 1)
    results = [m for m in before if m["type"] == "result"] + [last]
    ids = [r["frame_id"] for r in results]
    assert ids == sorted(ids) and len(set(ids)) == len(ids)  # in order, each once
    assert last["dropped"] > 0
    assert last["dropped"] + len(results) == len(frames)  # every frame either answered or dropped
    drops = [r["dropped"] for r in results]
    assert drops == sorted(drops)
    # bounded: a frame waits for at most the one in progress, never for a queue of them; a queue of
    # 120 frames would make the last ones wait ~100 processing times
    worst_wait = max(r["queue_ms"] for r in results)
    worst_work = max(r["server_ms"] for r in results)
    assert worst_wait < 3 * worst_work + 500, (worst_wait, worst_work)


def test_wrong_or_missing_token_is_refused_with_4401(live_server):
    for token, reason in (("nope", "wrong token"), (None, "missing token")):
        with ws(live_server, token=token) as sock:
            with pytest.raises(ConnectionClosed) as info:
                sock.recv(timeout=TIMEOUT)
        assert info.value.rcvd.code == 4401
        assert reason in info.value.rcvd.reason
    with ws(live_server, path="/ws/sources/whatever", token="nope") as sock:
        with pytest.raises(ConnectionClosed) as info:
            sock.recv(timeout=TIMEOUT)
    assert info.value.rcvd.code == 4401


def test_vanished_client_frees_its_stream_and_others_keep_going(live_server, jpeg_frames):
    assert wait_for(lambda: active_streams(live_server) == 0)
    with ws(live_server) as other:
        hello(other)
        with ws(live_server) as abrupt:
            hello(abrupt)
            for i, data in enumerate(jpeg_frames[:10]):
                send_frame(abrupt, i, data)
            assert active_streams(live_server) == 2
            # drop the TCP connection without a close handshake (a tablet losing Wi-Fi): RST, no close frame
            abrupt.socket.setsockopt(socket.SOL_SOCKET, socket.SO_LINGER, b"\x01\x00\x00\x00\x00\x00\x00\x00")
            abrupt.socket.close()
            assert wait_for(lambda: active_streams(live_server) == 1), active_streams(live_server)
        for i, data in enumerate(jpeg_frames[:5]):
            send_frame(other, i, data)
            msg, _ = recv_until(other, lambda m: m["type"] == "result")
            assert msg["frame_id"] == i
    assert wait_for(lambda: active_streams(live_server) == 0)


def _gesture_stream(seed: int = 3):
    from gesturelets.recognition.synthetic import generate_streams

    seq = generate_streams(1, seed=seed, gestures_per_stream=(4, 4), distractors=0.0)[0]
    track = seq.tracks[0]
    return seq, track


def test_skeleton_frames_produce_gesture_events(live_server):
    seq, track = _gesture_stream()
    truth = [s for s in seq.segments if s.label not in ("neutral",) and not s.label.startswith("other:")]
    assert truth
    events = []
    # the synthetic stream's gestures are the synthetic model's to find (the research default is
    # measured on real recordings; docs/accuracy.md)
    with live_server.client() as http:
        synthetic = next(m for m in http.get("/api/models").json() if m["name"] == "synthetic")
    with ws(live_server) as sock:
        ready = hello(sock, model=synthetic["id"])
        assert ready["model"] is not None, "the server has no gesture model"
        labels = set(ready["model"]["labels"])
        t0 = time.time()
        for t, kp in enumerate(np.asarray(track.keypoints, dtype=np.float64)):
            rows = [None if not np.isfinite(x) or s <= 0 else [float(x), float(y), float(s)] for x, y, s in kp]
            # the camera's clock: a model with its own frame rate re-times the frames by it
            sock.send(json.dumps({"type": "skeletons", "frame_id": t, "timestamp": t0 + t / seq.fps,
                                  "joint_set": seq.joint_set, "width": seq.width, "height": seq.height,
                                  "people": [{"keypoints": rows}]}))
            msg, _ = recv_until(sock, lambda m: m["type"] in ("result", "error"))
            assert msg["type"] == "result", msg
            assert msg["frame_index"] == t and msg["dropped"] == 0
            events += msg["events"]
    assert events, "no gesture event in a stream of four synthetic gestures"
    for ev in events:
        assert set(ev) >= {"track", "label", "start", "end", "emitted", "score", "probability"}
        assert ev["label"] in labels and ev["start"] < ev["end"] <= ev["emitted"] + 1
    # at least one event overlaps a true gesture of the same label
    hits = [ev for ev in events for s in truth if ev["label"] == s.label and ev["start"] < s.end and s.start < ev["end"]]
    assert hits, (events, [(s.label, s.start, s.end) for s in truth])
    # and they were written to the event log
    with live_server.client() as http:
        logged = http.get("/api/events", params={"limit": 200}).json()
    items = logged if isinstance(logged, list) else logged.get("events", logged.get("items", []))
    assert any(e.get("source", "").startswith("ws:") and e["label"] == events[0]["label"] for e in items), items[:3]


def test_gestures_of_interest_filter_and_unknown_gesture(live_server):
    with ws(live_server) as sock:
        ready = hello(sock)
        labels = ready["model"]["labels"]
        err = hello(sock, gestures=["moonwalk"])
        assert err["type"] == "error" and "moonwalk" in err["message"] and labels[0] in err["message"]
        ready = hello(sock, gestures=[labels[0]], min_probability=0.5, client="pepper-app/1.0")
        assert ready["gestures"] == [labels[0]] and ready["min_probability"] == 0.5
        assert ready["ignored_fields"] == ["client"]
        # config mid-stream: fields not given keep their value
        sock.send(json.dumps({"type": "config", "min_probability": 0.9}))
        ready, _ = recv_until(sock, lambda m: m["type"] in ("ready", "error"))
        assert ready["reason"] == "config" and ready["gestures"] == [labels[0]] and ready["min_probability"] == 0.9
        sock.send(_frames(1)[0])
        msg, _ = recv_until(sock, lambda m: m["type"] == "result")
        assert msg["frame_id"] == 0


def test_model_switch_mid_stream_keeps_the_connection(live_server, jpeg_frames):
    with live_server.client() as http:
        models = http.get("/api/models").json()
        original = next(m for m in models if m["active"])
        archive = http.get(f"/api/models/{original['id']}/export")
        assert archive.status_code == 200
        r = http.post("/api/models/import", files={"file": ("copy.zip", archive.content, "application/zip")})
        assert r.status_code == 201, r.text
        copy = r.json()
        try:
            with ws(live_server) as follower, ws(live_server) as pinned:
                assert hello(follower)["model"]["id"] == original["id"]
                assert hello(pinned, model=original["id"])["model"]["follows_active"] is False
                for i in range(3):
                    for sock in (follower, pinned):
                        send_frame(sock, i, jpeg_frames[i])
                        msg, _ = recv_until(sock, lambda m: m["type"] == "result")
                        assert msg["model"] == original["id"]
                assert http.post(f"/api/models/{copy['id']}/activate").status_code == 200
                for i in range(3, 6):
                    send_frame(follower, i, jpeg_frames[i])
                    send_frame(pinned, i, jpeg_frames[i])
                    f_msg, f_before = recv_until(follower, lambda m: m["type"] == "result")
                    p_msg, _ = recv_until(pinned, lambda m: m["type"] == "result")
                    assert p_msg["model"] == original["id"]  # pinned by its hello
                    assert f_msg["model"] == copy["id"] and f_msg["frame_id"] == i  # switched, same socket
                    if i == 3:
                        assert [m["reason"] for m in f_before if m["type"] == "ready"] == ["model_changed"]
                    assert f_msg["people"] and all(isinstance(p["track"], int) for p in f_msg["people"])
        finally:
            http.post(f"/api/models/{original['id']}/activate")
            http.delete(f"/api/models/{copy['id']}")


# ---------------------------------------------------------------------------------------------
# server-side sources


def test_file_source_broadcasts_to_two_viewers(live_server):
    with live_server.client() as http:
        assert http.post("/api/sources", json={"kind": "file", "uri": str(CLIP)},
                         headers={"Authorization": "Bearer wrong"}).status_code == 401
        r = http.post("/api/sources", json={"kind": "file", "uri": str(FIXTURES / "missing.mp4")})
        assert r.status_code == 400 and "missing.mp4" in r.json()["detail"]
        r = http.post("/api/sources", json={"kind": "webcam", "uri": "front"})
        assert r.status_code == 400 and "index" in r.json()["detail"]
        r = http.post("/api/sources", json={"kind": "file", "uri": str(CLIP), "name": "fixture", "loop": True})
        assert r.status_code == 201, r.text
        src = r.json()
        assert src["name"] == "fixture" and src["state"] in ("connecting", "running")
        sid = src["id"]
        try:
            with ws(live_server, f"/ws/sources/{sid}") as a, ws(live_server, f"/ws/sources/{sid}") as b, \
                    ws(live_server, f"/ws/sources/{sid}?preview=1") as p:
                # a previewing viewer gets the processed frame (a JPEG) right before its result
                assert recv(p)["type"] == "ready"
                frame, _ = recv_until(p, lambda m: m["type"] == "frame")
                after = recv(p)
                assert after["type"] == "result" and after["frame_index"] == frame["frame_index"]
                import base64
                img = cv2.imdecode(np.frombuffer(base64.b64decode(frame["image"]), np.uint8), cv2.IMREAD_COLOR)
                assert img is not None and img.shape[0] <= 320  # shrunk early to the model's size
                assert (frame["width"], frame["height"]) == (360, 640)
                got = {}
                for name, sock in (("a", a), ("b", b)):
                    ready = recv(sock)
                    assert ready["type"] == "ready" and ready["source"] == sid and ready["state"]["id"] == sid
                for name, sock in (("a", a), ("b", b)):
                    results = []
                    while len(results) < 8:
                        msg = recv(sock)
                        if msg["type"] == "result":
                            results.append(msg)
                    got[name] = results
                for results in got.values():
                    assert all(m["source"] == sid and (m["width"], m["height"]) == (360, 640) for m in results)
                    assert any(m["people"] for m in results)
                # the same frames reach both viewers
                assert {m["frame_index"] for m in got["a"]} & {m["frame_index"] for m in got["b"]}
                info = http.get(f"/api/sources/{sid}").json()
                assert info["state"] == "running" and info["viewers"] == 3 and info["frames"] >= 8
                assert info["fps"] > 0 and info["input_fps"] == pytest.approx(30.0)
                assert any(s["id"] == sid for s in http.get("/api/sources").json())
                assert http.delete(f"/api/sources/{sid}").status_code == 204
                for sock in (a, b, p):
                    with pytest.raises(ConnectionClosed) as closed:
                        while True:
                            sock.recv(timeout=TIMEOUT)
                    assert closed.value.rcvd.code == 1001
        finally:
            http.delete(f"/api/sources/{sid}")
        assert http.get(f"/api/sources/{sid}").status_code == 404
        assert wait_for(lambda: active_streams(live_server, "viewer") == 0)
        with ws(live_server, f"/ws/sources/{sid}") as gone:
            with pytest.raises(ConnectionClosed) as closed:
                gone.recv(timeout=TIMEOUT)
            assert closed.value.rcvd.code == 4404


def test_file_source_without_loop_stops_at_the_end(live_server):
    fisheye = {"K": [[300.0, 0.0, 180.0], [0.0, 300.0, 320.0], [0.0, 0.0, 1.0]], "D": [0.02, 0.0, 0.0, 0.0],
               "size": [360, 640]}
    with live_server.client() as http:
        r = http.post("/api/sources", json={"kind": "file", "uri": str(CLIP), "fisheye": {**fisheye, "K": [[1, 0]]}})
        assert r.status_code == 422 and "K" in r.json()["detail"]
        r = http.post("/api/sources", json={"kind": "file", "uri": str(CLIP), "fisheye": fisheye})
        assert r.status_code == 201, r.text
        assert r.json()["fisheye"] is True
        sid = r.json()["id"]
        try:
            # every frame of the 50-frame clip is either processed or dropped, then the source stops
            info = wait_for(lambda: (lambda i: i if i["state"] == "stopped" and i["frames"] + i["dropped"] == 50
                                     else None)(http.get(f"/api/sources/{sid}").json()), timeout=60)
            assert info, http.get(f"/api/sources/{sid}").json()
            assert info["frames"] > 0 and info["error"] is None
        finally:
            http.delete(f"/api/sources/{sid}")


def test_unreachable_camera_is_retried_with_backoff(live_server):
    with socket.socket() as s:  # a port nobody listens on
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    with live_server.client() as http:
        r = http.post("/api/sources", json={"kind": "url", "uri": f"http://user:secret@127.0.0.1:{port}/cam.mjpg"})
        assert r.status_code == 201, r.text
        sid = r.json()["id"]
        assert "secret" not in r.text
        try:
            info = wait_for(lambda: (lambda i: i if i["retries"] >= 2 else None)(
                http.get(f"/api/sources/{sid}").json()), timeout=60)
            assert info, http.get(f"/api/sources/{sid}").json()
            assert info["state"] in ("retrying", "connecting") and info["error"]
            assert info["frames"] == 0
            assert "secret" not in json.dumps(info)
        finally:
            assert http.delete(f"/api/sources/{sid}").status_code == 204


@pytest.fixture
def http_stream_url():
    """An http:// video URL served locally: OpenCV's FFmpeg reads it like a network camera, and it
    "drops" at the end of the clip (a camera that fails)."""
    import functools
    import http.server
    import threading

    handler = functools.partial(http.server.SimpleHTTPRequestHandler, directory=str(FIXTURES))
    server = http.server.ThreadingHTTPServer(("127.0.0.1", 0), handler)
    thread = threading.Thread(target=server.serve_forever, daemon=True)
    thread.start()
    yield f"http://127.0.0.1:{server.server_address[1]}/sports2d_4x3.mp4"
    server.shutdown()
    server.server_close()


def test_url_source_that_ends_is_reconnected(live_server, http_stream_url):
    with live_server.client() as http:
        r = http.post("/api/sources", json={"kind": "url", "uri": http_stream_url, "name": "net cam"})
        assert r.status_code == 201, r.text
        sid = r.json()["id"]
        try:
            # 60 frames a pass: more than that read means the stream was reopened after it ended
            info = wait_for(lambda: (lambda i: i if i["frames"] + i["dropped"] > 70 else None)(
                http.get(f"/api/sources/{sid}").json()), timeout=90)
            assert info, http.get(f"/api/sources/{sid}").json()
            assert info["state"] in ("running", "retrying", "connecting") and (info["width"], info["height"]) == (640, 480)
        finally:
            http.delete(f"/api/sources/{sid}")


# ---------------------------------------------------------------------------------------------
# several streams on the pose workers


def worker_frames(server) -> dict[str, float]:
    response = httpx.get(server.base_url + "/metrics", headers=server.headers, timeout=10)
    assert response.status_code == 200, response.text
    text = response.text
    return {w: float(v) for w, v in re.findall(r'^gesturelets_pose_worker_frames_total\{worker="(\d+)"\} '
                                               r'([0-9.e+-]+)$', text, re.M)}


def test_streams_share_the_pose_workers_each_in_order_none_twice(server_factory, jpeg_frames):
    """Two pose workers, four streams flooding at once: each stream's results come in order, every
    frame is answered once or counted dropped, both workers ran frames, and the workers ran exactly
    the frames answered (none twice). A fifth stream sending one frame at a time meanwhile gets
    every frame answered and none dropped: no stream waits behind another's backlog."""
    srv = server_factory(GESTURE_STREAM_WORKERS="2")
    n = 40
    with contextlib.ExitStack() as stack:
        socks = [stack.enter_context(ws(srv)) for _ in range(4)]
        for sock in socks:
            assert hello(sock)["type"] == "ready"
        with ws(srv) as paced:
            hello(paced)
            for i in range(n):
                for sock in socks:
                    send_frame(sock, i, jpeg_frames[i % len(jpeg_frames)])
            for i in range(8):
                send_frame(paced, i, jpeg_frames[i])
                msg, _ = recv_until(paced, lambda m: m["type"] in ("result", "error"))
                assert msg["type"] == "result" and msg["frame_id"] == i and msg["dropped"] == 0, msg
            total = 8
            for sock in socks:
                last, before = recv_until(sock, lambda m: m["type"] == "result" and m["frame_id"] == n - 1)
                assert not [m for m in before if m["type"] == "error" and not m.get("warning")], before
                ids = [m["frame_id"] for m in before if m["type"] == "result"] + [last["frame_id"]]
                assert ids == sorted(set(ids)), ids
                assert last["dropped"] + len(ids) == n
                total += len(ids)
    per_worker = worker_frames(srv)
    assert set(per_worker) == {"0", "1"} and min(per_worker.values()) > 0, per_worker
    assert sum(per_worker.values()) == total


def test_server_stops_cleanly_while_streams_run(server_factory, jpeg_frames):
    srv = server_factory(GESTURE_STREAM_WORKERS="2")
    with contextlib.ExitStack() as stack:
        socks = [stack.enter_context(ws(srv)) for _ in range(3)]
        for sock in socks:
            hello(sock)
        for i in range(20):
            for sock in socks:
                send_frame(sock, i, jpeg_frames[i])
        for sock in socks:
            recv_until(sock, lambda m: m["type"] == "result")  # frames are being processed
        srv.stop()
        assert srv.process.returncode == 0, srv.log_tail()
        assert "Traceback" not in srv.log_tail(100_000), srv.log_tail()
        for sock in socks:
            with pytest.raises(ConnectionClosed):
                while True:
                    sock.recv(timeout=TIMEOUT)


# ---------------------------------------------------------------------------------------------
# the reference client


def test_stream_client_reports_latency_and_counts(live_server, capsys):
    from gesturelets.app.cli import main

    url = "ws" + live_server.base_url[4:] + "/ws/stream"
    rc = main(["stream-client", str(CLIP), "--url", url, "--token", live_server.token, "--fps", "15",
               "--frames", "20", "--clients", "2", "--quiet"])
    out = capsys.readouterr().out.strip().splitlines()
    assert rc == 0
    summary = json.loads(out[-1])
    assert summary["frames_sent"] == 40 and summary["clients"] == 2 and not summary["failed_clients"]
    assert summary["results"] + summary["frames_dropped"] + summary["errors"] == 40
    lat = summary["latency_ms"]
    assert 0 < lat["p50"] <= lat["p95"] <= lat["p99"]
    assert summary["fps"] > 0 and summary["server_rss_mb"]["after"] > 0


def test_stream_client_from_a_network_camera(live_server, http_stream_url, capsys):
    from gesturelets.app.cli import main

    url = "ws" + live_server.base_url[4:] + "/ws/stream"
    rc = main(["stream-client", http_stream_url, "--url", url, "--token", live_server.token, "--fps", "15",
               "--frames", "10"])
    assert rc == 0
    summary = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    assert 0 < summary["frames_sent"] <= 10 and summary["results"] > 0


def test_stream_client_skeleton_file_and_bad_token(live_server, tmp_path, capsys):
    from gesturelets.app.cli import main
    from gesturelets.skeletons.sequence_file import write_skeleton_file

    seq, _ = _gesture_stream()
    path = tmp_path / "stream.json"
    write_skeleton_file(seq, path)
    url = "ws" + live_server.base_url[4:] + "/ws/stream"
    rc = main(["stream-client", str(path), "--url", url, "--token", live_server.token, "--fps", "200",
               "--frames", "60"])
    assert rc == 0
    summary = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    assert summary["source"]["kind"] == "skeletons" and summary["frames_sent"] == 60
    assert summary["results"] > 0
    rc = main(["stream-client", str(path), "--url", url, "--token", "wrong", "--frames", "5"])
    assert rc == 2
    assert "4401" in capsys.readouterr().err


def test_model_switch_sends_the_events_the_old_model_held():
    # a gesture the old model has detected but holds until the rest of the gesture has been seen
    # (events are widened forwards) must reach the client when the model is switched, not be lost
    from gesturelets.app.streaming.processor import FrameProcessor, GestureRef, StreamConfig
    from gesturelets.inference.types import Person, TrackedPerson
    from gesturelets.recognition.model_io import load_shipped_model
    from gesturelets.recognition.online import OnlineDetector

    model = load_shipped_model("synthetic")
    seq, track = _gesture_stream()
    kp = np.asarray(track.keypoints, dtype=np.float32)
    # the frame at which the default model holds an event, found by running its detector here
    det = OnlineDetector(model)
    held_at = None
    for f in range(len(kp)):
        det.update(f, {0: kp[f]})
        if det._core._pending:
            held_at = f
            (_, c, start, *_), = next(iter(det._core._pending.values()))
            held = (str(model.labels[c]), start)
            break
    assert held_at is not None, "no held event in the stream: the model widens no event forwards"

    class Service:
        version = 1

        def gesture_model(self, model_id):
            return GestureRef(model_id="m", name="default", model=model, version=self.version)
    service = Service()
    proc = FrameProcessor(service, StreamConfig(pose_model="movenet"))
    people = lambda f: [TrackedPerson(track_id=0, person=Person(keypoints=kp[f], box=(0, 0, 1, 1), score=1.0))]  # noqa: E731
    sent = []
    for f in range(held_at + 1):
        proc._ensure_detector()
        sent += proc._detect(f, people(f), "coco17", [])
    service.version = 2  # the active model changes (a new version of it)
    assert proc._ensure_detector()
    after = proc._detect(held_at + 1, people(held_at + 1), "coco17", [])
    assert not [e for e in sent if (e["label"], e["start"]) == held]
    got = [e for e in after if (e["label"], e["start"]) == held]  # sent with the first frame after the switch
    assert got and got[0]["emitted"] == held_at and got[0]["end"] <= held_at + 1, (held, after)


def test_a_stream_started_while_the_detector_compiles_sends_skeletons_then_detects():
    # the first start after an install compiles the detector's kernels in the background: a stream
    # must not wait for it (skeletons flow, one warning) and detects gestures once it is done
    from gesturelets.app.streaming.processor import FrameProcessor, GestureRef, StreamConfig
    from gesturelets.inference.types import Person, TrackedPerson
    from gesturelets.recognition import online
    from gesturelets.recognition.model_io import load_shipped_model

    model = load_shipped_model("synthetic")

    class Service:
        def gesture_model(self, model_id):
            return GestureRef(model_id="m", name="default", model=model, version=1)
    proc = FrameProcessor(Service(), StreamConfig(pose_model="movenet"))
    _, track = _gesture_stream()
    kp = np.asarray(track.keypoints, dtype=np.float32)
    people = lambda f: [TrackedPerson(track_id=0, person=Person(keypoints=kp[f], box=(0, 0, 1, 1), score=1.0))]  # noqa: E731
    online._warming[0] += 1  # as a warm-up in progress counts itself
    try:
        for f in range(5):
            assert proc._ensure_detector() is False
            assert proc._detect(f, people(f), "coco17", []) == []
        assert proc.live.detector is None
        assert len(proc.warnings) == 1 and "being compiled" in proc.warnings[0]
    finally:
        online._warming[0] -= 1
    assert proc._ensure_detector() is False  # detection starting late is not a model switch
    assert proc.live.detector is not None
    events = []
    for f in range(5, len(kp)):
        events += proc._detect(f, people(f), "coco17", [])
    assert events, "no gesture detected after the warm-up"
    assert len(proc.warnings) == 1


def test_a_source_stops_and_starts_again_with_its_viewer_connected(live_server):
    """Stop halts the reading and processing (frames stop counting, no events), the viewer stays and
    is told; start resumes it. The add-source gesture settings are the source's."""
    with live_server.client() as http:
        labels = next(m for m in http.get("/api/models").json() if m["active"])["labels"]
        r = http.post("/api/sources", json={"kind": "file", "uri": str(CLIP), "loop": True, "gestures": labels[:2],
                                            "min_probability": 0.4, "min_probabilities": {labels[0]: 0.8},
                                            "refractory_s": 3.0})
        assert r.status_code == 201, r.text
        src = r.json()
        assert (src["gestures"], src["min_probability"], src["min_probabilities"], src["refractory_s"]) == (
            labels[:2], 0.4, {labels[0]: 0.8}, 3.0)
        sid = src["id"]
        try:
            r = http.post("/api/sources", json={"kind": "file", "uri": str(CLIP), "min_probabilities": {"moonwalk": 0.5}})
            assert r.status_code == 400 and "moonwalk" in r.json()["detail"]
            with ws(live_server, f"/ws/sources/{sid}") as viewer:
                ready = recv(viewer)
                assert ready["type"] == "ready" and ready["refractory_s"] == 3.0
                assert ready["min_probabilities"] == {labels[0]: 0.8}
                recv_until(viewer, lambda m: m["type"] == "result")
                running = active_streams(live_server, "source")   # other tests' sources may run beside it
                r = http.post(f"/api/sources/{sid}/stop")
                assert r.status_code == 200 and r.json()["state"] == "stopped"
                recv_until(viewer, lambda m: m["type"] == "state" and m["state"] == "stopped")
                frames = http.get(f"/api/sources/{sid}").json()["frames"]
                time.sleep(1.0)
                info = http.get(f"/api/sources/{sid}").json()
                assert info["frames"] == frames and info["state"] == "stopped" and info["viewers"] == 1
                assert active_streams(live_server, "source") == running - 1
                r = http.post(f"/api/sources/{sid}/start")
                assert r.status_code == 200 and r.json()["state"] in ("connecting", "running")
                msg, _ = recv_until(viewer, lambda m: m["type"] == "result")
                assert msg["source"] == sid
                assert wait_for(lambda: http.get(f"/api/sources/{sid}").json()["frames"] > frames)
                assert active_streams(live_server, "source") == running
                for _ in range(3):   # at once, while a frame may be on a pose worker: it finishes first
                    assert http.post(f"/api/sources/{sid}/stop").json()["state"] == "stopped"
                    assert http.post(f"/api/sources/{sid}/start").status_code == 200
                frames = http.get(f"/api/sources/{sid}").json()["frames"]
                assert wait_for(lambda: http.get(f"/api/sources/{sid}").json()["frames"] > frames + 5)
                info = http.get(f"/api/sources/{sid}").json()
                assert info["state"] == "running" and info["error"] is None, info
                assert active_streams(live_server, "source") == running
            assert http.post("/api/sources/nope/stop").status_code == 404
            assert http.post(f"/api/sources/{sid}/stop", headers={"Authorization": "Bearer wrong"}).status_code == 401
        finally:
            http.delete(f"/api/sources/{sid}")


def test_stream_refractory_time_and_per_gesture_minimum_in_hello(live_server):
    with ws(live_server) as sock:
        labels = hello(sock)["model"]["labels"]
        ready = hello(sock, refractory_s=2.5, min_probabilities={labels[0]: 0.9})
        assert ready["type"] == "ready" and ready["refractory_s"] == 2.5 and ready["min_probabilities"] == {labels[0]: 0.9}
        sock.send(json.dumps({"type": "config", "min_probability": 0.3}))   # the others are kept
        ready, _ = recv_until(sock, lambda m: m["type"] in ("ready", "error"))
        assert ready["refractory_s"] == 2.5 and ready["min_probabilities"] == {labels[0]: 0.9}
        for bad, why in (({"refractory_s": -1}, "refractory_s"), ({"min_probabilities": {labels[0]: 2}}, "between 0 and 1"),
                         ({"min_probabilities": {"moonwalk": 0.5}}, "moonwalk")):
            err = hello(sock, **bad)
            assert err["type"] == "error" and why in err["message"], err


def test_a_streams_refractory_time_holds_back_a_persons_repeated_gesture():
    """The stream's config reaches its detector: the same gestures played twice in a row by one person
    give no second event of a gesture within the refractory time, by the frames' own clock."""
    from gesturelets.app.streaming.processor import FrameProcessor, GestureRef, StreamConfig
    from gesturelets.inference.types import Person, TrackedPerson
    from gesturelets.recognition.model_io import load_default_model

    model = load_default_model()
    _, track = _gesture_stream()
    kp = np.asarray(track.keypoints, dtype=np.float32)
    kp = np.concatenate([kp, kp])

    class Service:
        def gesture_model(self, model_id):
            return GestureRef(model_id="m", name="default", model=model, version=1)

    def events(refractory_s):
        proc = FrameProcessor(Service(), StreamConfig(pose_model="movenet", refractory_s=refractory_s))
        out = []
        for f in range(len(kp)):
            proc._ensure_detector()
            person = TrackedPerson(track_id=0, person=Person(keypoints=kp[f], box=(0, 0, 1, 1), score=1.0))
            out += proc._detect(f, [person], "coco17", [], 1000.0 + f / 15.0)
        return out
    every, held = events(0.0), events(1e6)
    labels = [e["label"] for e in held]
    assert len(held) < len(every) and len(labels) == len(set(labels)) and set(labels) == {e["label"] for e in every}


def test_every_bad_binary_frame_gets_its_error_even_when_a_newer_frame_replaces_it(live_server, jpeg_frames):
    with ws(live_server) as sock:
        hello(sock)
        # a burst: good frames keep the server busy, the bad ones between them would be replaced
        # in the latest-frame slot before they were ever decoded
        bad = {f"bad{i}": data for i, data in enumerate([b"", b"GIF89a" + b"\0" * 50, b"\x89PNG\r\n\x1a\n",
                                                         b"\xff\xd8\xff\xe0\x00\x10JFIF cut off"])}
        for i in range(3):
            send_frame(sock, f"good{i}", jpeg_frames[i])
            for frame_id, data in bad.items():
                if frame_id.endswith(str(i)) or i == 2:
                    send_frame(sock, f"{frame_id}-{i}", data)
        send_frame(sock, "last", jpeg_frames[3])
        msg, before = recv_until(sock, lambda m: m["type"] == "result" and m["frame_id"] == "last")
        errors = {m["frame_id"] for m in before if m["type"] == "error"}
        assert errors == {"bad0-0", "bad1-1", "bad2-2", "bad0-2", "bad1-2", "bad2-2", "bad3-2"}, before
        assert all("JPEG or PNG" in m["message"] for m in before if m["type"] == "error")
