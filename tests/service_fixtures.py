"""The real service on 127.0.0.1, for tests that drive it over real HTTP / WebSocket.

A pytest plugin (``pytest_plugins`` in tests/conftest.py): use the fixtures by name in any test module,
and do NOT import them (an imported fixture is a second definition: a second, per-module server)::

    from service_fixtures import wait_job            # helpers may be imported

    def test_something(live_server):
        base_url, token = live_server                      # or live_server.base_url / .token
        with live_server.client() as http:                 # httpx.Client, base_url + bearer header set
            assert http.get("/healthz").status_code == 200
        ws = live_server.ws_url("/ws/jobs")                # ws://127.0.0.1:PORT/ws/jobs?token=...

``live_server`` is session-scoped (one server for the whole run, temp GESTURE_DATA_DIR, token
``live_server.token``, upload limit 8 MiB, import root ``live_server.import_dir``, file sources may
read tests/fixtures). Every endpoint but /healthz needs the token: ``live_server.client()`` sends it,
``client(auth=False)`` does not.
``server_factory(**env)`` starts extra servers (own data dir unless ``data_dir=`` is given) and stops
them at the end of the test; ``srv.stop()`` / ``srv.kill()`` end one early (e.g. restart tests).
The server runs as a subprocess (``python -m gesturelets.app.cli serve``); its log is ``srv.log_path``.
"""
from __future__ import annotations

import os
import signal
import socket
import subprocess
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path

import httpx
import pytest

TOKEN = "test-token-0123456789"
START_TIMEOUT_S = 90.0
FIXTURES = Path(__file__).resolve().parent / "fixtures"


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


@dataclass
class LiveServer:
    base_url: str
    token: str | None
    data_dir: Path
    import_dir: Path
    log_path: Path
    process: subprocess.Popen
    env: dict = field(default_factory=dict)

    def __iter__(self):  # base_url, token = live_server
        return iter((self.base_url, self.token))

    @property
    def port(self) -> int:
        return int(self.base_url.rsplit(":", 1)[1])

    @property
    def headers(self) -> dict:
        return {"Authorization": f"Bearer {self.token}"} if self.token else {}

    def client(self, auth: bool = True, timeout: float = 30.0) -> httpx.Client:
        return httpx.Client(base_url=self.base_url, headers=self.headers if auth else {}, timeout=timeout)

    def ws_url(self, path: str) -> str:
        url = "ws" + self.base_url[4:] + path
        if self.token:
            url += ("&" if "?" in path else "?") + f"token={self.token}"
        return url

    def log_tail(self, n: int = 4000) -> str:
        try:
            return self.log_path.read_text(errors="replace")[-n:]
        except FileNotFoundError:
            return ""

    def alive(self) -> bool:
        return self.process.poll() is None

    def stop(self, timeout: float = 15.0) -> None:
        if self.alive():
            self.process.send_signal(signal.SIGINT)
            try:
                self.process.wait(timeout)
            except subprocess.TimeoutExpired:
                self.process.kill()
                self.process.wait(10)

    def kill(self) -> None:
        """SIGKILL the server (a crash, as far as the data folder can tell); its workers die with it."""
        if self.alive():
            try:
                os.killpg(self.process.pid, signal.SIGKILL)
            except ProcessLookupError:
                pass
            self.process.wait(10)

    def worker_pids(self) -> list[int]:
        """Process ids of the server's job worker processes (spawned children, or the children of its
        multiprocessing forkserver)."""
        pids = []
        for child, parent_cmd in _descendants(self.process.pid):
            cmd = _cmdline(child)
            if b"resource_tracker" in cmd:
                continue
            if b"spawn_main" in cmd or (b"forkserver" in cmd and b"forkserver" in parent_cmd):
                pids.append(child)
        return pids


def _cmdline(pid: int) -> bytes:
    try:
        return Path(f"/proc/{pid}/cmdline").read_bytes().replace(b"\0", b" ")
    except OSError:
        return b""


