"""Reproducible attacks on a gesturelets server, and the peak memory each one costs it.

    python tests/attack.py                       # starts its own server (a temporary data folder)
    python tests/attack.py --out attack.json     # also writes the JSON report

Each attack is one of the cases of the hardening issue that cost the server memory: a 300 MB (and a
100 MB) JSON body sent without a token, three skeletons messages of 3000 people, a model archive of about
600 KB whose arrays.npz inflates to gigabytes, a 1 MB PNG of 20000 x 20000 pixels on /ws/stream, and
300 connections that never finish their headers (half of them send nothing, half send half a request). For each it prints what the server answered, how
long it took, and the server process's peak resident memory (VmHWM, reset before every attack
through /proc/PID/clear_refs) against its idle memory (after one stream has loaded the pose model), plus the peak of its worker processes (sampled
every 20 ms). The last line is one JSON object with every figure.

The payload builders are also used by tests/test_hardening.py. Runs the server with whatever
``python`` runs this script, so the same script measures any checkout.
"""
from __future__ import annotations

import argparse
import io
import json
import os
import socket
import struct
import sys
import tempfile
import threading
import time
import zipfile
import zlib
from contextlib import contextmanager
from pathlib import Path

TOKEN = "attack-token-0123456789"
MB = 2 ** 20


# -- payloads ----------------------------------------------------------------------------------------
def json_body_chunks(total: int, chunk: int = MB):
    """A syntactically plausible JSON object of ``total`` bytes, in chunks (never all in memory)."""
    head, tail = b'{"name": "', b'"}'
    yield head
    left = total - len(head) - len(tail)
    block = b"a" * chunk
    while left > 0:
        n = min(chunk, left)
        yield block[:n]
        left -= n
    yield tail


