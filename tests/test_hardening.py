"""The hardening issue, case by case, against the real server on 127.0.0.1: a camera service that keeps
people's videos private and that one request cannot knock over. Every test failed on the code before
the fix (checked once against that code); the memory figures come from tests/attack.py."""
from __future__ import annotations

import io
import json
import os
import signal
import socket
import subprocess
import sys
import threading
import time
import zipfile
from http.server import BaseHTTPRequestHandler, ThreadingHTTPServer
from pathlib import Path

import httpx
import pytest
from websockets.exceptions import ConnectionClosed, InvalidStatus
from websockets.sync.client import connect

from attack import bomb_model_archive, huge_png, json_body_chunks, nested_model_archive, peak_memory, raw_post, \
    rss, skeletons_message
from conftest import FIXTURES
from service_fixtures import TOKEN, wait_job
from test_service_api import skeleton_doc, upload, upload_ready

CLIP = FIXTURES / "pose2sim_multiperson.mp4"
MB = 2 ** 20


def ws_connect(srv, path: str, headers: dict | None = None, **kw):
    return connect("ws" + srv.base_url[4:] + path, additional_headers=headers, open_timeout=60, close_timeout=5,
                   max_size=None, compression=None, **kw)


def bearer(token: str = TOKEN) -> dict:
    return {"Authorization": f"Bearer {token}"}


def close_code(sock, timeout: float = 30.0) -> int | None:
    try:
        while True:
            sock.recv(timeout=timeout)
    except ConnectionClosed as e:
        return e.rcvd.code if e.rcvd else None


def recv_json(sock, timeout: float = 60.0) -> dict:
    while True:
        raw = sock.recv(timeout=timeout)
        if isinstance(raw, str):
            return json.loads(raw)


def hello(sock) -> dict:
    sock.send(json.dumps({"type": "hello"}))
    while True:
        msg = recv_json(sock)
        if msg["type"] in ("ready", "error") and not msg.get("warning"):
            return msg


# ---------------------------------------------------------------------------------------------------
# without a token

def test_an_unauthenticated_body_is_refused_before_it_is_read(live_server):
    """A 64 MB JSON POST without a token: 401 at once, and the server does not grow (it read 300 MB
    into 4.3 GB before). With the token a JSON body over GESTURE_MAX_JSON_BYTES is a 413."""
    pid = live_server.process.pid
    idle = rss(pid)
    with peak_memory(pid) as peak:
        status, took = raw_post(live_server.base_url, "/api/datasets", json_body_chunks(64 * MB), 64 * MB)
    assert status == 401 and took < 10, (status, took)
    assert peak["server"] - idle < 40 * MB, (peak, idle)
    status, _ = raw_post(live_server.base_url, "/api/datasets", json_body_chunks(2 * MB), 2 * MB, headers=bearer())
    assert status == 413
    with live_server.client() as http:  # a chunked body without a length is capped the same way
        r = http.post("/api/datasets", content=json_body_chunks(2 * MB), headers={"Content-Type": "application/json"})
        assert r.status_code == 413 and "GESTURE_MAX_JSON_BYTES" in r.json()["detail"]
        assert http.post("/api/datasets", json={"name": "small"}).status_code == 201


