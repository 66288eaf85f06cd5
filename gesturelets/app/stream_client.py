"""``gesturelets stream-client``: the reference ``/ws/stream`` client and load generator.

It replays a video (or a camera, an image folder, or a skeleton-sequence file) the way the tablet
does: at a fixed frame rate, each frame JPEG-encoded after a small JSON header carrying the frame id
and the client's timestamp (skeleton files are sent as ``skeletons`` messages instead). It measures
the latency from sending a frame to receiving that frame's result, prints gesture events as they
arrive, and prints one JSON object last:

    {"latency_ms": {"p50", "p95", "p99", ...}, "fps", "frames_sent", "frames_dropped", ...}

``--clients N`` runs N such tablets concurrently (one asyncio task each, staggered within a frame
period), ``--duration S`` keeps replaying for S seconds (the soak test), and the server's resident
memory is read from ``/metrics`` before and after.
"""
from __future__ import annotations

import asyncio
import json
import math
import sys
import threading
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any
from urllib.parse import urlsplit, urlunsplit

import numpy as np

from gesturelets.app.errors import UserError


# ---------------------------------------------------------------------------------------------
# what to send


def _parse_size(text: str | None) -> tuple[int, int] | None:
    if text is None or text.lower() in ("", "original", "none"):
        return None
    from gesturelets.inference.models import parse_size

    try:
        w, h = parse_size(text)
    except ValueError:
        raise UserError(f"--size must look like 320x240 or 'original', not {text!r}") from None
    if w <= 0 or h <= 0:
        raise UserError("--size: width and height must be positive")
    return w, h


class Feed:
    """Messages to send: ``get(i)`` -> list of messages (str = JSON text, bytes = binary) for frame i."""

    live = False
    count: int | None = None
    kind = "jpeg"

    def get(self, i: int, frame_id: int, timestamp: float) -> list[str | bytes]:  # pragma: no cover
        raise NotImplementedError

    def close(self) -> None:
        pass


def _encode(image: np.ndarray, size: tuple[int, int] | None, quality: int) -> bytes:
    """JPEG of ``image``, first shrunk to fit ``size`` (long and short side, turned like the frame)."""
    import cv2

    from gesturelets.inference.geometry import oriented_size

    if size is not None:
        h, w = image.shape[:2]
        tw, th = oriented_size(w, h, size)
        s = min(tw / w, th / h)
        if s < 1.0:
            image = cv2.resize(image, (max(1, round(w * s)), max(1, round(h * s))), interpolation=cv2.INTER_AREA)
    ok, buf = cv2.imencode(".jpg", image, [cv2.IMWRITE_JPEG_QUALITY, int(quality)])
    if not ok:
        raise UserError("could not JPEG-encode a frame")
    return buf.tobytes()


def _header(frame_id: int, timestamp: float) -> str:
    return json.dumps({"type": "frame", "frame_id": frame_id, "timestamp": timestamp})


class RecordedFeed(Feed):
    """A video / image folder, read once and JPEG-encoded up front (so encoding never delays sending),
    then replayed in a loop."""

    def __init__(self, frames: list[bytes], width: int, height: int) -> None:
        self.frames = frames
        self.count = len(frames)
        self.width, self.height = width, height

    def get(self, i: int, frame_id: int, timestamp: float) -> list[str | bytes]:
        return [_header(frame_id, timestamp), self.frames[i % self.count]]


class LiveFeed(Feed):
    """A camera: a thread keeps the newest encoded frame; every client sends the newest one."""

    live = True

    def __init__(self, source: Any, size: tuple[int, int] | None, quality: int) -> None:
        self.source = source
        self._latest: bytes | None = None
        self._error: BaseException | None = None
        self._ready = threading.Event()
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._read, args=(size, quality), daemon=True)
        self._thread.start()
        if not self._ready.wait(15.0):
            raise UserError(f"{source.name}: no frame within 15 s")
        if self._error is not None and self._latest is None:
            raise UserError(str(self._error))

    def _read(self, size, quality) -> None:
        try:
            for frame in self.source:
                if self._stop.is_set():
                    return
                self._latest = _encode(frame.image, size, quality)
                self._ready.set()
        except Exception as e:  # noqa: BLE001 - reported by get()
            self._error = e
        finally:
            self._ready.set()

    @property
    def ended(self) -> bool:
        """The camera or stream stopped delivering frames."""
        return not self._thread.is_alive()

    def get(self, i: int, frame_id: int, timestamp: float) -> list[str | bytes]:
        if self._latest is None:
            raise UserError(f"camera stopped: {self._error}")
        return [_header(frame_id, timestamp), self._latest]

    def close(self) -> None:
        self._stop.set()
        self.source.close()


