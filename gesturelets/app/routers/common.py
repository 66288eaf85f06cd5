"""Shared bits of the routers: error responses for the OpenAPI document, and what every protected router
carries (the token, and its two refusals)."""
from __future__ import annotations

from urllib.parse import quote

from gesturelets.app.deps import Auth
from gesturelets.app.schemas import Error


def errors(*codes: int) -> dict:
    text = {400: "bad request", 401: "missing or wrong bearer token", 403: "refused (Host, Origin, or a path "
            "outside the allowed folders)", 404: "unknown id", 409: "conflict with the current state",
            413: "body too large (GESTURE_MAX_JSON_BYTES for JSON, GESTURE_MAX_UPLOAD_BYTES for files)",
            415: "unsupported content type", 416: "range not satisfiable", 422: "invalid input",
            429: "too many wrong tokens from this address: wait Retry-After seconds", 503: "starting up"}
    return {c: {"model": Error, "description": text.get(c, "error")} for c in codes}


#: ``APIRouter(..., **PROTECTED)``: every endpoint of the router needs the token (reads too)
PROTECTED = {"dependencies": [Auth], "responses": errors(401, 429)}


def content_disposition(kind: str, filename: str) -> str:
    """``attachment``/``inline`` with the name in UTF-8 (RFC 6266) and an ASCII stand-in for old clients."""
    ascii_name = "".join(c if c.isascii() and c.isprintable() and c not in '"\\' else "_" for c in filename)
    return f"{kind}; filename*=UTF-8''{quote(filename, safe='')}; filename=\"{ascii_name}\""