def test_reads_need_the_token_and_videos_play_through_signed_links(live_server):
    with live_server.client() as http:
        r = upload(http, CLIP.name, CLIP.read_bytes(), "video/mp4")
        clip_id = r.json()["clip"]["id"]
        assert wait_job(http, r.json()["job"]["id"])["state"] == "succeeded"
        model_id = http.get("/api/models").json()[0]["id"]
        link = http.get(f"/api/clips/{clip_id}/video-link").json()
    private = [f"/api/clips/{clip_id}/video", f"/api/clips/{clip_id}/skeletons", f"/api/models/{model_id}/export",
               "/api/events", "/api/sources", "/api/jobs", "/api/clips", "/api/info", "/metrics"]
    with live_server.client(auth=False) as anon:
        for path in private:
            r = anon.get(path)
            assert r.status_code == 401 and "Bearer" in r.json()["detail"], (path, r.status_code)
        assert anon.get("/healthz").status_code == 200
        home = anon.get("/")
        assert home.status_code == 200 and "frame-ancestors 'none'" in home.headers["content-security-policy"]
        assert home.headers["x-frame-options"] == "DENY" and home.headers["x-content-type-options"] == "nosniff"
        # the signed link plays the video without the token (byte-identical, ranges too), and only that
        assert "token" not in link["url"] and TOKEN not in link["url"]
        video = anon.get(link["url"])
        assert video.status_code == 200 and video.content == CLIP.read_bytes()
        assert video.headers["cache-control"] == "no-store"
        part = anon.get(link["url"], headers={"Range": "bytes=0-99"})
        assert part.status_code == 206 and part.content == CLIP.read_bytes()[:100]
        forged = link["url"].replace("sig=", "sig=A")
        assert anon.get(forged).status_code == 401
        expired = link["url"].split("?")[0] + "?exp=1&" + link["url"].split("&", 1)[1]
        assert anon.get(expired).status_code == 401
        elsewhere = link["url"].replace(f"/api/clips/{clip_id}/video", f"/api/clips/{clip_id}/skeletons")
        assert anon.get(elsewhere).status_code == 401


def test_another_origin_and_another_host_are_refused_also_without_a_token(server_factory):
    """A token-less loopback server: a page on another origin can neither change it nor open its
    sockets, and a rebound DNS name (another Host) reaches nothing."""
    srv = server_factory(token=None)
    evil = {"Origin": "http://evil.example"}
    with srv.client(auth=False) as http:
        assert http.post("/api/datasets", json={"name": "x"}, headers=evil).status_code == 403
        r = http.post("/api/models/default/activate", headers=evil)
        assert r.status_code == 403 and "cross-origin" in r.json()["detail"]
        assert http.post("/api/clips", files={"file": ("a.json", b"{}")}, headers=evil).status_code == 403
        assert http.get("/api/clips", headers={"Host": "evil.example"}).status_code == 403
        assert http.get("/", headers={"Host": f"rebound.evil.example:{srv.port}"}).status_code == 403
        same = {"Origin": srv.base_url}
        assert http.post("/api/datasets", json={"name": "mine"}, headers=same).status_code == 201
        assert http.post("/api/datasets", json={"name": "curl"}).status_code == 201  # no Origin: not a browser
        assert http.get("/api/clips", headers={"Host": f"localhost:{srv.port}"}).status_code == 200
    with pytest.raises(InvalidStatus) as refused:
        with ws_connect(srv, "/ws/jobs", origin="http://evil.example"):
            pass
    assert refused.value.response.status_code == 403
    with ws_connect(srv, "/ws/jobs", origin=srv.base_url) as sock:
        assert recv_json(sock)["type"] == "jobs"


def test_the_token_stays_out_of_the_log(server_factory):
    """Sockets take the token as a header or a first message; ?token= still works but is blanked in
    the access log, as is a media link's signature."""
    srv = server_factory(log_level="info")
    with ws_connect(srv, f"/ws/jobs?token={TOKEN}") as sock:
        assert recv_json(sock)["type"] == "jobs"
    with ws_connect(srv, "/ws/jobs") as sock:  # first-message auth
        sock.send(json.dumps({"type": "auth", "token": TOKEN}))
        assert recv_json(sock)["type"] == "jobs"
    with ws_connect(srv, "/ws/stream") as sock:
        sock.send(json.dumps({"type": "auth", "token": TOKEN}))
        assert hello(sock)["type"] == "ready"
    with ws_connect(srv, "/ws/stream") as sock:
        sock.send(json.dumps({"type": "hello"}))  # not an auth message first
        assert close_code(sock) == 4401
    with ws_connect(srv, "/ws/jobs", headers=bearer()) as sock:
        assert recv_json(sock)["type"] == "jobs"
    with srv.client(auth=False) as anon:
        anon.get(f"/api/clips?token={TOKEN}")
    time.sleep(0.5)
    log = srv.log_tail(200_000)
    assert "token=***" in log and "/ws/jobs" in log
    assert TOKEN not in log
    assert "Logging error" not in log   # the access lines themselves, not a formatter's traceback quoting them


