"""Frame sources: one iterator interface with timestamps over a video file, a single image, a folder
of images, a webcam, or an RTSP/HTTP stream (all through OpenCV).

>>> with open_source("clip.mp4", resize=(320, 240)) as src:       # doctest: +SKIP
...     for frame in src:
...         frame.index, frame.timestamp, frame.image.shape

``resize`` shrinks every frame ONCE, right after decoding, to fit the processing size (keeping the
aspect ratio, never enlarging; its long side along the frame's long side, as the pose model fits
it): a 1088x1920 frame costs ~10 ms to shrink, so do it once, early.
``FrameSource.width``/``height`` stay the ORIGINAL frame size; ``Frame.scale`` says how to map
pixels of ``Frame.image`` back to it.

Every problem a user can cause (missing file, undecodable or truncated video, empty image, empty
folder, unreachable camera) raises :class:`SourceError` with one line that says what and where.
"""
from __future__ import annotations

import logging
import os
import re
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Iterator

import cv2
import numpy as np

from gesturelets.inference.geometry import fit_frame

__all__ = [
    "Frame", "FrameSource", "SourceError", "VideoFileSource", "ImageSource", "ImageFolderSource",
    "CaptureSource", "open_source", "IMAGE_EXTENSIONS", "is_image_path",
]

log = logging.getLogger(__name__)

# FFmpeg and OpenCV print decoder chatter ("moov atom not found", "partial file") straight to
# stderr; a user gets one SourceError line instead. Set these variables yourself to see it.
os.environ.setdefault("OPENCV_FFMPEG_LOGLEVEL", "-8")
if "OPENCV_LOG_LEVEL" not in os.environ:
    cv2.utils.logging.setLogLevel(cv2.utils.logging.LOG_LEVEL_ERROR)

IMAGE_EXTENSIONS = frozenset({".jpg", ".jpeg", ".png", ".bmp", ".tif", ".tiff", ".webp", ".ppm", ".pgm", ".pbm"})
URL_SCHEMES = ("rtsp://", "rtsps://", "rtmp://", "http://", "https://", "udp://", "tcp://")
DEFAULT_FPS = 30.0
#: A video that stops before this fraction of its announced frame count is reported as truncated
#: (container frame counts can be a little off, so a few missing frames at the end are tolerated).
TRUNCATION_TOLERANCE = 0.95


class SourceError(ValueError):
    """A source that cannot be opened or read; the message is one line a person can act on."""


@dataclass
class Frame:
    """One decoded frame. ``timestamp`` is in seconds from the start of the source; ``image`` is BGR
    uint8 (H, W, 3), possibly shrunk by the source's ``resize``; ``scale`` = (sx, sy) maps its pixels
    to the original frame (x_original = x * sx)."""

    index: int
    timestamp: float
    image: np.ndarray
    scale: tuple[float, float] = (1.0, 1.0)


def is_image_path(path: str | os.PathLike) -> bool:
    return Path(path).suffix.lower() in IMAGE_EXTENSIONS


def _natural_key(name: str) -> list:
    return [int(part) if part.isdigit() else part.lower() for part in re.split(r"(\d+)", name)]