class SkeletonFeed(Feed):
    """A skeleton-sequence file sent as ``skeletons`` messages (a tablet running its own pose model)."""

    kind = "skeletons"

    def __init__(self, path: Path) -> None:
        from gesturelets.skeletons.sequence_file import read_skeleton_file

        seq = read_skeleton_file(path)
        if getattr(seq, "space", "image") != "image":
            raise UserError(f"{path}: only image-space skeletons can be streamed (this file is {seq.space})")
        total = max((t.start + len(t.keypoints) for t in seq.tracks), default=0)
        if total == 0:
            raise UserError(f"{path}: the file has no frames")
        self.joint_set = seq.joint_set if isinstance(seq.joint_set, str) else seq.joint_set.name
        self.width, self.height = seq.width, seq.height
        self.count = total
        self.people: list[list[dict]] = [[] for _ in range(total)]
        for track in seq.tracks:
            kps = np.asarray(track.keypoints, dtype=np.float64)
            for k, kp in enumerate(kps):
                rows = [None if not (np.isfinite(x) and np.isfinite(y)) or s <= 0 else
                        [round(float(x), 2), round(float(y), 2), round(float(s), 3)] for x, y, s in kp[:, :3]]
                if any(r is not None for r in rows):
                    self.people[track.start + k].append({"keypoints": rows})

    def get(self, i: int, frame_id: int, timestamp: float) -> list[str | bytes]:
        msg = {"type": "skeletons", "frame_id": frame_id, "timestamp": timestamp, "joint_set": self.joint_set,
               "people": self.people[i % self.count]}
        if self.width and self.height:
            msg["width"], msg["height"] = int(self.width), int(self.height)
        return [json.dumps(msg, separators=(",", ":"))]


def open_feed(spec: str, size: tuple[int, int] | None, quality: int, max_frames: int | None) -> Feed:
    path = Path(spec).expanduser()
    if path.is_file() and path.suffix.lower() == ".json":
        return SkeletonFeed(path)
    from gesturelets.inference.sources import SourceError, open_source

    try:
        source = open_source(spec)
    except SourceError as e:
        raise UserError(str(e)) from None
    if getattr(source, "live", False):
        return LiveFeed(source, size, quality)
    limit = max_frames if max_frames else 1800  # a long video loops over its first minute
    frames: list[bytes] = []
    with source:
        for frame in source:
            frames.append(_encode(frame.image, size, quality))
            if len(frames) >= limit:
                break
        width, height = source.width or 0, source.height or 0
    if not frames:
        raise UserError(f"{spec}: no frames")
    return RecordedFeed(frames, width, height)


# ---------------------------------------------------------------------------------------------
# the clients


@dataclass
class ClientStats:
    index: int
    sent: int = 0
    results: int = 0
    errors: int = 0
    events: int = 0
    dropped: int = 0  # as reported by the server (cumulative on this connection)
    latencies: list[float] = field(default_factory=list)  # seconds
    server_ms: list[float] = field(default_factory=list)
    first_send: float | None = None
    last_result: float | None = None
    failure: str | None = None


def metrics_url(ws_url: str) -> str:
    parts = urlsplit(ws_url)
    scheme = {"ws": "http", "wss": "https"}.get(parts.scheme, parts.scheme)
    return urlunsplit((scheme, parts.netloc, "/metrics", "", ""))