def test_redacted_access_lines_keep_uvicorns_format():
    """uvicorn's access formatter unpacks the record's five arguments: the filter blanks them one by
    one (flattening them into the message made every such line a 'Logging error' traceback)."""
    import logging

    from uvicorn.logging import AccessFormatter

    from gesturelets.app.security import RedactSecrets

    record = logging.LogRecord("uvicorn.access", logging.INFO, __file__, 1, '%s - "%s %s HTTP/%s" %d',
                               ("127.0.0.1:5", "GET", "/api/clips/c1/video?exp=9&sig=SECRET", "1.1", 206), None)
    assert RedactSecrets().filter(record)
    line = AccessFormatter("%(client_addr)s - %(request_line)s %(status_code)s", use_colors=False).format(record)
    assert line == '127.0.0.1:5 - GET /api/clips/c1/video?exp=9&sig=*** HTTP/1.1 206 Partial Content'


def test_half_open_connections_are_closed(server_factory):
    """Connections that never finish their headers are answered 408 and closed after
    GESTURE_HEADER_TIMEOUT_S (300 of them were held for ever), and the server still answers."""
    srv = server_factory(GESTURE_HEADER_TIMEOUT_S="2")
    socks = []
    for i in range(100):
        s = socket.create_connection(("127.0.0.1", srv.port), timeout=10)
        if i % 2:
            s.sendall(b"GET /healthz HTTP/1.1\r\nHost: 127.0.0.1")
        socks.append(s)
    time.sleep(5)
    closed = 0
    for s in socks:
        s.settimeout(0.5)
        try:
            data = s.recv(4096)
            closed += 1 if data == b"" or data.startswith(b"HTTP/1.1 408") else 0
        except (TimeoutError, socket.timeout):
            pass
        finally:
            s.close()
    assert closed == len(socks)
    assert httpx.get(srv.base_url + "/healthz", timeout=10).status_code == 200
    with ws_connect(srv, "/ws/jobs", headers=bearer()) as sock:  # a socket outlives the header deadline
        assert recv_json(sock)["type"] == "jobs"
        time.sleep(3)
        sock.send("still here")
        assert sock.protocol.state.name == "OPEN"


def test_wrong_tokens_make_the_client_wait(server_factory):
    srv = server_factory(GESTURE_AUTH_FREE_FAILURES="3")
    with srv.client(auth=False) as anon:
        for _ in range(2):
            assert anon.get("/api/clips", headers=bearer("wrong-token-xxxxxxxxxx")).status_code == 401
        assert anon.get("/api/clips").status_code == 401  # no token at all is not a guess
        r = anon.get("/api/clips", headers=bearer("wrong-token-xxxxxxxxxx"))
        assert r.status_code == 429 and int(r.headers["retry-after"]) >= 1
        # while it waits, even the right token is not looked at (no oracle for a guesser)
        assert anon.get("/api/clips", headers=bearer()).status_code == 429
        with ws_connect(srv, "/ws/jobs", headers=bearer("wrong-token-xxxxxxxxxx")) as sock:
            assert close_code(sock) == 4429
        time.sleep(int(r.headers["retry-after"]) + 0.2)
        assert anon.get("/api/clips", headers=bearer()).status_code == 200
        assert anon.get("/api/clips", headers=bearer("wrong-token-xxxxxxxxxx")).status_code == 401  # count cleared


# ---------------------------------------------------------------------------------------------------
# with a token: a buggy or compromised client

