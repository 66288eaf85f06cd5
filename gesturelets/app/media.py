"""Browser-playable copies of uploaded videos, so that the dashboard shows a clip's picture under its
skeletons whatever it was recorded in.

Chromium and Firefox play H.264 (4:2:0), VP9 and AV1 in MP4 and VP8 / VP9 / AV1 in WebM; an AVI, a Matroska file
with H.264, a QuickTime file of another codec or 4:2:2 H.264 plays in neither. :func:`browser_video`
tells from the file's streams (not its name: an ``.avi`` may hold an MP4) whether the upload plays as
it is; :func:`make_browser_copy` writes a VP9 WebM otherwise. The encoder is libvpx, from the FFmpeg
that PyAV's wheels bundle (BSD-3-Clause; the licences of what that wheel carries are in NOTICE): no
system FFmpeg is needed. The copy has one frame per frame of the upload at a constant rate, the
skeleton file's, so frame ``f`` of the skeletons is at ``f / fps`` in the copy.
"""
from __future__ import annotations

import logging
from dataclasses import dataclass
from fractions import Fraction
from pathlib import Path
from typing import Callable

log = logging.getLogger("gesturelets.media")

#: the name of the copy inside the clip's folder
BROWSER_COPY = "browser.webm"
#: the copy's longest side at most (a 4K upload would take minutes to encode for a labelling view)
MAX_SIDE = 1280
#: VP9 for speed: realtime deadline, the fastest speed setting, rows in parallel, constant quality
VP9_OPTIONS = {"deadline": "realtime", "cpu-used": "8", "row-mt": "1", "crf": "32", "b": "0"}
#: (container family, codec) pairs both browsers play; PyAV names the MP4/QuickTime demuxer by its
#: whole family ("mov,mp4,m4a,3gp,3g2,mj2") and Matroska/WebM as "matroska,webm"
_PLAYABLE = {("mp4", "h264"): "video/mp4", ("mp4", "vp9"): "video/mp4", ("mp4", "av1"): "video/mp4", ("webm", "vp8"): "video/webm",
             ("webm", "vp9"): "video/webm", ("webm", "av1"): "video/webm"}
_PLAYABLE_PIXELS = {"yuv420p", "yuvj420p"}


class MediaError(Exception):
    """A video PyAV cannot open or decode."""


@dataclass(frozen=True)
class VideoInfo:
    container: str       # "mp4", "webm", "avi", "matroska", ... (the family, see _family)
    codec: str           # the video stream's codec ("h264", "mpeg4", "vp9", ...)
    pixel_format: str | None
    width: int
    height: int

    @property
    def media_type(self) -> str | None:
        """The MIME type the browsers play the file as; None when they cannot play it."""
        if self.pixel_format is not None and self.pixel_format not in _PLAYABLE_PIXELS:
            return None
        return _PLAYABLE.get((self.container, self.codec))


def _family(format_name: str, path: Path) -> str:
    names = set(format_name.split(","))
    if "mp4" in names or "mov" in names:
        return "mp4"
    if "webm" in names:  # the Matroska demuxer: a .webm holds WebM's codecs, a .mkv anything
        return "webm" if path.suffix.lower() == ".webm" else "matroska"
    return format_name.split(",")[0]


def probe(path: str | Path) -> VideoInfo:
    """The container family and the first video stream's codec of ``path``."""
    import av

    path = Path(path)
    try:
        with av.open(str(path)) as container:
            if not container.streams.video:
                raise MediaError(f"{path.name} has no video stream")
            stream = container.streams.video[0]
            ctx = stream.codec_context
            return VideoInfo(_family(container.format.name, path), ctx.name, ctx.pix_fmt, ctx.width, ctx.height)
    except av.FFmpegError as e:
        raise MediaError(f"{path.name}: {e}") from None


def browser_video(path: str | Path) -> str | None:
    """The MIME type ``path`` plays as in the browsers, or None when it needs a copy."""
    try:
        info = probe(path)
    except MediaError:
        return None
    if info.container == "matroska" and info.media_type is None and info.codec in ("vp8", "vp9", "av1"):
        return "video/webm"  # Matroska holding WebM's codecs plays as WebM
    return info.media_type


def _even_size(width: int, height: int) -> tuple[int, int]:
    scale = min(1.0, MAX_SIDE / max(width, height))
    return max(2, int(width * scale) // 2 * 2), max(2, int(height * scale) // 2 * 2)


def make_browser_copy(src: str | Path, dest: str | Path, fps: float, frames: int | None = None,
                      progress: Callable[[int, int | None], None] | None = None) -> Path:
    """Write ``dest`` (WebM, VP9): every decoded frame of ``src``, at ``fps`` frames a second.
    ``progress(done, total)`` after each frame (``frames``: the total, when known). MediaError when
    PyAV cannot read the file."""
    import av

    src, dest = Path(src), Path(dest)
    tmp = dest.with_name(f".{dest.name}.tmp")
    rate = Fraction(fps).limit_denominator(1001) if fps and fps > 0 else Fraction(30)
    done = 0
    try:
        with av.open(str(src)) as inp:
            if not inp.streams.video:
                raise MediaError(f"{src.name} has no video stream")
            vin = inp.streams.video[0]
            vin.thread_type = "AUTO"
            width, height = _even_size(vin.codec_context.width, vin.codec_context.height)
            with av.open(str(tmp), "w", format="webm") as out:
                vout = out.add_stream("libvpx-vp9", rate=rate)
                vout.width, vout.height, vout.pix_fmt = width, height, "yuv420p"
                vout.options = dict(VP9_OPTIONS)
                for frame in inp.decode(vin):
                    image = frame.reformat(width=width, height=height, format="yuv420p")
                    image.pts = done
                    image.time_base = Fraction(1) / rate
                    for packet in vout.encode(image):
                        out.mux(packet)
                    done += 1
                    if progress is not None:
                        progress(done, frames)
                for packet in vout.encode():
                    out.mux(packet)
        if not done:
            raise MediaError(f"{src.name}: no frame could be decoded")
        tmp.replace(dest)
        return dest
    except av.FFmpegError as e:
        raise MediaError(f"{src.name}: {e}") from None
    finally:
        tmp.unlink(missing_ok=True)