def skeletons_message(people: int, joints: int = 17, frame: int = 1) -> str:
    """A skeletons message of ``people`` people on a grid (each one moved a little in later frames)."""
    rows = [[10.0 * j, 20.0 * j, 0.9] for j in range(joints)]
    return json.dumps({"type": "skeletons", "frame_id": frame, "joint_set": "coco17", "width": 4000, "height": 4000,
                       "people": [{"keypoints": [[x + 60 * (i % 60) + frame, y + 60 * (i // 60), sc]
                                                 for x, y, sc in rows]} for i in range(people)]})


def _npy_header(shape: tuple[int, ...], descr: str = "<f8") -> bytes:
    header = "{'descr': '%s', 'fortran_order': False, 'shape': %r, }" % (descr, tuple(shape))
    header = header.encode("latin-1")
    pad = 64 - (10 + len(header) + 1) % 64
    header += b" " * pad + b"\n"
    return b"\x93NUMPY\x01\x00" + struct.pack("<H", len(header)) + header


def bomb_model_archive(declared_bytes: int = 3 * 2 ** 30, template: Path | None = None) -> bytes:
    """A model archive whose arrays.npz is a real npz with the shipped model's arrays, except that
    ``centres`` holds ``declared_bytes`` of zeros; deflated twice (fast inside, hard outside) 3 GiB
    takes a few hundred KB."""
    import numpy as np

    from gesturelets.recognition.model_io import default_model_dir
    src = Path(template or default_model_dir())
    inner = io.BytesIO()
    with np.load(src / "arrays.npz") as z, zipfile.ZipFile(inner, "w", zipfile.ZIP_DEFLATED, allowZip64=True, compresslevel=1) as npz:
        for name in z.files:
            if name == "centres":
                cols = z[name].shape[1]
                rows = declared_bytes // (8 * cols)
                with npz.open("centres.npy", "w", force_zip64=True) as f:
                    f.write(_npy_header((rows, cols)))
                    zeros = bytes(8 * cols * 1024)
                    for _ in range(rows // 1024):
                        f.write(zeros)
                    f.write(bytes(8 * cols * (rows % 1024)))
            else:
                buf = io.BytesIO()
                np.lib.format.write_array(buf, z[name], allow_pickle=False)
                npz.writestr(f"{name}.npy", buf.getvalue())
    outer = io.BytesIO()
    with zipfile.ZipFile(outer, "w", zipfile.ZIP_DEFLATED, compresslevel=9) as zf:
        zf.writestr("model.json", (src / "model.json").read_bytes())
        zf.writestr("arrays.npz", inner.getvalue())
    return outer.getvalue()


def nested_model_archive(depth: int = 100_000) -> bytes:
    from gesturelets.recognition.model_io import default_model_dir
    src = Path(default_model_dir())
    out = io.BytesIO()
    with zipfile.ZipFile(out, "w", zipfile.ZIP_DEFLATED) as zf:
        zf.writestr("model.json", "[" * depth + "]" * depth)
        zf.writestr("arrays.npz", (src / "arrays.npz").read_bytes())
    return out.getvalue()


def huge_png(width: int = 20000, height: int = 20000) -> bytes:
    """A valid grey-scale PNG of ``width`` x ``height`` black pixels (about 1 MB at 20000 x 20000)."""
    def chunk(kind: bytes, data: bytes) -> bytes:
        return struct.pack(">I", len(data)) + kind + data + struct.pack(">I", zlib.crc32(kind + data) & 0xFFFFFFFF)

    comp = zlib.compressobj(9)
    row = b"\x00" + bytes(width)
    parts = [comp.compress(row) for _ in range(height)]
    idat = b"".join(parts) + comp.flush()
    ihdr = struct.pack(">IIBBBBB", width, height, 8, 0, 0, 0, 0)
    return b"\x89PNG\r\n\x1a\n" + chunk(b"IHDR", ihdr) + chunk(b"IDAT", idat) + chunk(b"IEND", b"")


# -- measuring ------------------------------------------------------------------------------------------
def _status(pid: int, key: str) -> int:
    try:
        for line in Path(f"/proc/{pid}/status").read_text().splitlines():
            if line.startswith(key + ":"):
                return int(line.split()[1]) * 1024
    except (OSError, ValueError):
        pass
    return 0


def rss(pid: int) -> int:
    return _status(pid, "VmRSS")


def descendants(pid: int) -> list[int]:
    out, todo = [], [pid]
    while todo:
        p = todo.pop()
        for task in Path(f"/proc/{p}/task").glob("*"):
            try:
                kids = [int(x) for x in (task / "children").read_text().split()]
            except OSError:
                continue
            out += kids
            todo += kids
    return out


@contextmanager
def peak_memory(pid: int):
    """Yields a dict that, after the block, holds the server's peak RSS over the block (``server``,
    from VmHWM after resetting it) and the largest RSS any of its descendants had (``workers``)."""
    result = {"server": 0, "workers": 0}
    try:
        Path(f"/proc/{pid}/clear_refs").write_text("5")  # resets VmHWM to the current RSS
        exact = True
    except OSError:
        exact = False
    stop = threading.Event()

    def sample():
        while not stop.is_set():
            result["server"] = max(result["server"], rss(pid))
            for child in descendants(pid):
                result["workers"] = max(result["workers"], rss(child))
            stop.wait(0.02)
    t = threading.Thread(target=sample, daemon=True)
    t.start()
    try:
        yield result
    finally:
        stop.set()
        t.join()
        if exact:
            result["server"] = max(result["server"], _status(pid, "VmHWM"))


# -- a server ------------------------------------------------------------------------------------------
def start_server(data_dir: Path, token: str = TOKEN, **env: str):
    import subprocess

    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    full = {**os.environ, "GESTURE_DATA_DIR": str(data_dir), "GESTURE_API_TOKEN": token, "OMP_NUM_THREADS": "1",
            **env}
    log = open(data_dir.parent / "attack-server.log", "ab")
    proc = subprocess.Popen([sys.executable, "-m", "gesturelets.app.cli", "serve", "--host", "127.0.0.1", "--port",
                             str(port), "--log-level", "warning"], env=full, stdout=log, stderr=subprocess.STDOUT,
                            start_new_session=True)
    base = f"http://127.0.0.1:{port}"
    import httpx
    deadline = time.monotonic() + 120
    while time.monotonic() < deadline:
        if proc.poll() is not None:
            raise RuntimeError(f"the server exited ({proc.returncode})")
        try:
            if httpx.get(base + "/healthz", timeout=2).status_code == 200:
                return proc, base
        except httpx.HTTPError:
            pass
        time.sleep(0.2)
    proc.kill()
    raise RuntimeError("the server did not start")


# -- attacks ------------------------------------------------------------------------------------------
def raw_post(base: str, path: str, chunks, length: int, headers: dict | None = None,
             timeout: float = 300.0) -> tuple[int | None, float]:
    """POST a body of ``length`` bytes from ``chunks`` over a plain socket (the server may answer before
    it is all sent); (status, seconds until the answer)."""
    host, port = base.rsplit("//", 1)[1].split(":")
    t0 = time.monotonic()
    with socket.create_connection((host, int(port)), timeout=timeout) as s:
        head = [f"POST {path} HTTP/1.1", f"Host: {host}:{port}", "Content-Type: application/json",
                f"Content-Length: {length}", "Connection: close"] + [f"{k}: {v}" for k, v in (headers or {}).items()]
        s.sendall(("\r\n".join(head) + "\r\n\r\n").encode())
        try:
            for c in chunks:
                s.sendall(c)
        except OSError:
            pass  # answered and closed early
        data = b""
        try:
            while b"\r\n" not in data:
                part = s.recv(4096)
                if not part:
                    break
                data += part
        except OSError:
            pass
    took = time.monotonic() - t0
    try:
        return int(data.split(b" ", 2)[1]), took
    except (IndexError, ValueError):
        return None, took


def ws_roundtrip(base: str, token: str, frames: list[str | bytes], timeout: float = 300.0) -> tuple[str, float]:
    """Send ``frames`` one by one on /ws/stream (after the token and a hello), each after the reply to
    the one before; (the last reply: its type and text, seconds for them all)."""
    from websockets.sync.client import connect
    url = "ws" + base[4:] + "/ws/stream"
    with connect(url, additional_headers={"Authorization": f"Bearer {token}"}, max_size=None,
                 open_timeout=60, close_timeout=5) as ws:
        ws.send(json.dumps({"type": "hello"}))
        while json.loads(ws.recv(timeout=120))["type"] != "ready":
            pass
        t0 = time.monotonic()
        for i, frame in enumerate(frames):
            if isinstance(frame, bytes):
                ws.send(json.dumps({"type": "frame", "frame_id": i}))
            ws.send(frame)
            while True:
                msg = json.loads(ws.recv(timeout=timeout))
                if msg["type"] in ("result", "error") and not msg.get("warning"):
                    text = msg.get("message") or f"result with {len(msg.get('people', []))} people"
                    break
        return f"{msg['type']}: {text[:160]}", time.monotonic() - t0


def half_open(base: str, n: int = 300, wait_s: float = 15.0) -> dict:
    host, port = base.rsplit("//", 1)[1].split(":")
    socks = []
    for i in range(n):
        s = socket.create_connection((host, int(port)), timeout=5)
        if i % 2:
            s.sendall(f"GET /healthz HTTP/1.1\r\nHost: {host}".encode())  # half a request
        socks.append(s)
    time.sleep(wait_s)
    closed = 0
    for s in socks:
        s.setblocking(False)
        try:
            s.recv(4096)  # a 408 then the close, or b"" (closed)
            closed += 1
        except BlockingIOError:
            pass
        except OSError:
            closed += 1
        s.close()
    return {"connections": n, "closed_by_server_after_s": wait_s, "closed": closed}


def run(base: str, pid: int, token: str) -> dict:
    import httpx

    ws_roundtrip(base, token, [skeletons_message(1)])  # load the pose model first: idle means ready to stream
    time.sleep(1.0)
    report: dict = {"idle_rss_mb": round(rss(pid) / MB, 1), "attacks": {}}

    def record(name: str, fn) -> None:
        with peak_memory(pid) as peak:
            try:
                outcome = fn()
            except Exception as e:  # noqa: BLE001 - report what happened, go on with the next attack
                outcome = {"error": f"{type(e).__name__}: {e}"}
        outcome = outcome if isinstance(outcome, dict) else {"outcome": outcome}
        outcome.update(peak_rss_mb=round(peak["server"] / MB, 1),
                       over_idle_mb=round((peak["server"] - report_idle) / MB, 1),
                       workers_peak_rss_mb=round(peak["workers"] / MB, 1))
        report["attacks"][name] = outcome
        print(f"{name}: {outcome}", flush=True)
        time.sleep(1.0)

    report_idle = rss(pid)
    for size in (100 * MB, 300 * MB):
        def post(size=size):
            status, took = raw_post(base, "/api/datasets", json_body_chunks(size), size)
            return {"status": status, "seconds": round(took, 2)}
        record(f"unauthenticated_json_{size // MB}MB", post)

    def people():
        text, took = ws_roundtrip(base, token, [skeletons_message(3000, frame=f) for f in range(3)])
        return {"frames": 3, "reply": text, "seconds": round(took, 2)}
    record("skeletons_3000_people", people)

    bomb = bomb_model_archive()

    def model_bomb():
        t0 = time.monotonic()
        r = httpx.post(base + "/api/models/import", headers={"Authorization": f"Bearer {token}"},
                       files={"file": ("bomb.zip", bomb)}, timeout=600)
        return {"archive_kb": round(len(bomb) / 1024), "status": r.status_code, "detail": r.text[:200],
                "seconds": round(time.monotonic() - t0, 2)}
    record("model_archive_bomb", model_bomb)

    png = huge_png()

    def big_png():
        text, took = ws_roundtrip(base, token, [png])
        return {"png_kb": round(len(png) / 1024), "reply": text, "seconds": round(took, 2)}
    record("png_20000x20000", big_png)

    record("half_open_connections_300", lambda: half_open(base))
    report["idle_rss_mb_after"] = round(rss(pid) / MB, 1)
    return report


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--out", default=None, help="also write the JSON report here")
    args = p.parse_args(argv)
    with tempfile.TemporaryDirectory(prefix="gesturelets-attack-") as tmp:
        data = Path(tmp) / "data"
        data.mkdir()
        proc, base = start_server(data)
        try:
            time.sleep(3.0)  # let the start-up work (model warm-up) finish before idle is measured
            report = run(base, proc.pid, TOKEN)
        finally:
            proc.terminate()
            try:
                proc.wait(20)
            except Exception:  # noqa: BLE001
                proc.kill()
    report["python"] = sys.executable
    text = json.dumps(report)
    if args.out:
        Path(args.out).write_text(text + "\n")
    print(text)
    return 0


if __name__ == "__main__":
    sys.exit(main())