def test_a_frame_of_thousands_of_people_is_refused_at_once(live_server):
    with ws_connect(live_server, "/ws/stream", headers=bearer()) as sock:
        assert hello(sock)["type"] == "ready"
        t0 = time.monotonic()
        sock.send(skeletons_message(3000))
        msg = recv_json(sock, timeout=10)
        assert msg["type"] == "error" and "GESTURE_MAX_PEOPLE_PER_FRAME" in msg["message"], msg
        assert time.monotonic() - t0 < 5
        many_joints = json.loads(skeletons_message(1, joints=17))
        many_joints["people"][0]["keypoints"] *= 10
        sock.send(json.dumps(many_joints))
        msg = recv_json(sock, timeout=10)
        assert msg["type"] == "error" and "keypoints" in msg["message"]
        sock.send(skeletons_message(3))  # the stream goes on
        assert recv_json(sock)["type"] == "result"


def test_a_huge_image_is_refused_before_it_is_decoded(live_server):
    png = huge_png(20000, 20000)
    pid = live_server.process.pid
    idle = rss(pid)
    with ws_connect(live_server, "/ws/stream", headers=bearer()) as sock:
        assert hello(sock)["type"] == "ready"
        with peak_memory(pid) as peak:
            t0 = time.monotonic()
            sock.send(json.dumps({"type": "frame", "frame_id": "big"}))
            sock.send(png)
            msg = recv_json(sock, timeout=10)
        assert msg["type"] == "error" and "20000x20000" in msg["message"] and msg["frame_id"] == "big", msg
        assert time.monotonic() - t0 < 5 and peak["server"] - idle < 100 * MB
        sock.send(b"BM" + bytes(100))  # not JPEG or PNG: refused without decoding
        msg = recv_json(sock)
        assert msg["type"] == "error" and "not a JPEG or PNG" in msg["message"]


def test_a_model_archive_that_inflates_to_gigabytes_is_refused_cheaply(live_server):
    bomb = bomb_model_archive(2 ** 30)
    assert len(bomb) < 1 * MB
    pid = live_server.process.pid
    idle = rss(pid)
    with live_server.client(timeout=120) as http, peak_memory(pid) as peak:
        r = http.post("/api/models/import", files={"file": ("bomb.gesturelets-model.zip", bomb)})
    assert r.status_code == 422 and "centres" in r.json()["detail"], r.text
    assert str(live_server.data_dir) not in r.text and "/tmp" not in r.text
    assert peak["server"] - idle < 100 * MB and peak["workers"] < 1024 * MB, (peak, idle)


class _Canary(BaseHTTPRequestHandler):
    hits: list[str] = []

    def do_GET(self):  # noqa: N802 - http.server's name
        _Canary.hits.append(self.path)
        body = b"#EXTM3U\n#EXT-X-TARGETDURATION:1\n#EXTINF:1,\nseg.ts\n"
        self.send_response(200)
        self.send_header("Content-Type", "application/vnd.apple.mpegurl")
        self.send_header("Content-Length", str(len(body)))
        self.end_headers()
        self.wfile.write(body)

    def log_message(self, *args):
        pass


@pytest.fixture
def canary():
    server = ThreadingHTTPServer(("127.0.0.1", 0), _Canary)
    _Canary.hits = []
    threading.Thread(target=server.serve_forever, daemon=True).start()
    yield server.server_address[1]
    server.shutdown()


def test_url_sources_only_reach_cameras(server_factory, canary):
    srv = server_factory(GESTURE_SOURCE_NETWORKS="10.0.0.0/8,camera.robot.local")
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        free = s.getsockname()[1]
    with srv.client() as http:
        for uri in (f"tcp://0.0.0.0:{free}?listen=1", f"udp://0.0.0.0:{free}", "rtmp://10.0.0.5/live",
                    "file:///etc/passwd", "concat:/etc/passwd", f"http://10.0.0.5:{free}/cam?listen=1",
                    f"http://0.0.0.0:{free}/cam", f"http://127.0.0.1:{canary}/internal.m3u8",
                    f"http://localhost:{canary}/cam.mjpg"):
            r = http.post("/api/sources", json={"kind": "url", "uri": uri})
            assert r.status_code == 400, (uri, r.status_code, r.text)
        r = http.post("/api/sources", json={"kind": "url", "uri": "rtsp://" + "a" * 5000})
        assert r.status_code == 422 and "uri" in r.json()["detail"]
        time.sleep(2)
        assert _Canary.hits == []  # FFmpeg never fetched the internal address
        with socket.socket() as s:  # and nothing listens where the tcp URL asked it to
            assert s.connect_ex(("127.0.0.1", free)) != 0
        assert http.get("/api/sources").json() == []