def _children(pid: int) -> list[int]:
    out = []
    for task in Path(f"/proc/{pid}/task").glob("*"):
        try:
            out += [int(x) for x in (task / "children").read_text().split()]
        except OSError:
            pass
    return out


def _descendants(pid: int) -> list[tuple[int, bytes]]:
    out, todo = [], [pid]
    while todo:
        p = todo.pop()
        cmd = _cmdline(p)
        for c in _children(p):
            out.append((c, cmd))
            todo.append(c)
    return out


def start_server(data_dir: Path, token: str | None = TOKEN, log_level: str = "warning", **env: str) -> LiveServer:
    data_dir = Path(data_dir)
    data_dir.mkdir(parents=True, exist_ok=True)
    import_dir = data_dir / "import"
    port = free_port()
    full_env = {**os.environ, "GESTURE_DATA_DIR": str(data_dir), "GESTURE_MAX_UPLOAD_BYTES": str(8 * 2 ** 20),
                "GESTURE_HOST": "127.0.0.1", "GESTURE_PORT": str(port), "OMP_NUM_THREADS": "1",
                "PYTHONUNBUFFERED": "1", **{k: str(v) for k, v in env.items()}}
    full_env.pop("GESTURE_API_TOKEN", None)
    if token:
        full_env["GESTURE_API_TOKEN"] = token
    log_path = data_dir.parent / f"{data_dir.name}-server-{port}.log"
    log = open(log_path, "ab")
    proc = subprocess.Popen([sys.executable, "-m", "gesturelets.app.cli", "serve", "--host", "127.0.0.1",
                             "--port", str(port), "--log-level", log_level], env=full_env, stdout=log,
                            stderr=subprocess.STDOUT, start_new_session=True)
    log.close()
    srv = LiveServer(base_url=f"http://127.0.0.1:{port}", token=token, data_dir=data_dir, import_dir=import_dir,
                     log_path=log_path, process=proc, env=env)
    deadline = time.monotonic() + START_TIMEOUT_S
    while True:
        if not srv.alive():
            raise RuntimeError(f"the server exited with {proc.returncode} during startup:\n{srv.log_tail()}")
        try:
            if httpx.get(srv.base_url + "/healthz", timeout=2).status_code == 200:
                return srv
        except httpx.HTTPError:
            pass
        if time.monotonic() > deadline:
            srv.kill()
            raise RuntimeError(f"the server did not answer /healthz within {START_TIMEOUT_S} s:\n{srv.log_tail()}")
        time.sleep(0.1)


@pytest.fixture(scope="session")
def live_server(tmp_path_factory):
    srv = start_server(tmp_path_factory.mktemp("service") / "data",
                       GESTURE_CORS_ORIGINS="http://dashboard.test,http://tablet.test", GESTURE_SOURCE_ROOTS=str(FIXTURES))
    yield srv
    srv.stop()


@pytest.fixture
def server_factory(tmp_path):
    servers: list[LiveServer] = []

    def make(data_dir: Path | None = None, token: str | None = TOKEN, log_level: str = "warning",
             **env: str) -> LiveServer:
        srv = start_server(data_dir or tmp_path / f"data{len(servers)}", token=token, log_level=log_level, **env)
        servers.append(srv)
        return srv
    yield make
    for s in servers:
        s.stop()


def wait_job(http: httpx.Client, job_id: str, timeout: float = 120.0, states=("succeeded", "failed", "cancelled")):
    """Poll GET /api/jobs/{id} until the job reaches one of ``states``; returns the job."""
    deadline = time.monotonic() + timeout
    while True:
        r = http.get(f"/api/jobs/{job_id}")
        assert r.status_code == 200, r.text
        job = r.json()
        if job["state"] in states:
            return job
        if time.monotonic() > deadline:
            raise AssertionError(f"job {job_id} still {job['state']} after {timeout} s: {job}")
        time.sleep(0.1)
