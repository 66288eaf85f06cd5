"""Who may talk to the service, and how much, decided before any request body is read.

:class:`Guard` is a pure ASGI middleware in front of every route:

- ``Host`` must be on the allow-list (``Settings.host_allow_list``: the loopback names for a loopback
  bind), so a page that rebinds its own DNS name to 127.0.0.1 reaches nothing;
- a request or WebSocket handshake that carries ``Origin`` must come from this server's own origin or
  one in ``GESTURE_CORS_ORIGINS`` (a page in the user's browser cannot drive the service, also in the
  token-less loopback mode);
- every ``/api/`` request (reads too: the service holds videos of people) and ``/metrics`` (unless
  ``GESTURE_METRICS_PUBLIC``) needs the bearer token; ``/healthz``, the OpenAPI document and the
  dashboard's static files stay open. A video may also be fetched with a signed, expiring link
  (:meth:`TokenGate.media_link`: a ``<video>`` element cannot send a header, and the main token must
  never be put in a URL);
- wrong tokens are counted per client address: after ``GESTURE_AUTH_FREE_FAILURES`` of them the client
  waits (429 with ``Retry-After``), 1 s doubling up to 60 s; a right token clears the count;
- a JSON body is read only after all of that, and only up to ``GESTURE_MAX_JSON_BYTES`` (413 above);
  uploads stream to disk under their own limit (``app/uploads.py``);
- responses carry a Content-Security-Policy (no framing, scripts from this origin only) and
  ``Cache-Control: no-store`` for API answers.

WebSockets are authorised by :func:`authorize_websocket` (the token in an ``Authorization`` header, or
in a first message ``{"type": "auth", "token": ...}``; ``?token=`` still works and is blanked in the
logs by :class:`RedactSecrets`).
"""
from __future__ import annotations

import asyncio
import base64
import hashlib
import hmac
import json
import logging
import re
import secrets
import threading
import time
from dataclasses import dataclass
from enum import Enum
from typing import TYPE_CHECKING, Any
from urllib.parse import parse_qs, urlsplit

from starlette.datastructures import Headers

from gesturelets.app.settings import Settings, is_loopback
from gesturelets.app.streaming.protocol import CLOSE_FORBIDDEN, CLOSE_TOO_MANY, CLOSE_UNAUTHORIZED

if TYPE_CHECKING:
    from starlette.websockets import WebSocket

log = logging.getLogger("gesturelets.app.security")

#: scope key the Guard sets on a request it let through: how it was authorised
AUTHORISED = "gesturelets.authorised"
#: endpoints that stream a file body to disk under GESTURE_MAX_UPLOAD_BYTES (everything else is JSON)
UPLOAD_ENDPOINTS = {("POST", "/api/clips"), ("POST", "/api/models/import")}
#: a video link: GET/HEAD of this path with ?exp=UNIX_SECONDS&sig=SIGNATURE
MEDIA_PATH = re.compile(r"^/api/clips/[^/]+/video$")
BACKOFF_MAX_S = 60.0
FAILURE_MEMORY_S = 600.0
MAX_TRACKED_CLIENTS = 10_000
MAX_AUTH_MESSAGE = 4096
_CSP_HOST = re.compile(r"^[A-Za-z0-9.\-:\[\]]+$")


def needs_token(path: str, settings: Settings) -> bool:
    if path == "/metrics":
        return not settings.metrics_public
    return path == "/api" or path.startswith(("/api/", "/ws/"))


class Verdict(Enum):
    OK = "ok"
    MISSING = "missing"
    WRONG = "wrong"
    THROTTLED = "throttled"
    OFF_LOOPBACK = "off-loopback"


@dataclass
class _Failures:
    count: int = 0
    last: float = 0.0
    until: float = 0.0


