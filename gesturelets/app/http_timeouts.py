"""uvicorn's HTTP protocol with a deadline for a request's headers.

uvicorn closes an idle keep-alive connection, but a client that connects and then sends nothing, or
half a request line, holds its connection (and a file descriptor) for ever: a few hundred of them and
the service cannot accept anyone else. Here every connection must complete a request's headers within
``timeout_s`` of connecting or of the previous response; otherwise it is closed, with a 408 when part
of a request had come (an idle connection is just closed, as a keep-alive one would be). The body is
not under this deadline (uploads take as long as they take).
"""
from __future__ import annotations

import asyncio


def _base_protocol() -> type:
    try:
        import httptools  # noqa: F401 - what uvicorn's "auto" picks when it is installed
        from uvicorn.protocols.http.httptools_impl import HttpToolsProtocol
        return HttpToolsProtocol
    except ImportError:
        from uvicorn.protocols.http.h11_impl import H11Protocol
        return H11Protocol


def header_timeout_protocol(timeout_s: float) -> type[asyncio.Protocol]:
    """A uvicorn HTTP protocol class (``uvicorn.run(..., http=...)``) with a header deadline."""
    base = _base_protocol()

    class HeaderDeadlineProtocol(base):  # type: ignore[misc, valid-type]
        _header_timer: asyncio.TimerHandle | None = None
        _timed_cycle: object | None = None
        _started = False  # bytes of a request arrived since the last response

        def connection_made(self, transport):  # noqa: ANN001 - uvicorn's signature
            super().connection_made(transport)
            self._arm()

        def data_received(self, data: bytes) -> None:
            self._started = True
            super().data_received(data)
            if self.transport.get_protocol() is not self:  # upgraded to a WebSocket
                self._disarm()
            elif self.cycle is not None and self.cycle is not self._timed_cycle:  # a request's headers are in
                self._timed_cycle = self.cycle
                self._disarm()

        def on_response_complete(self) -> None:
            super().on_response_complete()
            self._started = False
            if not self.transport.is_closing():
                self._arm()  # the next request's headers (uvicorn's keep-alive timeout also applies)

        def connection_lost(self, exc: Exception | None) -> None:
            self._disarm()
            super().connection_lost(exc)

        def _arm(self) -> None:
            if self._header_timer is None:
                self._header_timer = self.loop.call_later(timeout_s, self._headers_too_slow)

        def _disarm(self) -> None:
            if self._header_timer is not None:
                self._header_timer.cancel()
                self._header_timer = None

        def _headers_too_slow(self) -> None:
            self._header_timer = None
            if self.transport.is_closing() or (self.cycle is not None and not self.cycle.response_complete):
                return  # closed, or serving a (pipelined) request whose headers did arrive
            if not self._started:
                self.transport.close()
                return
            body = f"request headers not received within {timeout_s:g} s (GESTURE_HEADER_TIMEOUT_S)".encode()
            self.transport.write(b"HTTP/1.1 408 Request Timeout\r\ncontent-type: text/plain; charset=utf-8\r\n"
                                 b"connection: close\r\ncontent-length: " + str(len(body)).encode() + b"\r\n\r\n"
                                 + body)
            self.transport.close()

    HeaderDeadlineProtocol.__name__ = f"HeaderDeadline{base.__name__}"
    return HeaderDeadlineProtocol