def server_rss_bytes(ws_url: str, token: str | None, timeout: float = 5.0) -> float | None:
    """``process_resident_memory_bytes`` from the server's ``/metrics`` (None if unavailable)."""
    import httpx

    try:
        headers = {"Authorization": f"Bearer {token}"} if token else {}
        r = httpx.get(metrics_url(ws_url), headers=headers, timeout=timeout)
        if r.status_code != 200:
            return None
        for line in r.text.splitlines():
            if line.startswith("process_resident_memory_bytes"):
                return float(line.split()[-1])
    except (httpx.HTTPError, ValueError):
        return None
    return None


def _print(line: str, stream=None) -> None:
    print(line, file=stream or sys.stdout, flush=True)


async def run_client(index: int, url: str, feed: Feed, args: Any, stats: ClientStats, offset: float,
                     deadline: float | None) -> None:
    from websockets.asyncio.client import connect
    from websockets.exceptions import ConnectionClosed

    sent_at: dict[int, float] = {}
    last_id: list[int] = [-1]
    all_answered = asyncio.Event()
    loop = asyncio.get_running_loop()

    hello: dict[str, Any] = {"type": "hello"}
    for key, value in (("model", args.model), ("pose_model", args.pose_model),
                       ("min_probability", args.min_probability)):
        if value is not None:
            hello[key] = value
    if args.gestures:
        hello["gestures"] = [g.strip() for g in args.gestures.split(",") if g.strip()]

    try:
        headers = {"Authorization": f"Bearer {args.token}"} if args.token else None  # never in the URL
        async with connect(url, max_size=None, compression=None, open_timeout=args.timeout,
                           ping_interval=None, close_timeout=2, additional_headers=headers) as ws:
            await ws.send(json.dumps(hello))
            ready = json.loads(await asyncio.wait_for(ws.recv(), args.timeout))
            if ready.get("type") != "ready":
                stats.failure = ready.get("message") or f"expected a ready message, got {ready.get('type')}"
                return

            async def receive() -> None:
                async for raw in ws:
                    if isinstance(raw, bytes):
                        continue
                    msg = json.loads(raw)
                    kind = msg.get("type")
                    now = time.perf_counter()
                    if kind == "result":
                        t = sent_at.pop(msg.get("frame_id"), None)
                        # frames older than this one were dropped by the server: forget them
                        for fid in [f for f in sent_at if isinstance(f, int) and isinstance(msg.get("frame_id"), int)
                                    and f < msg["frame_id"]]:
                            del sent_at[fid]
                        if t is not None:
                            stats.latencies.append(now - t)
                        stats.results += 1
                        stats.last_result = now
                        stats.dropped = int(msg.get("dropped") or 0)
                        if msg.get("server_ms") is not None:
                            stats.server_ms.append(float(msg["server_ms"]))
                        for ev in msg.get("events") or ():
                            stats.events += 1
                            _print(f"event client={index} frame={msg.get('frame_id')} {ev.get('label')} "
                                   f"track={ev.get('track')} frames={ev.get('start')}-{ev.get('end')} "
                                   f"emitted={ev.get('emitted')} p={ev.get('probability')}")
                    elif kind == "error":
                        stats.errors += 1
                        if not args.quiet:
                            _print(f"client {index}: server error: {msg.get('message')}", sys.stderr)
                        sent_at.pop(msg.get("frame_id"), None)
                    elif kind == "ready" and not args.quiet:
                        _print(f"client {index}: {msg.get('reason')}: model "
                               f"{(msg.get('model') or {}).get('id')}", sys.stderr)
                    if last_id[0] >= 0 and not any(f <= last_id[0] for f in sent_at if isinstance(f, int)):
                        all_answered.set()

            receiver = asyncio.create_task(receive())
            period = 1.0 / args.fps
            t0 = loop.time() + offset
            i = 0
            try:
                while True:
                    if args.frames and i >= args.frames:
                        break
                    if not args.frames and not args.duration and not feed.live and i >= (feed.count or 0):
                        break
                    if deadline is not None and loop.time() >= deadline:
                        break
                    if feed.live and i > 0 and getattr(feed, "ended", False):  # its last frame was sent
                        if not args.quiet:
                            _print(f"client {index}: the camera stopped", sys.stderr)
                        break
                    if receiver.done():
                        break
                    delay = t0 + i * period - loop.time()
                    if delay > 0:
                        await asyncio.sleep(delay)
                    frame_id = i
                    msgs = feed.get(i, frame_id, time.time())
                    now = time.perf_counter()
                    if stats.first_send is None:
                        stats.first_send = now
                    sent_at[frame_id] = now
                    for m in msgs:
                        await ws.send(m)
                    stats.sent += 1
                    i += 1
                last_id[0] = i - 1
                if sent_at:
                    try:  # the results still in flight
                        await asyncio.wait_for(all_answered.wait(), args.drain)
                    except asyncio.TimeoutError:
                        pass
            finally:
                receiver.cancel()
                await asyncio.gather(receiver, return_exceptions=True)
    except (OSError, ConnectionClosed, asyncio.TimeoutError) as e:
        rcvd = getattr(e, "rcvd", None)  # the close frame the server sent, if any
        reason = (rcvd.reason if rcvd is not None else "") or str(e)
        code = rcvd.code if rcvd is not None else None
        stats.failure = f"{type(e).__name__}: {reason}" + (f" (close code {code})" if code else "")