class FrameSource:
    """Base of every source: iterate to get :class:`Frame` objects; ``close()`` (or ``with``) to release.

    Attributes: ``name`` (what was opened), ``fps``, ``width``/``height`` (original frame size; None
    until known for a live source that has not delivered a frame), ``frame_count`` (None for live
    sources), ``live`` (a camera or stream: timestamps are wall-clock seconds since opening).
    """

    name: str = ""
    fps: float = DEFAULT_FPS
    width: int | None = None
    height: int | None = None
    frame_count: int | None = None
    live: bool = False

    def __init__(self, resize: tuple[int, int] | None = None):
        if resize is not None:
            w, h = (int(v) for v in resize)
            if w <= 0 or h <= 0:
                raise SourceError(f"bad resize {resize!r}: width and height must be positive")
            resize = (w, h)
        self.resize = resize
        self._closed = False

    # -- subclasses implement these -------------------------------------------------------------
    def _frames(self) -> Iterator[tuple[float, np.ndarray]]:
        """Yield (timestamp, BGR image) pairs at the original size."""
        raise NotImplementedError

    def _release(self) -> None:
        pass

    # -- shared behaviour -----------------------------------------------------------------------
    @property
    def output_size(self) -> tuple[int, int] | None:
        """(width, height) of the images this source yields (after ``resize``)."""
        if self.width is None or self.height is None:
            return None
        if self.resize is None:
            return self.width, self.height
        w, h = fit_frame(self.width, self.height, self.resize)
        return (w, h) if w < self.width and h < self.height else (self.width, self.height)

    def _prepare(self, index: int, image: np.ndarray | None) -> np.ndarray:
        if image is None or not isinstance(image, np.ndarray) or image.size == 0 or image.ndim < 2 \
                or image.shape[0] == 0 or image.shape[1] == 0:
            shape = "nothing" if image is None else "x".join(str(s) for s in image.shape[1::-1])
            raise SourceError(f"{self.name}: frame {index} is empty ({shape} pixels)")
        if image.ndim == 2:
            image = cv2.cvtColor(image, cv2.COLOR_GRAY2BGR)
        elif image.shape[2] == 4:
            image = cv2.cvtColor(image, cv2.COLOR_BGRA2BGR)
        if image.dtype != np.uint8:  # 16-bit PNG/TIFF
            image = cv2.convertScaleAbs(image, alpha=255.0 / 65535.0) if image.dtype == np.uint16 \
                else np.clip(image, 0, 255).astype(np.uint8)
        return image

    def __iter__(self) -> Iterator[Frame]:
        if self._closed:
            raise SourceError(f"{self.name}: source is closed")
        index = 0
        for timestamp, image in self._frames():
            image = self._prepare(index, image)
            h, w = image.shape[:2]
            if self.width is None or self.height is None:
                self.width, self.height = w, h
            scale = (1.0, 1.0)
            if self.resize is not None:
                rw, rh = fit_frame(w, h, self.resize)
                if rw < w and rh < h:
                    image = cv2.resize(image, (rw, rh), interpolation=cv2.INTER_AREA)
                    w, h = rw, rh
            if (w, h) != (self.width, self.height) or self.resize is not None:
                scale = (self.width / w, self.height / h)
            yield Frame(index, float(timestamp), image, scale)
            index += 1

    def close(self) -> None:
        if not self._closed:
            self._closed = True
            self._release()

    def __enter__(self) -> "FrameSource":
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    def __del__(self):  # pragma: no cover - best effort
        try:
            self.close()
        except Exception:
            pass

    def __repr__(self) -> str:
        return (f"{type(self).__name__}({self.name!r}, {self.width}x{self.height}, fps={self.fps:g}, "
                f"frames={self.frame_count})")


def _read_image(path: Path) -> np.ndarray:
    """Decode one image file (unicode paths too); SourceError when it is empty or not an image."""
    try:
        data = path.read_bytes()
    except FileNotFoundError:
        raise SourceError(f"{path}: no such file") from None
    except IsADirectoryError:
        raise SourceError(f"{path}: is a directory") from None
    except PermissionError:
        raise SourceError(f"{path}: permission denied") from None
    if not data:
        raise SourceError(f"{path}: empty file (0 bytes)")
    image = cv2.imdecode(np.frombuffer(data, np.uint8), cv2.IMREAD_UNCHANGED)
    if image is None:
        raise SourceError(f"{path}: not a readable image")
    if image.size == 0:
        raise SourceError(f"{path}: zero-size image")
    return image


class ImageSource(FrameSource):
    """A single image file: one frame at timestamp 0."""

    def __init__(self, path: str | os.PathLike, resize: tuple[int, int] | None = None, fps: float = DEFAULT_FPS):
        super().__init__(resize)
        self.path = Path(path)
        self.name = str(self.path)
        self._image = _read_image(self.path)
        self.height, self.width = self._image.shape[:2]
        self.frame_count = 1
        self.fps = float(fps)

    def _frames(self):
        yield 0.0, self._image