def test_file_sources_read_only_their_folders(server_factory, tmp_path):
    srv = server_factory()
    media = srv.data_dir / "media"
    (media / "cams").mkdir(parents=True, exist_ok=True)
    (media / "cams" / "front.mp4").write_bytes(CLIP.read_bytes())
    (media / "escape.mp4").symlink_to(CLIP)  # a link out of the folder does not count as inside it
    with srv.client() as http:
        details = {}
        for uri in ("/etc/passwd", "/etc/no-such-file", str(CLIP), "../../../etc/passwd", "escape.mp4",
                    "/etc/passwd\x00.mp4"):
            r = http.post("/api/sources", json={"kind": "file", "uri": uri})
            assert r.status_code == 400, (uri, r.text)
            details[uri] = r.json()["detail"].replace(repr(uri[:200]), "URI")
        assert len(set(details.values())) == 1, details  # the same answer whether the file exists or not
        assert "/etc" not in next(iter(details.values()))
        r = http.post("/api/sources", json={"kind": "file", "uri": "cams/front.mp4"})
        assert r.status_code == 201, r.text
        info = r.json()
        assert info["uri"] == "cams/front.mp4" and str(srv.data_dir) not in json.dumps(info)
        http.delete(f"/api/sources/{info['id']}")


class _Hang(threading.Thread):
    """A TCP server that accepts and never answers: a camera that hangs while connecting."""

    def __init__(self):
        super().__init__(daemon=True)
        self.sock = socket.socket()
        self.sock.bind(("127.0.0.1", 0))
        self.sock.listen(50)
        self.port = self.sock.getsockname()[1]
        self.held = []

    def run(self):
        while True:
            try:
                self.held.append(self.sock.accept()[0])
            except OSError:
                return


def test_a_hanging_camera_does_not_hold_up_other_sources(live_server):
    hang = _Hang()
    hang.start()
    ids = []
    with live_server.client() as http:
        try:
            for i in range(3):
                r = http.post("/api/sources", json={"kind": "url", "uri": f"http://127.0.0.1:{hang.port}/cam{i}.mjpg"})
                assert r.status_code == 201, r.text
                ids.append(r.json()["id"])
            time.sleep(0.5)
            t0 = time.monotonic()
            r = http.post("/api/sources", json={"kind": "file", "uri": str(CLIP)})
            assert r.status_code == 201, r.text
            ids.append(r.json()["id"])
            while http.get(f"/api/sources/{ids[-1]}").json()["frames"] == 0:
                assert time.monotonic() - t0 < 8, "the file source waited for the hanging cameras"
                time.sleep(0.1)
            assert all(http.get(f"/api/sources/{i}").json()["state"] in ("connecting", "retrying") for i in ids[:3])
        finally:
            for i in ids:
                http.delete(f"/api/sources/{i}")
            hang.sock.close()


def _zip_with_bad_crc(files: dict[str, bytes]) -> bytes:
    buf = io.BytesIO()
    with zipfile.ZipFile(buf, "w", zipfile.ZIP_STORED) as zf:
        for name, data in files.items():
            zf.writestr(name, data)
    raw = bytearray(buf.getvalue())
    i = raw.index(b"PK\x03\x04")
    raw[i + 14] ^= 0xFF  # the first entry's CRC-32 in its local header...
    j = raw.index(b"PK\x01\x02")
    raw[j + 16] ^= 0xFF  # ...and in the central directory
    return bytes(raw)