def _percentiles(values: list[float], scale: float = 1.0) -> dict:
    if not values:
        return {"p50": None, "p95": None, "p99": None, "mean": None, "max": None}
    a = np.asarray(values, dtype=np.float64) * scale
    p50, p95, p99 = np.percentile(a, [50, 95, 99])
    return {"p50": round(float(p50), 2), "p95": round(float(p95), 2), "p99": round(float(p99), 2),
            "mean": round(float(a.mean()), 2), "max": round(float(a.max()), 2)}


async def run_clients(url: str, feed: Feed, args: Any, probes: dict | None = None) -> list[ClientStats]:
    loop = asyncio.get_running_loop()
    stats = [ClientStats(i) for i in range(args.clients)]
    warm_probe = None
    if probes is not None:
        # the server's memory once it is warm (models loaded, first frames done): the soak baseline
        async def probe() -> None:
            await asyncio.sleep(min(30.0, max(2.0, (args.duration or 0) / 10)))
            probes["after_warmup"] = await loop.run_in_executor(None, server_rss_bytes, args.url, args.token)
        warm_probe = asyncio.create_task(probe())
    deadline = loop.time() + args.duration if args.duration else None
    period = 1.0 / args.fps
    progress = None
    if args.duration and args.progress:
        async def report() -> None:
            start = loop.time()
            while True:
                await asyncio.sleep(args.progress)
                lat = [x for s in stats for x in s.latencies[-int(args.fps * args.progress):]]
                summary = {"elapsed_s": round(loop.time() - start), "sent": sum(s.sent for s in stats),
                           "results": sum(s.results for s in stats), "dropped": sum(s.dropped for s in stats),
                           "latency_ms_recent": _percentiles(lat, 1000.0)}
                _print("progress " + json.dumps(summary), sys.stderr)
        progress = asyncio.create_task(report())
    try:
        await asyncio.gather(*(run_client(i, url, feed, args, s, i * period / args.clients, deadline)
                               for i, s in enumerate(stats)))
    finally:
        for task in (progress, warm_probe):
            if task is not None and not task.done():
                task.cancel()
    return stats


def summarise(stats: list[ClientStats], wall_s: float) -> dict:
    lat = [x for s in stats for x in s.latencies]
    rates = []
    for s in stats:
        if s.first_send is not None and s.last_result is not None and s.last_result > s.first_send and s.results > 1:
            rates.append((s.results - 1) / (s.last_result - s.first_send))
    return {
        "latency_ms": _percentiles(lat, 1000.0),
        "fps": round(float(np.mean(rates)), 2) if rates else 0.0,
        "fps_total": round(float(np.sum(rates)), 2) if rates else 0.0,
        "frames_sent": sum(s.sent for s in stats),
        "frames_dropped": sum(s.dropped for s in stats),
        "results": sum(s.results for s in stats),
        "errors": sum(s.errors for s in stats),
        "events": sum(s.events for s in stats),
        "server_ms": _percentiles([x for s in stats for x in s.server_ms]),
        "clients": len(stats),
        "failed_clients": [f"{s.index}: {s.failure}" for s in stats if s.failure],
        "wall_s": round(wall_s, 2),
    }


