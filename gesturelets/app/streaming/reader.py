"""A server-side source's frames, read in a process of its own.

OpenCV's FFmpeg backend opens every capture under one process-wide lock, so a camera URL that hangs
while connecting held up every other source of the server (three such URLs delayed a local file from
0.2 s to 19.6 s). Each source therefore reads in its own worker process (from the jobs' forkserver,
which has OpenCV loaded): :func:`read_frames` runs there and sends ``("opened", fps)``, then
``("frame", index, timestamp, scale, image)`` per frame, then ``("end", frames)`` or ``("error",
message)``. :class:`ReaderProcess` is the server's end: it waits at most ``timeout_s`` for each of
them, and killing the process stops a source at once whatever FFmpeg is doing. A decoder that crashes
on a hostile stream takes down only its reader.
"""
from __future__ import annotations

from typing import Iterator


class ReaderTimeout(TimeoutError):
    pass


def read_frames(spec: int | str, resize: tuple[int, int] | None, conn) -> None:
    """The reader process's entry point."""
    from gesturelets.inference.sources import open_source

    try:
        try:
            source = open_source(spec, resize=resize)
        except Exception as e:  # noqa: BLE001 - SourceError, or the capture backend's own
            conn.send(("error", str(e) or type(e).__name__))
            return
        with source:
            conn.send(("opened", float(getattr(source, "fps", 0) or 0)))
            n = 0
            try:
                for frame in source:
                    conn.send(("frame", int(frame.index), getattr(frame, "timestamp", None),
                               tuple(getattr(frame, "scale", None) or (1.0, 1.0)), frame.image))
                    n += 1
            except (BrokenPipeError, EOFError):
                return  # the server stopped the source
            except Exception as e:  # noqa: BLE001 - a camera that fails mid-stream
                conn.send(("error", str(e) or type(e).__name__))
                return
            conn.send(("end", n))
    except (BrokenPipeError, EOFError, OSError):
        pass
    finally:
        try:
            conn.close()
        except OSError:
            pass


class ReaderProcess:
    """The server's end of one reader process."""

    def __init__(self, spec: int | str, resize: tuple[int, int] | None, timeout_s: float, name: str) -> None:
        from gesturelets.app.jobs import worker_context

        ctx = worker_context()
        self.timeout_s = timeout_s
        self.conn, child = ctx.Pipe(duplex=False)
        self.process = ctx.Process(target=read_frames, args=(spec, resize, child), name=name, daemon=True)
        self.process.start()
        child.close()
        self.fps = 0.0

    def _next(self, timeout_s: float) -> tuple:
        if not self.conn.poll(timeout_s):
            raise ReaderTimeout(f"no frame within {timeout_s:g} s (GESTURE_SOURCE_OPEN_TIMEOUT_S)")
        try:
            return self.conn.recv()
        except (EOFError, OSError):
            self.process.join(1)
            code = self.process.exitcode
            raise ConnectionError(f"the source's reader process ended (exit code {code})") from None

    def open(self, timeout_s: float) -> float:
        """Wait until the source is open; its nominal fps (0 when unknown). Raises on failure."""
        msg = self._next(timeout_s)
        if msg[0] == "error":
            raise ConnectionError(msg[1])
        self.fps = float(msg[1])
        return self.fps

    def frames(self) -> Iterator[tuple[int, float | None, tuple[float, float], object]]:
        while True:
            msg = self._next(self.timeout_s)
            if msg[0] == "frame":
                yield msg[1], msg[2], msg[3], msg[4]
            elif msg[0] == "end":
                return
            elif msg[0] == "error":
                raise ConnectionError(msg[1])

    def kill(self) -> None:
        """Stop reading now (safe from any thread)."""
        if self.process.is_alive():
            self.process.kill()

    def close(self) -> None:
        self.kill()
        self.process.join(5)
        try:
            self.conn.close()
        except OSError:
            pass
