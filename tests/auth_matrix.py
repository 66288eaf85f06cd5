"""The auth matrix of a gesturelets server: every operation and socket of the app (read from the app's
own routes, so none is left out) tried with no token, a wrong token and the right token.

    python tests/auth_matrix.py                  # starts its own server; prints a Markdown table
    python tests/auth_matrix.py --json out.json  # and the rows as JSON

Path parameters get an id that does not exist, bodies are ``{}`` (a file for the upload endpoints), so
with the right token most operations answer 404 or 422: what matters is that they got past the token.
Sockets send a ``hello`` as their first message (one without a token must start with an auth message). Used by tests/test_hardening.py, which checks every row.
"""
from __future__ import annotations

import argparse
import json
import re
import sys
import tempfile
import time
from pathlib import Path

TOKEN = "matrix-token-0123456789"
WRONG = "wrong-token-0123456789"
#: what the dashboard's static files and the documentation look like from outside
OPEN_EXTRA = [("GET", "/"), ("GET", "/index.html"), ("GET", "/js/app.js"), ("GET", "/openapi.json"), ("GET", "/docs")]


def app_operations() -> tuple[list[tuple[str, str]], list[str]]:
    """(HTTP (method, path) pairs, WebSocket paths) of the app: the routes of every router the app
    includes, checked against the operations of the app's own OpenAPI document."""
    from fastapi.routing import APIRoute, APIWebSocketRoute

    from gesturelets.app.main import openapi_document
    from gesturelets.app.routers import ROUTERS

    http, sockets = [], []
    for router in ROUTERS:
        for route in router.routes:
            if isinstance(route, APIRoute):
                http += [(m, route.path) for m in sorted(route.methods) if m != "HEAD"]
            elif isinstance(route, APIWebSocketRoute):
                sockets.append(route.path)
    documented = {(m.upper(), p) for p, ops in openapi_document()["paths"].items() for m in ops}
    if documented != set(http):
        raise RuntimeError(f"the routers and the app's OpenAPI document differ: {documented ^ set(http)}")
    return http, sockets


def _fill(path: str) -> str:
    return re.sub(r"\{[^}]+\}", "does-not-exist", path)


def _http(base: str, method: str, path: str, token: str | None) -> int:
    import httpx

    headers = {"Authorization": f"Bearer {token}"} if token else {}
    kw: dict = {}
    if method in ("POST", "PUT", "PATCH"):
        if path in ("/api/clips", "/api/models/import"):
            kw["files"] = {"file": ("x.json", b"{}")}
        else:
            kw["json"] = {}
    return httpx.request(method, base + _fill(path), headers=headers, timeout=60, **kw).status_code


def _socket(base: str, path: str, token: str | None) -> str:
    from websockets.exceptions import ConnectionClosed, InvalidStatus
    from websockets.sync.client import connect

    headers = {"Authorization": f"Bearer {token}"} if token else None
    try:
        with connect("ws" + base[4:] + _fill(path), additional_headers=headers, open_timeout=30,
                     close_timeout=5) as ws:
            try:
                ws.send(json.dumps({"type": "hello"}))  # the first message: not an auth message
                msg = json.loads(ws.recv(timeout=30))
                return f"open ({msg.get('type')})"
            except ConnectionClosed as e:
                return f"closed {e.rcvd.code if e.rcvd else '?'}"
            except TimeoutError:
                return "open (silent)"
    except InvalidStatus as e:
        return f"refused {e.response.status_code}"


def matrix(base: str, token: str = TOKEN) -> list[dict]:
    http, sockets = app_operations()
    rows = []
    for method, path in http + OPEN_EXTRA:
        rows.append({"kind": "http", "method": method, "path": path,
                     "none": _http(base, method, path, None), "wrong": _http(base, method, path, WRONG),
                     "right": _http(base, method, path, token)})
    for path in sockets:
        rows.append({"kind": "websocket", "method": "WS", "path": path, "none": _socket(base, path, None),
                     "wrong": _socket(base, path, WRONG), "right": _socket(base, path, token)})
    return rows


def markdown(rows: list[dict]) -> str:
    out = ["| operation | no token | wrong token | right token |", "| --- | --- | --- | --- |"]
    out += [f"| {r['method']} {r['path']} | {r['none']} | {r['wrong']} | {r['right']} |" for r in rows]
    return "\n".join(out)


def main(argv: list[str] | None = None) -> int:
    sys.path.insert(0, str(Path(__file__).resolve().parent))
    from attack import start_server

    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--json", default=None, help="also write the rows as JSON here")
    args = p.parse_args(argv)
    with tempfile.TemporaryDirectory(prefix="gesturelets-matrix-") as tmp:
        data = Path(tmp) / "data"
        data.mkdir()
        # many wrong tokens on purpose: no back-off for this run
        proc, base = start_server(data, token=TOKEN, GESTURE_AUTH_FREE_FAILURES="1000000")
        try:
            time.sleep(1.0)
            rows = matrix(base)
        finally:
            proc.terminate()
            proc.wait(20)
    if args.json:
        Path(args.json).write_text(json.dumps(rows, indent=1) + "\n")
    print(markdown(rows))
    return 0


if __name__ == "__main__":
    sys.exit(main())