def _broken_model_archive() -> bytes:
    from gesturelets.recognition.model_io import default_model_dir
    out = io.BytesIO()
    with zipfile.ZipFile(out, "w") as zf:
        zf.writestr("model.json", "{not json")
        zf.writestr("arrays.npz", (Path(default_model_dir()) / "arrays.npz").read_bytes())
    return out.getvalue()


def _seeded(endpoint: str, seed: int):
    def send(http):
        ds = http.post("/api/datasets", json={"name": "seeds"}).json()["id"]
        body = {"/api/training": {"dataset_id": ds}, "/api/evaluations": {"model_id": "m", "dataset_id": ds},
                "/api/datasets/import": {"path": "x"}}[endpoint]
        return http.post(endpoint, json={**body, "seed": seed})
    return send


#: each was a 500, or accepted and then failed: (request, the 4xx it must get, words its detail must hold)
BAD_REQUESTS = {
    "multipart boundary of 5000 characters": (lambda http: http.post(
        "/api/clips", content=b"--" + b"b" * 5000 + b"\r\n",
        headers={"Content-Type": "multipart/form-data; boundary=" + "b" * 5000}), 400, "boundary"),
    "NUL in an import path": (lambda http: http.post("/api/datasets/import", json={"path": "clips\x00/x"}), 422, "NUL"),
    "source URI of 5000 characters": (lambda http: http.post(
        "/api/sources", json={"kind": "file", "uri": "x" * 5000}), 422, "uri"),
    "model.json nested 100 000 deep": (lambda http: http.post(
        "/api/models/import", files={"file": ("deep.gesturelets-model.zip", nested_model_archive())}), 422, "nested"),
    "a JSON body nested 200 000 deep": (lambda http: http.post(
        "/api/datasets", content=b"[" * 200_000 + b"]" * 200_000, headers={"Content-Type": "application/json"}),
        400, "nested"),
    "a dataset name of spaces": (lambda http: http.post("/api/datasets", json={"name": "   "}), 422, "blank"),
    "training seed 2**70": (_seeded("/api/training", 2 ** 70), 422, "seed"),
    "training seed -1": (_seeded("/api/training", -1), 422, "seed"),
    "evaluation seed 2**70": (_seeded("/api/evaluations", 2 ** 70), 422, "seed"),
    "evaluation seed -1": (_seeded("/api/evaluations", -1), 422, "seed"),
    "import seed 2**70": (_seeded("/api/datasets/import", 2 ** 70), 422, "seed"),
    "an import error names no server folder": (lambda http: http.post(
        "/api/models/import", files={"file": ("broken.gesturelets-model.zip", _broken_model_archive())}),
        422, "model.json: not valid JSON"),
}


@pytest.mark.parametrize("case", list(BAD_REQUESTS))
def test_bad_input_gets_a_clear_4xx(live_server, case):
    send, status, words = BAD_REQUESTS[case]
    with live_server.client() as http:
        r = send(http)
    assert r.status_code == status and words in r.json()["detail"], (r.status_code, r.text)
    assert "internal" not in r.text.lower() and str(live_server.data_dir) not in r.text and "/tmp/" not in r.text


#: uploads whose extraction job failed with "internal error": they must fail saying why
BAD_UPLOADS = {
    "skeleton JSON nested 200 000 deep": ("deep.json", lambda: b"[" * 200_000 + b"]" * 200_000, "nested"),
    "a zip entry with a wrong CRC": ("bad-crc.zip", lambda: _zip_with_bad_crc(
        {"x/a_000000000000_keypoints.json": b'{"people": []}'}), "damaged"),
}


@pytest.mark.parametrize("case", list(BAD_UPLOADS))
def test_a_bad_upload_fails_its_job_saying_why(live_server, case):
    name, data, words = BAD_UPLOADS[case]
    with live_server.client() as http:
        r = upload(http, name, data())
        assert r.status_code == 202, r.text
        job = wait_job(http, r.json()["job"]["id"])
    assert job["state"] == "failed" and words in job["error"] and "internal" not in job["error"], job