class TokenGate:
    """The token check shared by HTTP and WebSockets, its per-client back-off, and signed media links."""

    def __init__(self, settings: Settings) -> None:
        self.settings = settings
        self._failures: dict[str, _Failures] = {}
        self._lock = threading.Lock()
        self._link_key = secrets.token_bytes(32)  # links die with the process

    def check(self, client: str, presented: str | None, scope: dict) -> tuple[Verdict, float]:
        """(verdict, seconds to wait) for a request from ``client`` presenting ``presented``."""
        token = self.settings.api_token
        if token is None:
            return (Verdict.OFF_LOOPBACK, 0.0) if reached_off_loopback(scope) else (Verdict.OK, 0.0)
        if presented is None:
            return Verdict.MISSING, 0.0
        now = time.monotonic()
        with self._lock:
            f = self._failures.get(client)
            if f is not None and now < f.until:
                return Verdict.THROTTLED, f.until - now
        if secrets.compare_digest(presented.encode("utf-8", "surrogateescape"), token.encode()):
            with self._lock:
                self._failures.pop(client, None)
            return Verdict.OK, 0.0
        with self._lock:
            f = self._failures.get(client)
            if f is None or now - f.last > FAILURE_MEMORY_S:
                if len(self._failures) >= MAX_TRACKED_CLIENTS:
                    self._failures.pop(next(iter(self._failures)))
                f = self._failures[client] = _Failures()
            f.count += 1
            f.last = now
            free = self.settings.auth_free_failures
            if f.count >= free:
                f.until = now + min(BACKOFF_MAX_S, 2.0 ** (f.count - free))
                log.warning("%d wrong tokens from %s; it waits %.0f s", f.count, client, f.until - now)
                return Verdict.WRONG, f.until - now
        return Verdict.WRONG, 0.0

    # -- signed media links -------------------------------------------------------------------
    def _signature(self, path: str, expires: int) -> str:
        mac = hmac.new(self._link_key, f"{path}\n{expires}".encode(), hashlib.sha256).digest()
        return base64.urlsafe_b64encode(mac[:24]).decode()

    def media_link(self, path: str) -> tuple[str, int]:
        """A URL for ``path`` that works without the token until it expires: (url, expires_at)."""
        expires = int(time.time() + self.settings.media_link_ttl_s)
        return f"{path}?exp={expires}&sig={self._signature(path, expires)}", expires

    def media_link_valid(self, path: str, query_string: bytes) -> bool:
        if not MEDIA_PATH.match(path):
            return False
        q = parse_qs(query_string.decode("latin-1"))
        try:
            expires = int(q["exp"][0])
            sig = q["sig"][0]
        except (KeyError, IndexError, ValueError):
            return False
        return expires >= time.time() and hmac.compare_digest(sig.encode(), self._signature(path, expires).encode())


def reached_off_loopback(scope: dict) -> bool:
    """True when the connection came in on a non-loopback address (the app started by some other
    launcher on 0.0.0.0 without a token): then the token-less mode must not apply."""
    server = scope.get("server")
    return bool(server) and not is_loopback(str(server[0]))


def client_of(scope: dict) -> str:
    client = scope.get("client")
    return str(client[0]) if client else "unknown"


def bearer_of(headers: Headers) -> str | None:
    auth = headers.get("authorization")
    if auth is None:
        return None
    scheme, _, value = auth.partition(" ")
    return value.strip() if scheme.lower() == "bearer" and value.strip() else ""


def host_name(host_header: str) -> str:
    """The name part of a Host header value (``[::1]:8000`` -> ``::1``)."""
    h = host_header.strip().lower()
    if h.startswith("["):
        return h[1:h.find("]")] if "]" in h else h[1:]
    return h.rsplit(":", 1)[0] if h.count(":") == 1 else h


def origin_allowed(origin: str, host_header: str, scheme: str, settings: Settings) -> bool:
    if origin in settings.cors_origins or "*" in settings.cors_origins:
        return True
    try:
        parts = urlsplit(origin)
    except ValueError:
        return False
    if parts.scheme not in ("http", "https") or not parts.netloc:
        return False  # "null" (sandboxed frames, file://) and anything odd
    expected = {"http": "ws", "https": "wss"}
    same_scheme = parts.scheme == scheme or expected.get(parts.scheme) == scheme
    return same_scheme and parts.netloc.lower() == host_header.strip().lower()


def _unauthorised(verdict: Verdict, retry_after: float) -> tuple[int, str, dict]:
    if verdict is Verdict.MISSING:
        return 401, ("missing bearer token: send the header 'Authorization: Bearer <token>' with the server's "
                     "GESTURE_API_TOKEN"), {"WWW-Authenticate": "Bearer"}
    if verdict is Verdict.THROTTLED or retry_after > 0:
        wait = max(1, round(retry_after))
        return 429, (f"too many wrong tokens from this address: wait {wait} s, then use the server's "
                     f"GESTURE_API_TOKEN"), {"Retry-After": str(wait)}
    if verdict is Verdict.WRONG:
        return 401, "wrong bearer token: use the server's GESTURE_API_TOKEN", {"WWW-Authenticate": "Bearer"}
    return 403, ("this server has no GESTURE_API_TOKEN, so it only answers on a loopback address; set "
                 "GESTURE_API_TOKEN and restart it"), {}