def main(args: Any) -> int:
    """Entry point of ``gesturelets stream-client`` (args from argparse)."""
    if args.fps <= 0 or not math.isfinite(args.fps):
        raise UserError("--fps must be positive")
    if args.clients < 1:
        raise UserError("--clients must be 1 or more")
    if not args.url.startswith(("ws://", "wss://")):
        raise UserError(f"--url must be a ws:// or wss:// URL such as ws://127.0.0.1:8000/ws/stream, "
                        f"not {args.url!r}")
    size = _parse_size(args.size)
    feed = open_feed(args.source, size, args.quality, args.frames)
    url = args.url
    try:
        rss_before = server_rss_bytes(args.url, args.token)
        probes: dict = {}
        start = time.perf_counter()
        stats = asyncio.run(run_clients(url, feed, args, probes))
        wall = time.perf_counter() - start
        rss_after = server_rss_bytes(args.url, args.token)
    finally:
        feed.close()
    summary = summarise(stats, wall)
    summary["source"] = {"spec": args.source, "kind": feed.kind, "frames": feed.count}
    summary["target_fps"] = args.fps
    if rss_before is not None or rss_after is not None:
        mb = (lambda v: None if v is None else round(v / 2 ** 20, 1))
        summary["server_rss_mb"] = {"before": mb(rss_before), "after_warmup": mb(probes.get("after_warmup")),
                                    "after": mb(rss_after)}
    _print(json.dumps(summary))
    if summary["failed_clients"] and len(summary["failed_clients"]) == len(stats):
        raise UserError("every client failed: " + "; ".join(summary["failed_clients"]))
    return 0


def register_parser(sub: Any) -> None:
    p = sub.add_parser(
        "stream-client", help="replay a video to /ws/stream like the tablet does; measure latency",
        description="Replay VIDEO_OR_CAMERA (a video file, camera index, image folder, or a skeleton-sequence "
                    ".json sent as skeleton frames) to the server's /ws/stream at --fps, JPEG-encoding each frame "
                    "after a JSON header {frame_id, timestamp}. Prints gesture events as they come and, last, one "
                    "JSON object: latency_ms {p50, p95, p99} (frame sent -> its result received), fps (results per "
                    "second per client), frames_sent, frames_dropped (as the server reported), server_rss_mb.")
    p.add_argument("source", metavar="VIDEO_OR_CAMERA")
    p.add_argument("--url", default="ws://127.0.0.1:8000/ws/stream", help="the server's /ws/stream URL")
    p.add_argument("--token", default=None, help="the server's GESTURE_API_TOKEN (sent as a bearer header)")
    p.add_argument("--fps", type=float, default=15.0, help="frames per second per client (default 15)")
    p.add_argument("--clients", type=int, default=1, help="concurrent clients (default 1)")
    p.add_argument("--frames", type=int, default=None, help="frames per client (default: the whole video once)")
    p.add_argument("--duration", type=float, default=None,
                   help="seconds to run, looping the video (soak test); overrides the one-pass default")
    p.add_argument("--size", default="320x240",
                   help="shrink frames to fit LONGxSHORT before encoding, the box turned like the frame (a "
                        "portrait video fits 240x320), as the tablet should (default 320x240; 'original' keeps "
                        "the video's size)")
    p.add_argument("--quality", type=int, default=80, help="JPEG quality (default 80)")
    p.add_argument("--model", default=None, help="hello: gesture model id (default: the active model)")
    p.add_argument("--pose-model", default=None, help="hello: pose model name (default: the server's)")
    p.add_argument("--gestures", default=None, help="hello: comma-separated gestures of interest")
    p.add_argument("--min-probability", type=float, default=None, help="hello: minimum event probability")
    p.add_argument("--timeout", type=float, default=20.0, help="seconds to connect and get 'ready'")
    p.add_argument("--drain", type=float, default=3.0, help="seconds to wait for the last results")
    p.add_argument("--progress", type=float, default=30.0,
                   help="with --duration: print a progress line to stderr every S seconds (0: never)")
    p.add_argument("--quiet", action="store_true", help="do not print server errors and model switches")
    p.set_defaults(func=main)
