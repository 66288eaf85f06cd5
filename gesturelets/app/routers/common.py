"""Shared bits of the routers: error responses for the OpenAPI document."""
from __future__ import annotations

from gesturelets.app.schemas import Error


def errors(*codes: int) -> dict:
    text = {400: "bad request", 401: "missing or wrong bearer token", 404: "unknown id", 409: "conflict with the "
            "current state", 413: "upload too large", 415: "unsupported content type", 416: "range not satisfiable",
            422: "invalid input", 503: "starting up"}
    return {c: {"model": Error, "description": text.get(c, "error")} for c in codes}