class ImageFolderSource(FrameSource):
    """A folder of images, in natural sort order (frame2 before frame10), ``index / fps`` apart.

    Files that are not images (by extension) are skipped with one warning giving their count;
    image files that do not decode are skipped the same way. A folder without any image is an
    error. Images of another size than the first are resized to the first's size (one warning),
    since a sequence has one frame size.
    """

    def __init__(self, path: str | os.PathLike, resize: tuple[int, int] | None = None, fps: float = DEFAULT_FPS):
        super().__init__(resize)
        self.path = Path(path)
        self.name = str(self.path)
        self.fps = float(fps)
        try:
            entries = sorted((p for p in self.path.iterdir() if not p.name.startswith(".")),
                             key=lambda p: _natural_key(p.name))
        except PermissionError:
            raise SourceError(f"{self.path}: permission denied") from None
        files = [p for p in entries if p.is_file()]
        self.files = [p for p in files if is_image_path(p)]
        self.skipped = len(files) - len(self.files)
        if not self.files:
            what = f"{len(files)} files, none of them an image" if files else "it is empty"
            raise SourceError(f"{self.path}: no images in folder ({what}; "
                              f"expected {', '.join(sorted(IMAGE_EXTENSIONS))})")
        if self.skipped:
            log.warning("%s: skipped %d non-image file(s)", self.path, self.skipped)
        # Size and validity of the first decodable image fix the sequence's frame size.
        first = None
        for p in self.files:
            try:
                first = _read_image(p)
                break
            except SourceError as e:
                log.warning("skipping %s", e)
                self.skipped += 1
        if first is None:
            raise SourceError(f"{self.path}: none of its {len(self.files)} image files could be decoded")
        self.height, self.width = first.shape[:2]
        self.frame_count = len(self.files)
        self.unreadable = 0

    def _frames(self):
        warned_size = False
        index = 0
        for p in self.files:
            try:
                image = _read_image(p)
            except SourceError as e:
                self.unreadable += 1
                log.warning("skipping %s", e)
                continue
            h, w = image.shape[:2]
            if (w, h) != (self.width, self.height):
                if not warned_size:
                    log.warning("%s: %s is %dx%d, resizing images to the first image's %dx%d", self.path,
                                p.name, w, h, self.width, self.height)
                    warned_size = True
                image = cv2.resize(image, (self.width, self.height), interpolation=cv2.INTER_AREA)
            yield index / self.fps, image
            index += 1
        if self.unreadable:
            log.warning("%s: skipped %d image file(s) that could not be decoded", self.path, self.unreadable)
        self.frame_count = index


def _capture_fps(cap: cv2.VideoCapture) -> float | None:
    fps = cap.get(cv2.CAP_PROP_FPS)
    return float(fps) if fps and np.isfinite(fps) and 0 < fps <= 1000 else None


class VideoFileSource(FrameSource):
    """A video file decoded by OpenCV (FFmpeg). Timestamps are ``index / fps``.

    A file that cannot be opened or whose first frame does not decode raises at construction; one
    that stops well before its announced frame count raises when the iteration reaches the end
    (``strict=False`` only logs a warning).
    """

    def __init__(self, path: str | os.PathLike, resize: tuple[int, int] | None = None, strict: bool = True):
        super().__init__(resize)
        self.path = Path(path)
        self.name = str(self.path)
        self.strict = strict
        if not self.path.exists():
            raise SourceError(f"{self.path}: no such file")
        if not self.path.is_file():
            raise SourceError(f"{self.path}: not a regular file")
        if self.path.stat().st_size == 0:
            raise SourceError(f"{self.path}: empty file (0 bytes)")
        self._cap = cv2.VideoCapture(str(self.path), cv2.CAP_FFMPEG)
        if not self._cap.isOpened():
            self._cap.release()
            raise SourceError(f"{self.path}: not a readable video or image (cannot open it; truncated or "
                              f"unsupported format?)")
        ok, first = self._cap.read()
        if not ok or first is None:
            self._cap.release()
            raise SourceError(f"{self.path}: video has no decodable frames (truncated or corrupt?)")
        if first.size == 0:
            self._cap.release()
            raise SourceError(f"{self.path}: video frames are empty (zero size)")
        self._first = first
        self.height, self.width = first.shape[:2]
        self.fps = _capture_fps(self._cap) or DEFAULT_FPS
        count = int(self._cap.get(cv2.CAP_PROP_FRAME_COUNT) or 0)
        self.frame_count = count if count > 0 else None
        self.frames_read = 0

    def _frames(self):
        image, index = self._first, 0
        self._first = None
        if image is None:
            raise SourceError(f"{self.path}: a video file source can be iterated only once; open it again")
        while image is not None:
            yield index / self.fps, image
            index += 1
            self.frames_read = index
            ok, image = self._cap.read()
            if not ok:
                image = None
        announced = self.frame_count
        if announced and index < TRUNCATION_TOLERANCE * announced - 1:
            msg = (f"{self.path}: video ended after {index} of its {announced} frames "
                   f"(truncated or corrupt file?)")
            if self.strict:
                raise SourceError(msg)
            log.warning(msg)

    def _release(self):
        self._cap.release()