def test_a_binary_frame_on_ws_jobs_is_ignored(live_server):
    with ws_connect(live_server, "/ws/jobs", headers=bearer()) as sock:
        assert recv_json(sock)["type"] == "jobs"
        sock.send(b"\x00\x01binary")
        with live_server.client() as http:
            up = upload(http, "after-binary.json", json.dumps(skeleton_doc()).encode()).json()
        while True:  # the socket goes on pushing
            msg = recv_json(sock)
            if msg["type"] == "job" and msg["job"]["id"] == up["job"]["id"]:
                break


def test_user_file_names_are_kept_for_display(live_server):
    with live_server.client() as http:
        for name in ("видео.json", "動画😀.json", "Überraschung.json"):
            clip = upload_ready(http, name, json.dumps(skeleton_doc()).encode())
            assert clip["name"] == name[:-5], clip
            r = http.get(f"/api/clips/{clip['id']}/skeletons")
            assert "filename*=UTF-8''" in r.headers["content-disposition"]
        names = [f.name for f in (live_server.data_dir / "clips").rglob("*") if f.is_file()]
        assert all(n.isascii() for n in names), names


def test_a_short_token_is_refused_at_start(tmp_path):
    for host in ("0.0.0.0", "127.0.0.1"):
        env = {**os.environ, "GESTURE_DATA_DIR": str(tmp_path / "d"), "GESTURE_API_TOKEN": "x"}
        p = subprocess.run([sys.executable, "-m", "gesturelets.app.cli", "serve", "--host", host, "--port", "1"],
                           env=env, capture_output=True, text=True, timeout=60)
        assert p.returncode == 2 and "at least 16" in p.stderr and "Traceback" not in p.stderr, p.stderr


def test_a_second_server_on_the_same_data_folder_refuses_to_start(server_factory, tmp_path):
    data = tmp_path / "shared-data"
    srv = server_factory(data_dir=data)
    with srv.client() as http:
        r = upload(http, CLIP.name, CLIP.read_bytes(), "video/mp4")
        job_id = r.json()["job"]["id"]
        env = {**os.environ, "GESTURE_DATA_DIR": str(data), "GESTURE_API_TOKEN": TOKEN}
        p = subprocess.run([sys.executable, "-m", "gesturelets.app.cli", "serve", "--port", "0"], env=env,
                           capture_output=True, text=True, timeout=60)
        assert p.returncode == 2 and "another gesturelets server" in p.stderr and "Traceback" not in p.stderr
        assert str(srv.process.pid) in p.stderr
        job = wait_job(http, job_id)
        assert job["state"] == "succeeded", job  # the first server's job was left alone


def test_sigterm_during_training_says_the_server_stopped(server_factory, tmp_path):
    from gesturelets.recognition.synthetic import generate_clips
    from gesturelets.skeletons.sequence_file import sequence_to_dict

    data = tmp_path / "sigterm-data"
    srv = server_factory(data_dir=data)
    with srv.client() as http:
        ids = [upload_ready(http, f"t-{i}.json", json.dumps(sequence_to_dict(seq)).encode())["id"]
               for i, seq in enumerate(generate_clips(5, seed=4, labels=["waving", "clapping", "neutral"]))]
        ds = http.post("/api/datasets", json={"name": "sigterm", "clips": [{"clip_id": c} for c in ids]}).json()
        job_id = http.post("/api/training", json={"dataset_id": ds["id"], "codebook_size": 2000}).json()["id"]
        deadline = time.monotonic() + 60
        while http.get(f"/api/jobs/{job_id}").json()["state"] != "running":
            assert time.monotonic() < deadline
            time.sleep(0.05)
    srv.process.send_signal(signal.SIGTERM)
    srv.process.wait(60)
    again = server_factory(data_dir=data)
    with again.client() as http:
        job = http.get(f"/api/jobs/{job_id}").json()
    assert job["state"] == "failed" and "cancelled by the user" not in job["error"], job
    assert "shut down" in job["error"] or "restart" in job["error"], job


