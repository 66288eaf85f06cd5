"""Streaming multipart uploads straight to disk, with a size limit, and nothing left behind.

FastAPI's ``UploadFile`` spools the whole body before the endpoint runs; here the body is parsed as it
arrives (python-multipart's push parser), the file part goes into a temporary file under
``data_dir/tmp`` and the upload is refused the moment it passes ``max_upload_bytes`` (413). A body
that ends before the closing boundary is a truncated upload (400). Any error removes the file.

The file keeps two names: the one the user gave (any script: ``видео.mp4``; what the dashboard shows)
and a safe ASCII one for the disk.
"""
from __future__ import annotations

import os
import re
import tempfile
import unicodedata
from dataclasses import dataclass
from pathlib import Path
from typing import Callable

from fastapi import HTTPException, Request
from python_multipart.multipart import MultipartParser, parse_options_header
from starlette.requests import ClientDisconnect

FORM_OVERHEAD = 64 * 1024  # boundary lines and part headers on top of the file itself
MAX_BOUNDARY = 70  # RFC 2046
MAX_PART_HEADER_BYTES = 8 * 1024
MAX_DISPLAY_NAME = 200


@dataclass
class Upload:
    path: Path
    filename: str  # safe for the disk (ASCII)
    content_type: str
    size: int
    kind: str  # what ``accept`` returned
    display_name: str = ""  # as the user named it

    def discard(self) -> None:
        try:
            self.path.unlink()
        except FileNotFoundError:
            pass


def safe_filename(name: str) -> str:
    name = name.replace("\\", "/").rsplit("/", 1)[-1]
    name = re.sub(r"[^A-Za-z0-9._ -]+", "_", name).strip(" .")
    return (name or "upload")[:120]


def display_filename(name: str) -> str:
    """The user's file name as it may be shown: its last path part, NFC, without control characters."""
    name = unicodedata.normalize("NFC", name.replace("\\", "/").rsplit("/", 1)[-1])
    name = "".join(c for c in name if not unicodedata.category(c).startswith("C")).strip(" .")
    return (name or "upload")[:MAX_DISPLAY_NAME]


def _decode_name(raw: bytes) -> str:
    """Browsers and curl send a file name as raw UTF-8 bytes; anything else is taken as Latin-1."""
    try:
        return raw.decode("utf-8")
    except UnicodeDecodeError:
        return raw.decode("latin-1")


def multipart_body_schema(description: str) -> dict:
    """``openapi_extra`` for an endpoint that reads a multipart ``file`` field itself."""
    return {"requestBody": {"required": True, "description": description, "content": {
        "multipart/form-data": {"schema": {"type": "object", "required": ["file"], "properties": {
            "file": {"type": "string", "format": "binary"}}}}}}}