class CaptureSource(FrameSource):
    """A live source: webcam index or stream URL (RTSP, HTTP MJPEG/HLS, ...). Timestamps are
    wall-clock seconds since opening; iteration ends when the device or stream stops."""

    live = True

    def __init__(self, spec: int | str, resize: tuple[int, int] | None = None,
                 camera_size: tuple[int, int] | None = None, open_timeout_s: float = 10.0):
        super().__init__(resize)
        self.spec = spec
        is_cam = isinstance(spec, int)
        self.name = f"webcam {spec}" if is_cam else _redact(str(spec))
        if not is_cam:
            os.environ.setdefault("OPENCV_FFMPEG_CAPTURE_OPTIONS", "rtsp_transport;tcp")
        params = [cv2.CAP_PROP_OPEN_TIMEOUT_MSEC, int(open_timeout_s * 1000)] if not is_cam else []
        self._cap = cv2.VideoCapture(spec, cv2.CAP_ANY, params) if params else cv2.VideoCapture(spec)
        if not self._cap.isOpened():
            self._cap.release()
            what = "camera" if is_cam else "stream"
            raise SourceError(f"{self.name}: cannot open {what} (not connected, busy or unreachable)")
        if camera_size is not None:  # ask the camera for a small size rather than shrink big frames
            self._cap.set(cv2.CAP_PROP_FRAME_WIDTH, int(camera_size[0]))
            self._cap.set(cv2.CAP_PROP_FRAME_HEIGHT, int(camera_size[1]))
        self.fps = _capture_fps(self._cap) or DEFAULT_FPS
        w, h = int(self._cap.get(cv2.CAP_PROP_FRAME_WIDTH)), int(self._cap.get(cv2.CAP_PROP_FRAME_HEIGHT))
        if w > 0 and h > 0:
            self.width, self.height = w, h
        self.frame_count = None

    def read(self) -> tuple[bool, np.ndarray | None]:
        return self._cap.read()

    def _frames(self):
        start = time.monotonic()
        index = 0
        while not self._closed:
            ok, image = self._cap.read()
            if not ok or image is None:
                if index == 0:
                    raise SourceError(f"{self.name}: opened but delivered no frame")
                log.warning("%s: stream ended after %d frames", self.name, index)
                return
            if index == 0:  # the real size, whatever the properties said
                self.height, self.width = image.shape[:2]
            yield time.monotonic() - start, image
            index += 1

    def _release(self):
        self._cap.release()


def _redact(url: str) -> str:
    """Hide a password in ``scheme://user:password@host``."""
    return re.sub(r"(://[^/:@]+):[^/@]*@", r"\1:***@", url)


def open_source(spec: "str | int | os.PathLike | FrameSource", resize: tuple[int, int] | None = None,
                fps: float | None = None, strict: bool = True) -> FrameSource:
    """Open whatever ``spec`` names.

    - an existing folder: :class:`ImageFolderSource`; an existing image file: :class:`ImageSource`;
      any other existing file: :class:`VideoFileSource`;
    - an int, or a string of digits that is not an existing path: a webcam index;
    - ``rtsp://``, ``http(s)://`` ... : a stream URL (:class:`CaptureSource`).

    ``fps`` sets the frame rate of image sources (default 30). Raises :class:`SourceError`.
    """
    if isinstance(spec, FrameSource):
        return spec
    if isinstance(spec, bool):
        raise SourceError(f"not a source: {spec!r}")
    if isinstance(spec, int):
        return CaptureSource(spec, resize=resize)
    text = os.fspath(spec)
    if not isinstance(text, str) or not text.strip():
        raise SourceError("no source given (empty path)")
    if text.lower().startswith(URL_SCHEMES):
        return CaptureSource(text, resize=resize)
    path = Path(text).expanduser()
    if path.is_dir():
        return ImageFolderSource(path, resize=resize, fps=fps or DEFAULT_FPS)
    if path.exists():
        if is_image_path(path):
            return ImageSource(path, resize=resize, fps=fps or DEFAULT_FPS)
        return VideoFileSource(path, resize=resize, strict=strict)
    if text.strip().isdigit():
        return CaptureSource(int(text.strip()), resize=resize)
    raise SourceError(f"{text}: no such file or directory")