def security_headers(host_header: str, path: str) -> list[tuple[bytes, bytes]]:
    host = host_header if _CSP_HOST.match(host_header or "") else ""
    sockets = f" ws://{host} wss://{host}" if host else ""
    csp = ("default-src 'self'; script-src 'self'; style-src 'self' 'unsafe-inline'; img-src 'self' data: blob:; "
           f"media-src 'self' blob:; connect-src 'self'{sockets}; worker-src 'self' blob:; object-src 'none'; "
           "base-uri 'none'; form-action 'self'; frame-ancestors 'none'")
    out = [(b"content-security-policy", csp.encode()), (b"x-content-type-options", b"nosniff"),
           (b"x-frame-options", b"DENY"), (b"referrer-policy", b"no-referrer"),
           (b"cross-origin-opener-policy", b"same-origin")]
    if path.startswith("/api/") or path == "/metrics":
        out.append((b"cache-control", b"no-store"))
    return out


class Guard:
    """The pure ASGI middleware described in the module docstring."""

    def __init__(self, app: Any, settings: Settings, gate: TokenGate) -> None:
        self.app = app
        self.settings = settings
        self.gate = gate

    async def __call__(self, scope, receive, send):
        kind = scope["type"]
        if kind not in ("http", "websocket"):
            return await self.app(scope, receive, send)
        headers = Headers(scope=scope)
        host = headers.get("host", "")
        path = scope.get("path", "")
        if kind == "http":
            send = self._with_headers(send, host, path)
        refusal = self._check_host(host) or self._check_origin(headers, host, scope)
        if refusal:
            log.warning("refused %s %s from %s: %s", kind, path, client_of(scope), refusal)
            return await self._refuse(scope, send, 403, refusal)
        if kind == "websocket":
            return await self.app(scope, receive, send)  # the token: authorize_websocket
        method = scope.get("method", "GET")
        if method != "OPTIONS" and needs_token(path, self.settings):
            how = self._authorise(scope, headers, method, path)
            if isinstance(how, tuple):
                status, detail, extra = how
                return await self._refuse(scope, send, status, detail, extra)
            scope[AUTHORISED] = how
        elif method != "OPTIONS":
            scope[AUTHORISED] = "open"
        if (method, path) not in UPLOAD_ENDPOINTS and method in ("POST", "PUT", "PATCH", "DELETE"):
            receive = await self._read_capped(scope, receive, send, headers)
            if receive is None:
                return
        await self.app(scope, receive, send)

    # -- checks -----------------------------------------------------------------------------------
    def _check_host(self, host: str) -> str | None:
        allowed = self.settings.host_allow_list
        if allowed is None or host_name(host) in allowed:
            return None
        return (f"Host {host!r} is not one this server answers to; add it to GESTURE_ALLOWED_HOSTS if the server is "
                f"reached under that name")

    def _check_origin(self, headers: Headers, host: str, scope: dict) -> str | None:
        origin = headers.get("origin")
        if origin is None or origin_allowed(origin, host, scope.get("scheme", "http"), self.settings):
            return None
        return (f"cross-origin request from {origin[:100]!r} refused: only this server's own pages and "
                f"GESTURE_CORS_ORIGINS may use it")

    def _authorise(self, scope: dict, headers: Headers, method: str, path: str) -> str | tuple[int, str, dict]:
        presented = bearer_of(headers)
        if presented is None and method in ("GET", "HEAD") and scope.get("query_string") \
                and self.gate.media_link_valid(path, scope["query_string"]):
            return "signed link"
        verdict, wait = self.gate.check(client_of(scope), presented, scope)
        if verdict is Verdict.OK:
            return "token" if self.settings.api_token is not None else "loopback"
        return _unauthorised(verdict, wait)

    # -- responses --------------------------------------------------------------------------------
    def _with_headers(self, send, host: str, path: str):
        extra = security_headers(host, path)

        async def wrapped(message):
            if message["type"] == "http.response.start":
                present = {k.lower() for k, _ in message.get("headers", [])}
                message = {**message, "headers": list(message.get("headers", [])) +
                           [(k, v) for k, v in extra if k not in present]}
            await send(message)
        return wrapped

    async def _refuse(self, scope, send, status: int, detail: str, extra: dict | None = None) -> None:
        if scope["type"] == "websocket":
            await send({"type": "websocket.close", "code": CLOSE_FORBIDDEN, "reason": detail[:120]})
            return
        body = json.dumps({"detail": detail}).encode()
        headers = [(b"content-type", b"application/json"), (b"content-length", str(len(body)).encode())]
        headers += [(k.lower().encode(), v.encode()) for k, v in (extra or {}).items()]
        await send({"type": "http.response.start", "status": status, "headers": headers})
        await send({"type": "http.response.body", "body": body})

    async def _read_capped(self, scope, receive, send, headers: Headers):
        """Read the whole (JSON) body, at most GESTURE_MAX_JSON_BYTES of it; a receive that replays it, or
        None when the request was answered (413)."""
        cap = self.settings.max_json_bytes
        too_big = (f"request body too large: more than {cap} bytes (GESTURE_MAX_JSON_BYTES); JSON requests "
                   f"are small, files go to the upload endpoints")
        length = headers.get("content-length")
        if length is not None and (not length.strip().isdigit() or int(length) > cap):
            await self._refuse(scope, send, 413, too_big)
            return None
        chunks, size = [], 0
        while True:
            message = await receive()
            if message["type"] != "http.request":  # the client went away
                first = message
                break
            body = message.get("body", b"")
            size += len(body)
            if size > cap:
                await self._refuse(scope, send, 413, too_big)
                return None
            chunks.append(body)
            if not message.get("more_body", False):
                first = {"type": "http.request", "body": b"".join(chunks), "more_body": False}
                break
        pending = [first]

        async def replay():
            return pending.pop() if pending else await receive()
        return replay