def test_the_auth_matrix_covers_every_operation(server_factory):
    """Every operation and socket of the app (from its routes) with no, a wrong and the right token."""
    from auth_matrix import OPEN_EXTRA, WRONG, matrix

    srv = server_factory(GESTURE_AUTH_FREE_FAILURES="1000000")
    rows = matrix(srv.base_url, srv.token)
    open_paths = {"/healthz"} | {p for _, p in OPEN_EXTRA}
    for row in rows:
        if row["path"] in open_paths:
            assert row["none"] == row["wrong"] == row["right"] == 200, row
        elif row["kind"] == "http":
            assert row["none"] == 401 and row["wrong"] == 401 and row["right"] not in (401, 403, 429), row
        else:
            assert row["none"] == row["wrong"] == "closed 4401" and "4401" not in row["right"], row
    assert len([r for r in rows if r["kind"] == "websocket"]) == 3
    assert WRONG != srv.token


def test_the_settings_table_lists_every_setting():
    """docs/service.md's table (the README links to it) names every setting."""
    from conftest import REPO
    from gesturelets.app.settings import Settings

    table = (REPO / "docs" / "service.md").read_text()
    missing = [f"GESTURE_{name.upper()}" for name in Settings.model_fields if f"`GESTURE_{name.upper()}`" not in table]
    assert not missing, f"settings missing from the table in docs/service.md: {missing}"
    assert "`GESTURE_INTRA_OP_THREADS`" in table  # read by inference/sessions.py itself, not a Settings field


def test_a_killed_server_leaves_no_lock_and_a_whole_database(server_factory, tmp_path):
    """kill -9 of the server alone (its workers may live on) mid-upload and mid-training: the next
    server on the folder starts (the kernel dropped the lock), the database is whole, the interrupted
    jobs are failed and the tmp folder is empty."""
    import sqlite3

    from gesturelets.recognition.synthetic import generate_clips
    from gesturelets.skeletons.sequence_file import sequence_to_dict

    data = tmp_path / "killed"
    srv = server_factory(data_dir=data)
    with srv.client() as http:
        ids = [upload_ready(http, f"k-{i}.json", json.dumps(sequence_to_dict(seq)).encode())["id"]
               for i, seq in enumerate(generate_clips(5, seed=5, labels=["waving", "clapping", "neutral"]))]
        ds = http.post("/api/datasets", json={"name": "killed", "clips": [{"clip_id": c} for c in ids]}).json()
        train = http.post("/api/training", json={"dataset_id": ds["id"], "codebook_size": 2000}).json()["id"]
        deadline = time.monotonic() + 60
        while http.get(f"/api/jobs/{train}").json()["state"] != "running":
            assert time.monotonic() < deadline
            time.sleep(0.05)
    size = 6 * MB  # an upload cut off in the middle of its body
    sender = threading.Thread(target=raw_post, args=(srv.base_url, "/api/clips", (b"x" * MB for _ in range(3)),
                                                     size), kwargs={"headers": {
                                                         **bearer(), "Content-Type": "multipart/form-data; boundary=B"}},
                              daemon=True)
    sender.start()
    time.sleep(1.0)
    os.kill(srv.process.pid, signal.SIGKILL)
    srv.process.wait(30)
    with sqlite3.connect(data / "gesturelets.sqlite3") as db:
        assert db.execute("PRAGMA integrity_check").fetchone()[0] == "ok"
    again = server_factory(data_dir=data)
    with again.client() as http:
        job = http.get(f"/api/jobs/{train}").json()
        assert job["state"] == "failed" and "interrupted by a server restart" in job["error"], job
        assert len(http.get("/api/clips").json()) == len(ids)
    assert not [p for p in (data / "tmp").rglob("*") if p.is_file()]
    with sqlite3.connect(data / "gesturelets.sqlite3") as db:
        assert db.execute("PRAGMA integrity_check").fetchone()[0] == "ok"