async def receive_upload(request: Request, tmp_dir: Path, max_bytes: int,
                         accept: Callable[[str, str], str | None], accepted_text: str,
                         field: str = "file") -> Upload:
    """Receive one file field of a multipart/form-data request.

    ``accept(filename, content_type)`` returns a kind string, or None to refuse the file (415, with
    ``accepted_text`` saying what is accepted)."""
    ctype, params = parse_options_header(request.headers.get("content-type", ""))
    if ctype != b"multipart/form-data":
        raise HTTPException(415, f"send the file as multipart/form-data in a field named {field!r} "
                                 f"(e.g. curl -F {field}=@FILE ...), not {ctype.decode() or 'no content type'}")
    boundary = params.get(b"boundary")
    if not boundary:
        raise HTTPException(400, "multipart/form-data without a boundary parameter; let the HTTP client build the form")
    if len(boundary) > MAX_BOUNDARY:
        raise HTTPException(400, f"multipart boundary of {len(boundary)} characters; at most {MAX_BOUNDARY} are "
                                 f"allowed (RFC 2046); let the HTTP client build the form")
    limit_text = f"the upload limit is {max_bytes} bytes ({max_bytes / 2 ** 20:.1f} MiB, GESTURE_MAX_UPLOAD_BYTES)"
    length = request.headers.get("content-length")
    if length is not None and length.isdigit() and int(length) > max_bytes + FORM_OVERHEAD:
        raise HTTPException(413, f"file too large: {int(length)} bytes; {limit_text}")

    state = {"headers": {}, "field": b"", "value": b"", "file": None, "done": False, "size": 0, "header_bytes": 0,
             "filename": None, "display": "", "ctype": "", "kind": None, "in_file": False, "found": False,
             "other": 0}
    tmp_dir.mkdir(parents=True, exist_ok=True)

    def on_part_begin() -> None:
        state["headers"] = {}
        state["field"] = state["value"] = b""
        state["in_file"] = False
        state["header_bytes"] = 0

    def count_header(n: int) -> None:
        state["header_bytes"] += n
        if state["header_bytes"] > MAX_PART_HEADER_BYTES:
            raise HTTPException(400, f"a form part's headers are longer than {MAX_PART_HEADER_BYTES} bytes")

    def on_header_field(data: bytes, start: int, end: int) -> None:
        count_header(end - start)
        state["field"] += data[start:end]

    def on_header_value(data: bytes, start: int, end: int) -> None:
        count_header(end - start)
        state["value"] += data[start:end]

    def on_header_end() -> None:
        state["headers"][state["field"].decode("latin-1").lower()] = state["value"]  # raw bytes
        state["field"] = state["value"] = b""

    def on_headers_finished() -> None:
        disp, dparams = parse_options_header(state["headers"].get("content-disposition", b""))
        name = dparams.get(b"name", b"").decode("utf-8", "replace")
        fname = dparams.get(b"filename")
        if name != field:
            return
        if state["found"]:
            raise HTTPException(400, f"send one file per upload (the form has several {field!r} fields)")
        if fname is None:
            raise HTTPException(400, f"the {field!r} field must be a file (with a filename), not a text value")
        display = display_filename(_decode_name(fname))
        filename = safe_filename(display)
        content_type = state["headers"].get("content-type", b"application/octet-stream").decode("latin-1")
        kind = accept(filename, content_type)
        if kind is None:
            raise HTTPException(415, f"unsupported file {display!r} ({content_type}); {accepted_text}")
        fd, path = tempfile.mkstemp(prefix="upload-", dir=tmp_dir)
        state.update(file=os.fdopen(fd, "wb"), path=Path(path), filename=filename, display=display,
                     ctype=content_type, kind=kind, in_file=True, found=True)

    def on_part_data(data: bytes, start: int, end: int) -> None:
        n = end - start
        if state["in_file"]:
            state["size"] += n
            if state["size"] > max_bytes:
                raise HTTPException(413, f"file too large: more than {max_bytes} bytes; {limit_text}")
            state["file"].write(data[start:end])
        else:
            state["other"] += n
            if state["other"] > FORM_OVERHEAD:
                raise HTTPException(413, "form fields other than the file are too large")

    def on_part_end() -> None:
        state["in_file"] = False

    def on_end() -> None:
        state["done"] = True

    parser = MultipartParser(boundary, {
        "on_part_begin": on_part_begin, "on_header_field": on_header_field, "on_header_value": on_header_value,
        "on_header_end": on_header_end, "on_headers_finished": on_headers_finished, "on_part_data": on_part_data,
        "on_part_end": on_part_end, "on_end": on_end}, max_header_count=16)

    def cleanup() -> None:
        f = state.get("file")
        if f is not None and not f.closed:
            f.close()
        p = state.get("path")
        if p is not None:
            try:
                p.unlink()
            except FileNotFoundError:
                pass

    try:
        async for chunk in request.stream():
            if chunk:
                try:
                    parser.write(chunk)
                except HTTPException:
                    raise
                except Exception as e:  # MultipartParseError and friends
                    raise HTTPException(400, f"malformed multipart body ({e}); let the HTTP client build the form")
        if state["file"] is not None:
            state["file"].close()
        if not state["done"]:
            raise HTTPException(400, "upload truncated: the body ended before the multipart closing boundary; "
                                     "send the whole file again")
        if not state["found"]:
            raise HTTPException(400, f"the form has no file field named {field!r}")
        return Upload(path=state["path"], filename=state["filename"], content_type=state["ctype"],
                      size=state["size"], kind=state["kind"], display_name=state["display"])
    except ClientDisconnect:
        cleanup()
        raise HTTPException(400, "upload truncated: the client disconnected before the end of the body")
    except BaseException:
        cleanup()
        raise