async def authorize_websocket(websocket: WebSocket) -> bool:
    """Accept the socket, then check its token: an ``Authorization: Bearer`` header, ``?token=`` (kept
    for old clients; blanked in the logs), or a first message ``{"type": "auth", "token": TOKEN}`` sent
    within GESTURE_WS_AUTH_TIMEOUT_S. A missing or wrong token closes it with 4401 (4429 while the client
    must wait after wrong tokens) and a reason; accepting first lets every client library see them."""
    settings: Settings = websocket.app.state.settings
    gate: TokenGate = websocket.app.state.token_gate
    await websocket.accept()
    if settings.api_token is None:
        if reached_off_loopback(websocket.scope):
            await websocket.close(code=CLOSE_FORBIDDEN, reason="this server has no token: loopback only")
            return False
        return True
    presented = bearer_of(websocket.headers)
    if presented is None:
        presented = websocket.query_params.get("token")
    if presented is None:
        presented = await _auth_message(websocket, settings.ws_auth_timeout_s)
        if presented is None:
            return False
    verdict, wait = gate.check(client_of(websocket.scope), presented, websocket.scope)
    if verdict is Verdict.OK:
        return True
    if wait > 0:
        await websocket.close(code=CLOSE_TOO_MANY, reason=f"too many wrong tokens: wait {max(1, round(wait))} s")
    else:
        await websocket.close(code=CLOSE_UNAUTHORIZED, reason="wrong token" if presented else "missing token")
    return False


async def _auth_message(websocket: WebSocket, timeout_s: float) -> str | None:
    """The token of the socket's first message, or None after closing it (4401) with what to send."""
    how = 'missing token: send {"type": "auth", "token": TOKEN} first'
    try:
        message = await asyncio.wait_for(websocket.receive(), timeout_s)
    except asyncio.TimeoutError:
        await websocket.close(code=CLOSE_UNAUTHORIZED, reason=how)
        return None
    if message["type"] == "websocket.disconnect":
        return None
    text = message.get("text")
    token = None
    if text is not None and len(text) <= MAX_AUTH_MESSAGE:
        try:
            obj = json.loads(text)
        except ValueError:
            obj = None
        if isinstance(obj, dict) and obj.get("type") == "auth" and isinstance(obj.get("token"), str):
            token = obj["token"]
    if token is None:
        await websocket.close(code=CLOSE_UNAUTHORIZED, reason=how)
    return token


class RedactSecrets(logging.Filter):
    """Blanks ``token=`` and ``sig=`` query values in log lines (uvicorn logs every URL it serves)."""

    PATTERN = re.compile(r"([?&](?:token|sig)=)[^&\s\"']*")

    def filter(self, record: logging.LogRecord) -> bool:
        try:
            text = record.getMessage()
        except Exception:  # noqa: BLE001 - a malformed record is not ours to fix
            return True
        if "token=" in text or "sig=" in text:
            if isinstance(record.args, tuple) and record.args:
                # uvicorn's access formatter unpacks the five arguments itself: blank them one by one
                record.args = tuple(self.PATTERN.sub(r"\1***", a) if isinstance(a, str) else a for a in record.args)
            else:
                record.msg = self.PATTERN.sub(r"\1***", text)
                record.args = ()
        return True


def install_log_redaction() -> None:
    for name in ("uvicorn", "uvicorn.error", "uvicorn.access"):
        logger = logging.getLogger(name)
        if not any(isinstance(f, RedactSecrets) for f in logger.filters):
            logger.addFilter(RedactSecrets())
